"""e2data: heterogeneous robot-manipulation datasets -> one store for embodiment-equivariant VLA policies.

Importing e2data is cheap: it imports neither tensorflow, torch nor mujoco.
"""

from ._version import __version__


def open_store(path=None):
    """Open an e2data store for reading (default: $E2DATA_STORE, then ./store.zarr)."""
    from .store.reader import open_store as _open

    return _open(path)


__all__ = ["open_store", "__version__"]
