"""The custom source's episode files: the data file (HDF5 or NPZ, ``DataFile``), image files and videos read as
(T,H,W,3) uint8 RGB, and spec globs matched in natural order. Missing keys and unreadable files raise
``EpisodeError`` naming the episode and the file."""

from __future__ import annotations

import glob as globlib
import os
import re
from pathlib import Path

import numpy as np

from ..errors import EpisodeError


def match(pattern: Path, base: Path) -> list[str]:
    """Paths matching ``pattern`` in natural order, the ``base`` folder part taken literally (a folder named
    ``runs[1]`` or ``a*b`` is a name, not a pattern); only the spec's part is a glob."""
    b, p = os.path.normpath(base), str(pattern)
    if p == b or p.startswith(b + os.sep):
        p = globlib.escape(b) + p[len(b) :]
    return sorted(globlib.glob(p), key=natural_key)


def natural_key(s: str):
    return [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", s)]


class DataFile:
    """Uniform read access to an episode's HDF5 or NPZ file; missing keys raise EpisodeError naming them."""

    def __init__(self, path: Path, eid: str):
        self.path, self.eid = path, eid
        if not path.is_file():
            raise EpisodeError(eid, path.name, f"the episode data file {path} (spec episodes.data)")
        if path.suffix.lower() == ".npz":
            self._npz = np.load(path, allow_pickle=False)
            self._h5 = None
        else:
            import h5py

            try:
                self._h5 = h5py.File(path, "r")
            except OSError as exc:
                raise EpisodeError(eid, path.name, f"a readable HDF5 file ({exc})") from None
            self._npz = None

    def has(self, key: str) -> bool:
        return key in (self._npz.files if self._npz is not None else self._h5)

    def get(self, key: str, expected: str) -> np.ndarray:
        if not self.has(key):
            raise EpisodeError(
                self.eid, f"{self.path.name}:{key}", f"{expected} (key missing; keys: {', '.join(self.keys()[:12])})"
            )
        return np.asarray(self._npz[key] if self._npz is not None else self._h5[key][()])

    def attr(self, name: str):
        if self._h5 is None:
            return self._npz[name].item() if name in self._npz.files else None
        v = self._h5.attrs.get(name)
        return v.decode() if isinstance(v, bytes) else v

    def keys(self) -> list[str]:
        if self._npz is not None:
            return list(self._npz.files)
        out = []
        self._h5.visititems(lambda n, o: out.append(n) if hasattr(o, "shape") else None)
        return out

    def close(self):
        (self._npz if self._npz is not None else self._h5).close()


def read_image_files(paths: list[str], eid: str) -> np.ndarray:
    import cv2

    out = []
    for p in paths:
        img = cv2.imread(p, cv2.IMREAD_COLOR_RGB)
        if img is None:
            raise EpisodeError(eid, p, "a readable image file (PNG, JPEG, ...)")
        out.append(img)
    shapes = {im.shape for im in out}
    if len(shapes) != 1:
        raise EpisodeError(eid, str(Path(paths[0]).parent), f"image files of one size, got {sorted(shapes)}")
    return np.stack(out)


def read_video(path: Path, eid: str) -> np.ndarray:
    import imageio.v3 as iio

    try:
        return np.asarray(iio.imread(path, index=None))
    except Exception as exc:  # codec / container errors
        raise EpisodeError(eid, path.name, f"a readable video (imageio/ffmpeg: {exc})") from None
