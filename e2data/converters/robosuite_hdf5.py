"""Reading the robosuite demonstration HDF5 layout (robosuite, robomimic and LIBERO files share it).

``data`` holds one group per demo, ``demo_<N>``, with ``states`` (T, 1+nq+nv: MuJoCo time, qpos, qvel),
``actions`` (T, A) and the attribute ``model_file`` (the scene's MJCF XML, or in robosuite 1.0-era files
the name of an XML file in ``models/`` beside the HDF5). File-level facts are attributes of ``data``,
some of them JSON strings (robosuite ``env_info``, robomimic/LIBERO ``env_args``). Only ``h5py`` is needed.
"""

from __future__ import annotations

import json
import re

import numpy as np

from ..errors import E2DataError, EpisodeError
from .base import Item, as_text


def demo_names(f) -> list[str]:
    """The ``demo_<N>`` groups of ``data``, in numeric order."""
    names = [k for k in f["data"].keys() if re.fullmatch(r"demo_\d+", k)]
    return sorted(names, key=lambda k: int(k[5:]))


def attr_json(attrs, name) -> dict:
    """A JSON-string attribute as a dict ({} when missing or not valid JSON)."""
    text = as_text(attrs.get(name))  # h5py gives bytes or str, as it was written
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return value if isinstance(value, dict) else {}


def read_dataset(
    group, name: str, episode: str, ndim: int, width: int | None = None, dtype=np.float64, layout: str = "robosuite"
) -> np.ndarray:
    """A non-empty dataset of ``group`` with ``ndim`` dimensions (and last dimension ``width``), finite when
    converted to ``dtype`` (uint8 arrays are kept as they are); else EpisodeError naming it."""
    if name not in group:
        raise EpisodeError(episode, name, f"a dataset {name!r} in the demo group ({layout} layout)")
    a = np.asarray(group[name][()])
    if a.ndim != ndim or (width is not None and a.shape[-1] != width) or len(a) == 0:
        shape = "(T" + (f",{width}" if width else "") + ")" if ndim <= 2 else f"{ndim}-d"
        raise EpisodeError(episode, name, f"a non-empty array of shape {shape}, got {a.shape}")
    if dtype is not None and a.dtype != np.uint8:
        a = a.astype(dtype)
        if not np.all(np.isfinite(a)):
            raise EpisodeError(episode, name, "finite values")
    return a


def demo_items(files, key_of, layout: str = "robosuite") -> list[Item]:
    """One Item per ``demo_<N>`` of each file, in file then demo order: key ``key_of(path)/demo_<N>``,
    payload (path, demo name), group = the file's position (``--shard`` deals out whole files)."""
    import h5py

    out = []
    for group, path in enumerate(files):
        try:
            with h5py.File(path, "r") as f:
                if "data" not in f:
                    raise E2DataError(f"{path}: expected a {layout} demo file with a 'data' group")
                names = demo_names(f)
        except OSError as exc:
            raise E2DataError(f"{path}: not a readable HDF5 file ({exc})") from None
        out.extend(
            Item(key=f"{key_of(path)}/{name}", ordinal=len(out) + i, payload=(str(path), name), group=group)
            for i, name in enumerate(names)
        )
    return out
