"""The store's arrays as the schema declares them: the one place that creates and checks them.

``e2data/schemas/<version>.json`` names every array of a segment (``segment``) and of a segment's camera
(``camera``) with its dtype, symbolic shape (``N`` rows first, then fixed or named dims such as ``H``, ``J``,
``Hpx``, ``Wpx``), chunks and codecs. The writer, the calibration overlay and ``validate`` all go through
:class:`ArraySpec`; nothing else hard-codes a dtype or a shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

from ..schemas import CURRENT, load

KINDS = ("segment", "camera")


@dataclass(frozen=True)
class ArraySpec:
    """One array of the schema. ``shape`` and ``chunks`` hold ints and symbolic dim names."""

    kind: str
    name: str
    dtype: str
    shape: tuple
    chunks: tuple
    codecs: str | None
    optional: bool

    def _dims(self, spec: tuple, dims: dict[str, int]) -> tuple[int, ...]:
        try:
            return tuple(int(dims[d]) if isinstance(d, str) else int(d) for d in spec)
        except KeyError as exc:
            raise ValueError(f"{self.kind} array {self.name!r} needs dim {exc.args[0]!r}") from None

    def tail(self, **dims: int) -> tuple[int, ...]:
        """The concrete shape after the row dim ``N`` (or ``B`` for bytes)."""
        return self._dims(self.shape[1:], dims)

    def chunk_shape(self, **dims: int) -> tuple[int, ...]:
        return self._dims(self.chunks, dims)

    def create(self, group: zarr.Group, data: np.ndarray | None = None, path: str | None = None, **dims: int) -> zarr.Array:
        """Create the array in ``group`` (named ``path`` or its schema name), empty or holding ``data``."""
        tail = self.tail(**dims)
        shape = (0,) + tail if data is None else data.shape
        if tuple(shape[1:]) != tail:
            raise ValueError(f"{self.kind} array {self.name!r}: shape {shape}, the schema says (N,) + {tail}")
        compressors = [ZstdCodec(level=3)] if self.codecs == "zstd" else None
        a = group.create_array(path or self.name, shape=shape, chunks=self.chunk_shape(**dims), dtype=self.dtype,
                               compressors=compressors, fill_value=0)
        if data is not None and len(data):
            a[:] = data
        return a

    def problems(self, a: zarr.Array, rows: int) -> list[str]:
        """What is wrong with the stored array ``a`` that must hold at least ``rows`` rows ([] when fine)."""
        if str(a.dtype) != self.dtype:
            return [f"dtype {a.dtype}, expected {self.dtype}"]
        if len(a.shape) != len(self.shape):
            return [f"{len(a.shape)} dims {a.shape}, expected {list(self.shape)}"]
        for got, want in zip(a.shape[1:], self.shape[1:]):
            if isinstance(want, int) and got != want:
                return [f"shape {a.shape}, expected {list(self.shape)}"]
        if a.shape[0] < rows:
            return [f"{a.shape[0]} rows, the index needs {rows}"]
        return []


@lru_cache(maxsize=None)
def specs(kind: str, schema: str = CURRENT) -> dict[str, ArraySpec]:
    """name -> ArraySpec for ``kind`` 'segment' or 'camera'."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}")
    return {name: ArraySpec(kind, name, s["dtype"], tuple(s["shape"]), tuple(s["chunks"]), s.get("codecs"),
                            bool(s.get("optional", False)))
            for name, s in load(schema)[kind]["arrays"].items()}


def spec(kind: str, name: str) -> ArraySpec:
    return specs(kind)[name]
