"""Stores on object storage (``s3://``, ``gs://``, any fsspec URL): recognising them and ranged frame reads.

zarr reaches these stores through its ``FsspecStore``; this module adds what the local code paths do with
the file system: checking that a URL holds an e2data store, and reading one frame as **one ranged GET of
its bytes** (the analogue of the local ``os.pread`` path). A frame's bytes lie in the uncompressed 1 MiB
chunks of ``cameras/<name>/frames`` at ``[offset, offset + length)`` (``frame_index``), so the byte range
inside the chunk object follows from the zarr metadata alone; a frame that straddles a chunk boundary is two
ranges. ``read_ranges`` fetches the frames of a whole sample or batch with one ``cat_ranges`` call (the
GETs run concurrently on fsspec's event loop).

Credentials and endpoints come from the file system's own configuration: for S3 the standard
``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY`` / ``AWS_SESSION_TOKEN`` / ``AWS_PROFILE`` /
``AWS_DEFAULT_REGION`` and ``AWS_ENDPOINT_URL`` (read by botocore), for GCS
``GOOGLE_APPLICATION_CREDENTIALS``; any fsspec option can also be set as ``FSSPEC_<PROTOCOL>_<OPTION>``
(e.g. ``FSSPEC_S3_ENDPOINT_URL``, ``FSSPEC_S3_ANON=true``), which fsspec applies to every file system it
creates, zarr's included.

What the design needs from the object store (docs/scaling.md): read-after-write consistency for a PUT
(a reader that sees an object's new version also sees every object PUT before it) and atomic replacement
of an object (a GET returns the old or the new version, never a mix). A writer PUTs an episode's chunks
first and commits it by one PUT of its segment's ``zarr.json``; S3 (since December 2020), GCS and Azure Blob
give both guarantees, as does MinIO.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..errors import E2DataError

if TYPE_CHECKING:
    import zarr


def is_url(path) -> bool:
    """Whether a store path is a URL: the one rule of ``e2data.store`` (``layout``, ``reader``, ``compact`` ask here).

    A URL (``<protocol>://...``: ``s3://bucket/s.zarr``, ``gs://...``, ``memory://...``, and ``file:///data/s.zarr``,
    which goes through fsspec's local file system like any other URL) is opened, created and read through fsspec
    (this module). Anything else is a local path, read with plain file I/O: relative or absolute, a
    ``pathlib.Path``, a Windows path (``C:\\data\\s.zarr``)."""
    return "://" in str(path)


def storage_options(url: str) -> dict:
    """The fsspec options e2data adds for ``url`` (passed to zarr and used for ranged reads).

    For S3, ``max_concurrency=1`` unless configured otherwise: with more, s3fs sends a HEAD before every
    whole-object GET to decide on a concurrent download, which objects of at most 1 MiB (every chunk of a store)
    never need."""
    import fsspec.config

    protocol = str(url).split("://", 1)[0]
    if protocol in ("s3", "s3a") and "max_concurrency" not in fsspec.config.conf.get("s3", {}):
        return {"max_concurrency": 1}
    return {}


def filesystem(url: str):
    """(fsspec file system, path inside it) for ``url``; options from the environment (see the module doc)."""
    import fsspec

    try:
        return fsspec.url_to_fs(url, **storage_options(url))
    except ImportError as exc:  # the protocol's package (s3fs, gcsfs, ...) is not installed
        raise E2DataError(f"{url}: {exc} (object stores need e.g. pip install 'e2data[scale]' for s3://)") from None
    except ValueError as exc:
        raise E2DataError(f"{url}: {exc}") from None


def _try(fn, *args):
    """``fn(*args)``, or the exception it raised."""
    try:
        return fn(*args)
    except Exception as exc:
        return exc


def _describe(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def root_metadata(url: str) -> dict | None:
    """The parsed root ``zarr.json`` of ``url``, or None where there is none; one-line errors otherwise."""
    fs, path = filesystem(url)
    try:
        return json.loads(fs.cat_file(f"{path}/zarr.json"))
    except FileNotFoundError:
        return None
    except ValueError:
        raise E2DataError(f"{url}: zarr.json is not valid JSON") from None
    except Exception as exc:  # credentials, endpoint, permissions: name the cause in one line
        raise E2DataError(f"cannot read {url}: {_describe(exc)}") from None


def holds_objects(url: str) -> bool:
    """True when anything is stored under ``url`` (one listing request)."""
    fs, path = filesystem(url)
    fs.invalidate_cache()  # listings are cached per file system instance; this must see the store as it is now
    try:
        return bool(fs.ls(path, detail=False))
    except FileNotFoundError:
        return False
    except Exception as exc:
        raise E2DataError(f"cannot list {url}: {_describe(exc)}") from None


def check_bucket(url: str) -> None:
    """Fail with one line when the bucket (first path component) of ``url`` does not exist or is unreachable."""
    fs, path = filesystem(url)
    bucket = path.split("/", 1)[0]
    try:
        ok = fs.exists(bucket)
    except Exception as exc:
        raise E2DataError(f"cannot reach {url}: {_describe(exc)}") from None
    if not ok:
        raise E2DataError(f"{url}: the bucket {bucket!r} does not exist (create it first)")


def forget_listings(group: zarr.Group) -> None:
    """Drop the directory listings that the file system under ``group`` has cached (fsspec caches them per
    instance, for the life of the process): an opened store must list the segments as they are now, or a
    long-lived process (a Dask worker running its second shard) would miss segments written since."""
    fs = getattr(group.store, "fs", None)
    if fs is not None:
        fs.invalidate_cache()


@dataclass(frozen=True)
class ByteRange:
    path: str
    start: int
    end: int


class RangedBytes:
    """Byte ranges of a 1-D uint8 zarr array on an fsspec store, read with ranged GETs of its chunk objects.

    Only arrays whose only codec is ``bytes`` (no compression) qualify; ``RangedBytes.plain(arr)`` says so."""

    def __init__(self, arr: zarr.Array, fs, root_path: str):
        self.arr, self.fs = arr, fs
        self.chunk = int(arr.chunks[0])
        self.base = f"{root_path.rstrip('/')}/{arr.path}"

    @staticmethod
    def plain(arr: zarr.Array) -> bool:
        from zarr.codecs import BytesCodec

        codecs = arr.metadata.codecs
        return len(codecs) == 1 and isinstance(codecs[0], BytesCodec)

    def ranges(self, offset: int, length: int) -> list[ByteRange]:
        out, pos, end = [], offset, offset + length
        while pos < end:
            ci, within = divmod(pos, self.chunk)
            n = min(end - pos, self.chunk - within)
            out.append(ByteRange(f"{self.base}/{self.arr.metadata.encode_chunk_key((ci,))}", within, within + n))
            pos += n
        return out

    def zarr_read(self, offset: int, length: int) -> bytes:
        return self.arr[offset : offset + length].tobytes()

    def read(self, offset: int, length: int) -> bytes:
        return read_ranges([(self, offset, length)])[0]


def read_ranges(requests: list[tuple[RangedBytes, int, int]]) -> list[bytes]:
    """The bytes of every ``(array, offset, length)`` request, fetched with one concurrent ``cat_ranges``.

    A chunk that was never written (all fill values) is read through zarr instead."""
    if not requests:
        return []
    fs = requests[0][0].fs
    pieces = [(i, r) for i, (arr, off, n) in enumerate(requests) for r in arr.ranges(off, n)]
    got = fs.cat_ranges(
        [r.path for _, r in pieces], [r.start for _, r in pieces], [r.end for _, r in pieces], on_error="return"
    )
    parts: list[list[bytes]] = [[] for _ in requests]
    failed: set[int] = set()
    for (i, _), data in zip(pieces, got):
        if isinstance(data, FileNotFoundError):
            failed.add(i)
        elif isinstance(data, BaseException):
            raise E2DataError(f"cannot read frame bytes from {requests[i][0].base}: {_describe(data)}")
        else:
            parts[i].append(data)
    return [
        requests[i][0].zarr_read(requests[i][1], requests[i][2]) if i in failed else b"".join(p)
        for i, p in enumerate(parts)
    ]


class RemoteRoot:
    """The object-store side of an opened store: its file system and root path, for ranged reads and for
    the metadata documents that opening the store reads (``get``, ``list_dir``: the methods of
    ``layout.LocalDocuments``)."""

    def __init__(self, url: str):
        self.url = url
        self.fs, self.path = filesystem(url)

    def get(self, keys: list[str]) -> list[bytes | None]:
        """The bytes of each key (a path below the root), None where there is no such object: one GET per
        key, all at once on the file system's event loop where it has one (s3fs, gcsfs)."""
        paths = [f"{self.path}/{key}" for key in keys]
        if getattr(self.fs, "async_impl", False):
            import asyncio

            from fsspec.asyn import sync

            async def fetch():
                return await asyncio.gather(*map(self.fs._cat_file, paths), return_exceptions=True)

            got = sync(self.fs.loop, fetch)
        else:
            got = [_try(self.fs.cat_file, p) for p in paths]
        out = []
        for path, data in zip(paths, got):
            if isinstance(data, FileNotFoundError):
                out.append(None)
            elif isinstance(data, BaseException):
                raise E2DataError(f"cannot read {self.url}: {path}: {_describe(data)}")
            else:
                out.append(data)
        return out

    def list_dir(self, prefix: str) -> list[str]:
        """Names of the objects and prefixes directly below ``prefix``, as stored now (one LIST request per
        1,000 names; the file system's cached listings are dropped first)."""
        where = f"{self.path}/{prefix}".rstrip("/")
        self.fs.invalidate_cache(where)
        try:
            return [p.rstrip("/").rsplit("/", 1)[-1] for p in self.fs.ls(where, detail=False)]
        except FileNotFoundError:
            return []
        except Exception as exc:
            raise E2DataError(f"cannot list {self.url}/{prefix}: {_describe(exc)}") from None

    def byte_array(self, arr: zarr.Array) -> RangedBytes | None:
        """A ranged reader for ``arr``, or None when its chunks are compressed (then zarr reads it)."""
        return RangedBytes(arr, self.fs, self.path) if RangedBytes.plain(arr) else None


def store_state(url: str) -> str:
    """What ``url`` holds: 'store' (an e2data root), 'creating' (a bare zarr group: another process is
    creating the store right now), 'empty' (no objects) or 'foreign' (anything else)."""
    from .layout import ROOT_ATTR

    meta = root_metadata(url)
    if meta is None:
        return "foreign" if holds_objects(url) else "empty"
    attrs = meta.get("attributes") or {}
    if ROOT_ATTR in attrs:
        return "store"
    return "creating" if meta.get("node_type") == "group" and not attrs else "foreign"
