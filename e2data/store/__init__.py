"""The e2data store: a zarr v3 group of append-only segments plus their committed episode index."""

from .reader import CameraView, EpisodeView, Store, open_store
from .writer import RunInfo, StoreWriter

__all__ = ["Store", "EpisodeView", "CameraView", "open_store", "StoreWriter", "RunInfo"]
