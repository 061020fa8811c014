"""The store's arrays as the schema declares them: the one place that creates and checks them.

``e2data/schemas/<version>.json`` names every array of a segment (``segment``) and of a segment's camera
(``camera``) with its dtype, symbolic shape (``N`` rows first, then fixed or named dims such as ``H``, ``J``,
``Hpx``, ``Wpx``), chunks, codec chain (with each codec's configuration, e.g. the zstd level), fill value
and, where it is not zarr's default '/', the separator of its chunk keys (depth: '.', one file per frame
directly in the array's folder, no folder per chunk). :class:`ArraySpec` is the schema's
``schemas.ArrayField`` plus the storage side: creating a zarr array, checking a stored one, converting an
episode's values to the stored dtype and back (``scale``). The writer, the calibration overlay, the reader
and ``validate`` all go through it; nothing else hard-codes a dtype, a shape or a codec.

Fill values are chosen so that a chunk that is missing reads back as something no writer stores (NaN for
floats, -1 in ``frame_index``); ``crc32c`` in a codec chain makes zarr verify a checksum of every chunk it
reads, so flipped or truncated chunks raise instead of returning wrong numbers.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, fields
from functools import cache

import numpy as np
import zarr
import zarr.api.asynchronous
from zarr.codecs import Crc32cCodec, ZstdCodec
from zarr.core.array import AsyncArray
from zarr.core.buffer import default_buffer_prototype
from zarr.core.group import AsyncGroup, GroupMetadata
from zarr.core.metadata.v3 import ArrayV3Metadata
from zarr.core.sync import sync
from zarr.storage import MemoryStore

from .. import schemas
from ..schemas import CURRENT, ArrayField

CODECS = {"zstd": ZstdCodec, "crc32c": Crc32cCodec}  # the schema's codec names -> zarr's codecs
_SATURATING = {"uint8": 0, "uint16": 2, "int16": 3}  # stored dtype -> OpenCV depth (CV_8U, CV_16U, CV_16S)


@dataclass(frozen=True)
class ArraySpec(ArrayField):
    """One array of the schema (``schemas.ArrayField``) with what storing and reading it needs."""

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

    def _create_args(self, shape: tuple, dims: dict[str, int]) -> dict:
        tail = self.tail(**dims)
        if tuple(shape[1:]) != tail:
            raise ValueError(f"{self.kind} array {self.name!r}: shape {shape}, the schema says (N,) + {tail}")
        codecs = [CODECS[name](**dict(config)) for name, config in self.codecs]
        keys = {} if self.separator == "/" else {"chunk_key_encoding": {"name": "default", "separator": self.separator}}
        return {
            "shape": shape,
            "chunks": self.chunk_shape(**dims),
            "dtype": self.dtype,
            "compressors": codecs or None,
            "fill_value": self.fill_value,
            **keys,
        }

    def create(
        self, group: zarr.Group, data: np.ndarray | None = None, path: str | None = None, **dims: int
    ) -> zarr.Array:
        """Create the array in ``group`` (named ``path`` or its schema name), empty or holding ``data``."""
        shape = (0,) + self.tail(**dims) if data is None else data.shape
        a = group.create_array(path or self.name, **self._create_args(shape, dims))
        if data is not None and len(data):
            a[:] = data
        return a

    def problems(self, a: zarr.Array, rows: int, **dims: int) -> list[str]:
        """What is wrong with the stored array ``a`` that must hold at least ``rows`` rows ([] when fine).
        Symbolic dims given in ``dims`` (e.g. the segment's horizon ``H``) are checked too."""
        if str(a.dtype) != self.dtype:
            return [f"dtype {a.dtype}, expected {self.dtype}"]
        if len(a.shape) != len(self.shape):
            return [f"{len(a.shape)} dims {a.shape}, expected {list(self.shape)}"]
        for got, want in zip(a.shape[1:], self.shape[1:]):
            want = dims.get(want, want) if isinstance(want, str) else want
            if isinstance(want, int) and got != want:
                named = {d: dims[d] for d in self.shape[1:] if isinstance(d, str) and d in dims}
                return [f"shape {a.shape}, expected {list(self.shape)}" + (f" with {named}" if named else "")]
        if a.shape[0] < rows:
            return [f"{a.shape[0]} rows, the index needs {rows}"]
        return []

    def stored(self, values: np.ndarray) -> np.ndarray:
        """The episode's ``values`` (of ``episode_dtype``) as stored: C-contiguous ``dtype``; with a ``scale``,
        values * scale rounded to the nearest and saturated to ``dtype``'s range, in one pass (OpenCV's
        saturating multiply for 8- and 16-bit integers)."""
        if self.scale is None:
            return np.ascontiguousarray(values, dtype=self.dtype)
        values = np.ascontiguousarray(values, dtype=self.episode_dtype)
        if self.dtype in _SATURATING and values.dtype in (np.float32, np.float64) and values.ndim >= 2:
            import cv2  # here: reading a store needs no OpenCV

            flat = values.reshape(-1, values.shape[-1])  # 2-D: OpenCV would read a third dim as channels
            return cv2.multiply(flat, self.scale, dtype=_SATURATING[self.dtype]).reshape(values.shape)
        info = np.iinfo(self.dtype) if np.dtype(self.dtype).kind in "iu" else None
        scaled = np.rint(values * self.scale)
        return (scaled if info is None else np.clip(scaled, info.min, info.max)).astype(self.dtype)

    def loaded(self, rows: np.ndarray) -> np.ndarray:
        """Stored ``rows`` as the episode holds them: ``rows / scale`` in ``episode_dtype`` where a scale is
        declared, else the stored rows as they are."""
        return rows if self.scale is None else rows.astype(self.episode_dtype) / self.scale

    def is_fill(self, rows: np.ndarray) -> np.ndarray:
        """Per row: True where every value equals the fill value (a missing chunk, never written data)."""
        flat = rows.reshape(len(rows), -1)
        if isinstance(self.fill_value, float) and np.isnan(self.fill_value):
            return np.isnan(flat).any(axis=1)
        return (flat == self.fill_value).all(axis=1) if self.fill_value != 0 else np.zeros(len(rows), bool)


def create_group(
    parent: zarr.Group, name: str, attributes: dict, arrays: dict[str, tuple[ArraySpec, dict[str, int]]]
) -> tuple[zarr.Group, dict[str, zarr.Array]]:
    """A new group ``name`` in ``parent`` (with ``attributes``) holding the ``arrays`` (path inside the group ->
    (spec, dims); intermediate groups are made), each one chunk long and holding nothing: the room the writer's
    first episodes fill without growing the array (rows past the committed end are invisible), so the first
    commit writes no array metadata. Two batches of writes (``append.store_writes``): the group's
    ``zarr.json`` first (nothing under it is orphaned), then every other document. The documents are zarr's
    own, built in memory and never read back: an array's by zarr's ``create_array`` once per process and
    (spec, dims), a group's from zarr's ``GroupMetadata``. (``Group.create_array`` would check and write every
    parent group for each array: a dozen store round trips per array.)"""
    from .append import Put, store_writes  # the writer's; reading a store needs neither

    where = parent.store_path / name
    documents = _array_documents([(spec, dims) for spec, dims in arrays.values()])
    prototype = default_buffer_prototype()
    group_meta = GroupMetadata(attributes=attributes)
    inner = GroupMetadata().to_buffer_dict(prototype)["zarr.json"].to_bytes()  # an intermediate group's
    folders = sorted(
        {"/".join(parts[:i]) for parts in (path.split("/") for path in arrays) for i in range(1, len(parts))}
    )
    store_writes(
        [Put(where / "zarr.json", group_meta.to_buffer_dict(prototype)["zarr.json"].to_bytes())]
    )  # first: nothing under it is orphaned
    store_writes(
        [Put(where / folder / "zarr.json", inner) for folder in folders]
        + [Put(where / path / "zarr.json", doc) for path, (doc, _) in zip(arrays, documents)]
    )
    group = zarr.Group(AsyncGroup(metadata=group_meta, store_path=where))
    handles = {
        path: zarr.Array(AsyncArray(metadata=meta, store_path=where / path))
        for path, (_, meta) in zip(arrays, documents)
    }
    return group, handles


_DOCUMENTS: dict[
    tuple, tuple[bytes, ArrayV3Metadata]
] = {}  # (spec, dims) -> zarr's document of the new array, its metadata


def _array_documents(wanted: list[tuple[ArraySpec, dict[str, int]]]) -> list[tuple[bytes, ArrayV3Metadata]]:
    """zarr's ``zarr.json`` (and metadata) of each new, one chunk long array; those not made before in this
    process are made by zarr's ``create_array`` in memory, all at once."""
    keys = [(spec, tuple(sorted(dims.items()))) for spec, dims in wanted]
    missing = {key: (spec, dims) for key, (spec, dims) in zip(keys, wanted) if key not in _DOCUMENTS}
    if missing:
        docs: dict = {}

        async def build():
            scratch = await zarr.api.asynchronous.group(store=MemoryStore(docs))
            return await asyncio.gather(
                *(
                    scratch.create_array(
                        str(i), **spec._create_args(spec.chunk_shape(**dims)[:1] + spec.tail(**dims), dims)
                    )
                    for i, (spec, dims) in enumerate(missing.values())
                )
            )

        made = sync(build())
        for i, (key, array) in enumerate(zip(missing, made)):
            _DOCUMENTS[key] = (docs[f"{i}/zarr.json"].to_bytes(), array.metadata)
    return [_DOCUMENTS[key] for key in keys]


@cache
def specs(kind: str, schema: str = CURRENT) -> dict[str, ArraySpec]:
    """name -> ArraySpec for ``kind`` 'segment' or 'camera', in the schema's order."""
    return {
        name: ArraySpec(**{f.name: getattr(a, f.name) for f in fields(ArrayField)})
        for name, a in schemas.array_fields(kind, schema).items()
    }


def spec(kind: str, name: str) -> ArraySpec:
    return specs(kind)[name]
