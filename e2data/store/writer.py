"""Appending episodes to a store: one writer per worker, its own segments, no locks.

A worker writes rows past the committed end of its segment, then commits by rewriting the segment's
``zarr.json`` attributes (an atomic replace on local disks, an atomic PUT on object stores) with the
episode record appended. Killed workers leave only invisible rows; reruns skip committed keys, and an
episode whose identity (source, source id, content options; a copy's: ``copy_identity``) is already committed
is not written again.
On a local store a commit is durable by default (``durable=True``, ``store/durable.py``): every file the
episode wrote is flushed before the record that names it, and the record's directory after its rename.

The arrays follow the schema (``store/arrays.py``): every array whose ``episode_field`` the episode (or a
camera) holds is written from it in the stored dtype (``ArraySpec.stored``: depth metres -> uint16 mm), the
optional ones only where recorded (a segment's episodes all record the same ones: ``_signature``), and those
marked ``digest`` are folded into the record's content digest. The writer computes the rest: the targets
and their mask, the encoded frames and their index (and, for a video encoding, each step's position in its
GOP: ``store/video.py``). A store copy's JPEG bytes, and its video packets where they are of the writer's
codec, crf and gop (``StoreWriter.copies``), are stored as they are: no decode, no encode.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zarr
from isal.isal_zlib import crc32

from .. import images as imgs
from .. import profiling
from .._version import __version__
from ..episode import Episode, Parent
from ..schemas import optional_fields
from ..selection import ID_LENGTH
from ..targets import TargetSpec, compute_targets, future_indices, gripper_for_targets
from .append import ByteAppender, ChunkAppender, Put, store_writes, write_all
from .arrays import create_group
from .arrays import specs as array_specs
from .commits import Commits
from .commits import io_errors as _io
from .durable import Pending, local_dir
from .durable import commit as durable_commit
from .index import StoreIndex
from .layout import SEGMENTS, create_or_open, jsonable
from .records import RecordTable
from .records import encode as record_table

SELECTION_OPTIONS = ("success_only",)  # run options that choose episodes without changing any
_RECORDS = "@@e2data-records@@"  # placeholder of the record list in a segment's serialised metadata


@dataclass
class RunInfo:
    """Identity and provenance of one conversion run. Shards of one run share ``key``."""

    source: str
    input: str
    options: dict[str, Any] = field(default_factory=dict)
    shard: tuple[int, int] = (0, 1)
    session: str = field(
        default_factory=lambda: uuid.uuid4().hex[:16]
    )  # one invocation (all its shards); not in the key

    @property
    def key(self) -> str:
        ident = json.dumps(
            {"source": self.source, "input": self.input, "options": self.options}, sort_keys=True, default=str
        )
        return f"{self.source}-{hashlib.sha1(ident.encode()).hexdigest()[:10]}"

    def identity(self, source: str, source_id: str) -> str:
        """An episode's identity: its source, its source id and the options that change its content (not the
        input's path or a hash of files, not selection options): equal wherever and whenever it is converted.
        A copy of a stored episode has its identity from ``copy_identity`` instead."""
        content = {k: v for k, v in self.options.items() if k not in SELECTION_OPTIONS}
        ident = json.dumps({"source": source, "source_id": source_id, "options": content}, sort_keys=True, default=str)
        return hashlib.sha1(ident.encode()).hexdigest()

    def provenance(self) -> dict:
        return {
            "key": self.key,
            "converter": self.source,
            "e2data_version": __version__,
            "input": self.input,
            "options": jsonable(self.options),
            "shard": list(self.shard),
        }


def copy_identity(
    parent: Parent, spec: TargetSpec, encoding: str, quality: int, video: tuple | None = None, copied: bool = False
) -> str:
    """The identity of a copy of the stored episode ``parent`` (the store source) written with target spec
    ``spec`` and frame ``encoding``/``quality`` (``video``: the (crf, gop) of a video encoding; ``copied``:
    every camera's frames are the parent's video packets, stored as they are: ``StoreWriter.copies``).
    It is the parent's own where the copy has the same content: no ``parent.changes``, the parent's horizon,
    stride and encoding, and the same pixels, which a JPEG or PNG copy always has (JPEG bytes copied, PNG
    lossless) and a video copy only when ``copied`` (re-encoded, it is another generation of a lossy codec).
    Every store holding it, its curated subsets and byte copies then agree on it (``merge`` keeps it once).
    Else it is a new identity that hashes the parent's with the changes and the stored form."""
    same = (parent.horizon, parent.stride, parent.encoding) == (spec.horizon, spec.stride, encoding)
    if same and not parent.changes and (encoding not in imgs.VIDEO_CODECS or copied):
        return parent.identity
    derived = {
        "parent": parent.identity,
        "changes": parent.changes,
        "horizon": spec.horizon,
        "stride": spec.stride,
        "encoding": encoding,
        "quality": quality,
        **({"video": list(video)} if video else {}),
    }
    return hashlib.sha1(json.dumps(derived, sort_keys=True, default=str).encode()).hexdigest()


