"""The e2data store: a zarr v3 group of append-only segments plus their committed episode index."""

from .reader import CameraView, EpisodeView, Store, open_store

__all__ = ["Store", "EpisodeView", "CameraView", "open_store", "StoreWriter", "RunInfo"]


def __getattr__(name: str):
    """``StoreWriter`` and ``RunInfo`` on first use: the writer imports the target code (and scipy), which
    reading a store does not need."""
    if name in ("StoreWriter", "RunInfo"):
        from . import writer

        return getattr(writer, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
