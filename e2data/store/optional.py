"""The reader views' optional arrays and per-camera mappings: what ``EpisodeView``/``CameraView`` attributes
resolve to beyond the arrays every segment holds."""

from __future__ import annotations

from ..errors import E2DataError


def optional(view, kind: str, name: str):
    """An optional array of the schema (``schemas.optional_fields``) read as the episode holds it (its
    ``episode_field`` name, ``ArraySpec.loaded``: depth in metres), None where the segment does not record it.
    Cached on the view, except image-shaped arrays (depth: frames' worth of memory, read on every access).
    Other names raise AttributeError."""
    from ..schemas import optional_fields

    found = None if name.startswith("_") else next((f for f in optional_fields(kind) if f.attribute == name), None)
    if found is None:
        raise AttributeError(f"{type(view).__name__!r} object has no attribute {name!r}")
    from .arrays import spec as array_spec  # zarr: not when a store is opened

    rows = view._rows(found.name)
    value = None if rows is None else array_spec(kind, found.name).loaded(rows)
    if found.image is None:
        view.__dict__[name] = value
    return value


class PerCamera(dict):
    """camera name -> array (``EpisodeView.targets``, ``EpisodeView.targets_mask``). Indexing it by anything
    but a camera name (``ep.targets_mask[t]``, as if it were one array) is one error line saying so."""

    def __init__(self, what: str, values: dict):
        super().__init__(values)
        self.what = what

    def __getitem__(self, key):
        if not isinstance(key, str):
            raise E2DataError(
                f"episode.{self.what} is per camera: episode.{self.what}[camera][...] "
                f"(cameras: {', '.join(self) or 'none'}; the horizon mask alone is episode.horizon_mask)"
            )
        return super().__getitem__(key)