def _present(obj, kind: str) -> list[tuple[str, np.ndarray]]:
    """(array name, values) of the schema's optional arrays that ``obj`` (an Episode or a Camera) records."""
    return [(f.name, v) for f in optional_fields(kind) if (v := getattr(obj, f.attribute, None)) is not None]


def _signature(ep: Episode, spec: TargetSpec, encoding: str) -> tuple:
    """What a segment's arrays depend on: episodes with equal signatures share a segment."""
    cams = tuple(
        sorted(
            (n, c.width, c.height, tuple((name, v.shape[1:]) for name, v in _present(c, "camera")))
            for n, c in ep.cameras.items()
        )
    )
    return (cams, tuple((name, v.shape[1:]) for name, v in _present(ep, "segment")), spec.horizon, encoding)


def _named_dims(spec, values: np.ndarray, dims: dict[str, int]) -> dict[str, int]:
    """``dims`` plus the sizes of ``values`` at the spec's named dims that ``dims`` does not fix (joints' J)."""
    free = {d: int(n) for d, n in zip(spec.shape[1:], values.shape[1:]) if isinstance(d, str) and d not in dims}
    return {**dims, **free}


class _Segment:
    """The segment a writer appends to, with everything it needs kept in memory between commits: the array
    handles (opened once, at creation) and their appenders (each array's partly filled last chunk), the
    committed records, the committed rows and, per camera, the end of the committed frame bytes (nothing is
    read back from the store while writing)."""

    def __init__(self, group: zarr.Group, sig: tuple, arrays: dict[str, zarr.Array], pending: Pending | None = None):
        self.group, self.sig, self.arrays = group, sig, arrays
        self.appenders = {
            path: ByteAppender(a) if path.endswith("/frames") else ChunkAppender(a) for path, a in arrays.items()
        }
        self.table = RecordTable()  # the committed records, each serialised once (store/records.py)
        self.records = self.table.records
        self.rows = 0
        self.frame_end: dict[str, int] = {}
        head = group.metadata.to_dict()
        head["attributes"] = {**head.get("attributes", {}), "episodes": _RECORDS}
        self._head = json.dumps(head, allow_nan=False)
        self._where = group.store_path / "zarr.json"
        self.durable, self.abandoned = pending is not None, False  # abandoned: a commit of it failed
        if pending is not None:  # a durable writer's segment: its documents are flushed at its first commit
            pending.tree(local_dir(group))
            self._where = os.path.join(local_dir(group), "zarr.json")

    def commit(self, record: dict) -> None:
        """Add ``record`` to the segment's records: the writer's next commit publishes it (``store/commits.py``)."""
        self.table.append(record)

    def body(self) -> bytes:
        """The segment's ``zarr.json`` with every record of its table. Only records added since the last call
        are serialised; the others are kept as JSON text, so a commit costs the file write, not re-encoding
        the whole list."""
        return self._head.replace(f'"{_RECORDS}"', self.table.json(), 1).encode()

    def publish(self, body: bytes, pending: Pending | None = None) -> None:
        """One write of the segment's ``zarr.json``: on a durable writer's local segment a durable replace,
        ``pending``'s files flushed first (``durable.commit``); else an atomic replace or one PUT."""
        if self.durable:
            durable_commit(self._where, body, pending)
        else:
            store_writes([Put(self._where, body)])


class StoreWriter:
    """Write normalised episodes into ``path`` (created if needed).

    ``encoding`` is 'jpeg' (``quality`` recorded), 'png' (lossless) or a video codec, 'av1' or 'h264'
    (``images.VIDEO_CODECS``: each episode-camera one stream of closed GOPs of ``gop`` frames at rate factor
    ``crf``, the codec's defaults where None; ``store/video.py``). JPEG bytes that a source already holds at the
    stored size are kept unchanged, and so are a video store's packets (``Camera.packets``, from the store
    source) of this writer's codec, crf and gop: their GOPs and positions are stored as they are (``copies``),
    so the copy decodes to the source's pixels exactly and keeps its identity (``copy_identity``).

    ``durable`` (a local store): each commit first flushes every file the episode wrote (``store/durable.py``:
    one ``fdatasync`` per file, one ``fsync`` per changed directory), so a commit survives a power loss; False
    (``--no-fsync``) for scratch stores, whose last commits may then name bytes lost with the page cache. On
    object stores a PUT is durable either way.

    ``write(..., wait=False)`` (the conversion pipeline's) returns once the episode's rows are written; its
    durable commit runs on a thread while the next episode is made (``store/commits.py``; the next write
    waits for it before its own); ``wait()`` returns once every episode written is committed and raises the
    error of a failed commit. A process killed meanwhile loses only the episode not committed yet.
    """

    def __init__(
        self,
        path,
        run: RunInfo,
        *,
        encoding: str = "jpeg",
        quality: int = 95,
        targets: TargetSpec = TargetSpec(),
        max_episodes_per_segment: int = 256,
        durable: bool = True,
        crf: int | None = None,
        gop: int | None = None,
    ):
        self.video = imgs.video_settings(encoding, crf, gop)  # (crf, gop) of a video encoding, else None
        self.path, self.run, self.encoding, self.quality, self.spec = path, run, encoding, quality, targets
        self.max_eps = max_episodes_per_segment
        self.root = _io(path, "open", lambda: create_or_open(path))
        self._committed = StoreIndex.read(self.root).identities()  # identities already in the store
        self._seg: _Segment | None = None
        folder = local_dir(self.root) if durable else None
        self._commits = Commits(path, None if folder is None else Pending())  # Pending: what the next flushes
        if folder is not None:  # the store may be new: its documents and folders, at the first commit
            for doc in ("zarr.json", f"{SEGMENTS}/zarr.json"):
                self._commits.pending.wrote(os.path.join(folder, doc), new=True)
            self._commits.pending.dirs.add(os.path.dirname(os.path.abspath(folder)))

    # ------------------------------------------------------------------ creation
    def _new_segment(self, ep: Episode, sig: tuple) -> _Segment:
        i, n = self.run.shard
        name = f"{self.run.key}-s{i:04d}of{n:04d}-{uuid.uuid4().hex[:8]}"
        H = self.spec.horizon
        wanted = {}  # array path in the segment -> (spec, dims)
        seg_specs, present = array_specs("segment"), dict(_present(ep, "segment"))
        dims = {"H": H}
        for array_name, values in present.items():
            dims = _named_dims(seg_specs[array_name], values, dims)
        for array_name, spec in seg_specs.items():
            if not spec.optional or array_name in present:
                wanted[array_name] = (spec, dims)
        cams_attr = {}
        cam_specs = array_specs("camera")
        for cname, cam in ep.cameras.items():
            present = dict(_present(cam, "camera"))
            cam_dims = {"H": H, "Hpx": cam.height, "Wpx": cam.width}
            for array_name, values in present.items():
                cam_dims = _named_dims(cam_specs[array_name], values, cam_dims)
            for array_name, spec in cam_specs.items():
                if not spec.optional or array_name in present or (array_name == "gop_position" and self.video):
                    wanted[f"cameras/{cname}/{array_name}"] = (spec, cam_dims)
            cams_attr[cname] = {
                "width": int(cam.width),
                "height": int(cam.height),
                "encoding": self.encoding,
                "quality": int(self.quality) if self.encoding == "jpeg" else None,
                "wrist": bool(cam.wrist),
            }
            if self.video:
                codec = imgs.VIDEO_CODECS[self.encoding]
                crf, gop = self.video
                cams_attr[cname].update(crf=crf, gop=gop, pix_fmt=codec.pix_fmt, encoder=codec.encoder)
        attrs = {
            "run": self.run.provenance(),
            "cameras": cams_attr,
            "targets": self.spec.as_attrs(),
            "episodes": record_table([]),
        }
        g, arrays = create_group(self.root[SEGMENTS], name, attrs, wanted)
        return _Segment(g, sig, arrays, self._commits.pending)

    def _segment_for(self, ep: Episode) -> _Segment:
        sig = _signature(ep, self.spec, self.encoding)
        seg = self._seg
        if seg is None or seg.abandoned or seg.sig != sig or len(seg.records) >= self.max_eps:
            self._seg = self._new_segment(ep, sig)
        return self._seg

    # ------------------------------------------------------------------ writing
    def copies(self, cam) -> bool:
        """Whether ``cam``'s frames are stored as its video packets (``Camera.packets``), unchanged: they are of
        this writer's codec, crf and gop. Nothing is decoded or encoded then; the stored GOPs, their positions
        and so every decoded pixel are the source's."""
        p = cam.packets
        return p is not None and self.video is not None and (p.codec, p.crf, p.gop) == (self.encoding, *self.video)

    def _encoded_frames(self, cam) -> tuple[list[bytes], np.ndarray | None]:
        """(one stored byte string per step, the steps' GOP positions of a video encoding or None)."""
        if cam.jpeg is not None and self.encoding == "jpeg":
            return [bytes(b) for b in cam.jpeg], None  # keep the source's JPEG bytes
        if self.copies(cam):
            return [bytes(b) for b in cam.packets.packets], np.asarray(cam.packets.positions, np.int16)
        if cam.rgb is not None:
            rgb = cam.rgb
        elif cam.jpeg is not None:
            rgb = np.stack([imgs.decode(b) for b in cam.jpeg])
        else:  # another codec, crf or gop: decoded here, encoded below
            from .video import decode_stream

            p = cam.packets
            rgb = decode_stream(p.codec, p.packets, p.positions, cam.width, cam.height)
        if self.video:
            from .video import encode

            return encode(rgb, self.encoding, *self.video)
        return imgs.encode_many(rgb, self.encoding, self.quality), None

    def write(self, ep: Episode, key: str, ordinal: int, wait: bool = True) -> dict | None:
        """Normalise, compute targets, append and commit one episode; returns its record, or None when an
        episode with the same identity is already committed (nothing is written then). With ``wait=False`` the
        commit may still be running when it returns (see the class); ``wait()`` waits for it.

        A full disk or a store that became read-only raises one E2DataError line; the store stays valid
        (the rows written so far are past the committed end and invisible).

        With profiling on (``e2data.profiling``) the thread's CPU time is charged to the phases normalise
        (``Episode.normalise``), segment (a new segment's documents), rows (the arrays' rows in their stored
        dtypes, the frames' sizes, crc32s and offsets, the content digest), targets, one phase per scaled array
        (``depth``: metres -> uint16 mm), encode (chunks: zstd, crc32c), files (chunk files, frame bytes,
        metadata growth) and commit (a durable writer's flushes, the record and the segment's ``zarr.json``; with
        ``wait=False`` these run on the commit's thread, not charged)."""
        clock = profiling.clock()  # CPU seconds per phase (a no-op unless profiling is on)
        clock.start()
        ep.normalise()
        clock.lap("normalise")
        if ep.parent is None:
            identity = self.run.identity(ep.source, str(ep.source_id))
        else:  # a copy of a stored episode: its identity, or one derived from it that records the parent
            copied = all(self.copies(cam) for cam in ep.cameras.values())
            identity = copy_identity(ep.parent, self.spec, self.encoding, self.quality, self.video, copied)
            if identity != ep.parent.identity:
                ep.metadata["parent"] = ep.parent.identity[:ID_LENGTH]
        if identity in self._committed:
            return None
        record = _io(self.path, f"write episode {key}", lambda: self._append(ep, key, ordinal, identity, clock, wait))
        self._committed.add(identity)
        return record

    def wait(self) -> None:
        """Return once every episode written is committed (``write(wait=False)``); a failed commit is raised here
        as one line, and the writer goes on in a new segment."""
        self._commits.wait()

    def _append(self, ep: Episode, key: str, ordinal: int, identity: str, clock, wait: bool = True) -> dict:
        seg = self._segment_for(ep)
        clock.lap("segment")
        T, start = len(ep), seg.rows
        rows: dict[str, np.ndarray] = {}  # array path -> the episode's rows, written at `start`
        digest = 0  # the content digest (validate.content_digest): crc32 (ISA-L's, zlib's values) of the stored bytes

        def put(path: str, data: np.ndarray) -> None:  # a computed array's rows
            rows[path] = np.ascontiguousarray(data, dtype=seg.arrays[path].dtype)

        def put_fields(obj, kind: str, base: str = "") -> None:
            """The rows of every array of ``kind`` that ``obj`` (the Episode, a Camera) holds, in the stored
            dtype (``ArraySpec.stored``), folded into the digest where the schema says so."""
            nonlocal digest
            for name, spec in array_specs(kind).items():
                values = None if spec.attribute is None else getattr(obj, spec.attribute, None)
                if values is None:
                    continue
                if spec.scale is not None:
                    clock.lap("rows")
                rows[base + name] = data = spec.stored(values)
                if spec.scale is not None:
                    clock.lap(name)  # a scaled array's conversion (depth: metres -> uint16 mm)
                if spec.digest:
                    digest = crc32(data, digest)

        put_fields(ep, "segment")
        _, mask = future_indices(T, self.spec)
        put("targets_mask", mask)
        g_target = gripper_for_targets(ep.gripper, ep.gripper_cmd)
        cams_rec, frame_bytes, frame_ends = {}, {}, {}
        clock.lap("rows")
        # every camera's targets in one call (the camera-independent part computed once)
        cam_targets = compute_targets(
            np.stack([cam.T_base_cam for cam in ep.cameras.values()]), ep.ee_pose, g_target, self.spec
        )
        clock.lap("targets")
        for cname, cam, cam_target in zip(ep.cameras, ep.cameras.values(), cam_targets):
            base = f"cameras/{cname}"
            put_fields(cam, "camera", f"{base}/")
            put(f"{base}/targets", cam_target)
            frames, positions = self._encoded_frames(cam)
            if positions is not None:
                put(f"{base}/gop_position", positions)
            lengths = np.array([len(b) for b in frames], dtype=np.int64)
            crcs = np.array([crc32(b) for b in frames], dtype=np.int64)
            digest = crc32(crcs.tobytes(), digest)
            byte0 = seg.frame_end.get(cname, 0)
            offsets = byte0 + np.concatenate([[0], np.cumsum(lengths)[:-1]])
            put(f"{base}/frame_index", np.stack([offsets, lengths, crcs], axis=1))
            frame_bytes[cname] = (byte0, frames)
            frame_ends[cname] = byte0 + int(lengths.sum())
            cams_rec[cname] = {
                "calibrated": bool(cam.calibrated),
                "wrist": bool(cam.wrist),
                "calibration": jsonable(cam.calibration),
            }
        clock.lap("rows")
        writes = [(seg.appenders[path], start, data) for path, data in rows.items()]
        writes += [(seg.appenders[f"cameras/{c}/frames"], byte0, data) for c, (byte0, data) in frame_bytes.items()]
        write_all(writes, clock, self._commits.pending)
        nbytes = sum(data.nbytes for data in rows.values()) + sum(
            frame_ends[c] - byte0 for c, (byte0, _) in frame_bytes.items()
        )
        record = {
            "run": self.run.key,
            "ordinal": int(ordinal),
            "key": str(key),
            "source": ep.source,
            "source_id": str(ep.source_id),
            "start": int(start),
            "stop": int(start + T),
            "cameras": cams_rec,
            "language": [s for s in ep.language if s and s.strip()],
            "task": ep.task,
            "robot": ep.robot,
            "success": None if ep.success is None else bool(ep.success),
            "identity": identity,
            "session": self.run.session,
            "digest": int(digest),
            "bytes": int(nbytes),
            "committed": time.time(),
            "metadata": jsonable(ep.metadata),
        }
        self._commits.settle()  # the commit before this one is published first
        seg.commit(record)
        self._commits.stage(seg, key)
        seg.rows = start + T
        seg.frame_end.update(frame_ends)
        self._commits.publish(wait)
        clock.lap("commit")
        return record
