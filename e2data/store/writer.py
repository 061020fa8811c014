"""Appending episodes to a store: one writer per worker, its own segments, no locks.

A worker writes rows past the committed end of its segment, then commits by rewriting the segment's
``zarr.json`` attributes (an atomic replace on local disks, an atomic PUT on object stores) with the
episode record appended. Killed workers leave only invisible rows; reruns skip committed keys, and an
episode whose identity (source, source id, content options) is already committed is not written again.
"""

from __future__ import annotations

import hashlib
import json
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import zarr
from isal.isal_zlib import crc32

from .. import images as imgs
from .._version import __version__
from ..episode import Episode
from ..errors import E2DataError
from ..targets import TargetSpec, compute_targets, future_indices, gripper_for_targets
from .append import ByteAppender, ChunkAppender, Put, store_writes
from .arrays import create_group
from .arrays import specs as array_specs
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
        input's path or a hash of files, not selection options): equal wherever and whenever it is converted."""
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


def _signature(ep: Episode, spec: TargetSpec, encoding: str) -> tuple:
    cams = tuple(sorted((n, c.width, c.height, c.depth is not None) for n, c in ep.cameras.items()))
    return (
        cams,
        ep.gripper_cmd is not None,
        ep.ee_pose_cmd is not None,
        None if ep.joints is None else ep.joints.shape[1:],
        spec.horizon,
        encoding,
    )


class _Segment:
    """The segment a writer appends to, with everything it needs kept in memory between commits: the array
    handles (opened once, at creation) and their appenders (each array's partly filled last chunk), the
    committed records, the committed rows and, per camera, the end of the committed frame bytes (nothing is
    read back from the store while writing)."""

    def __init__(self, group: zarr.Group, sig: tuple, arrays: dict[str, zarr.Array]):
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

    def commit(self, record: dict) -> None:
        """Commit ``record``: one write of the segment's ``zarr.json`` with the record added (an atomic replace
        on local disks, one PUT on object stores). Only the new record is serialised; the others are
        kept as JSON text, so a commit costs the file write, not re-encoding the whole list."""
        self.table.append(record)
        body = self._head.replace(f'"{_RECORDS}"', self.table.json(), 1)
        try:
            store_writes([Put(self._where, body.encode())])
        except BaseException:
            self.table.pop()
            raise


class StoreWriter:
    """Write normalised episodes into ``path`` (created if needed).

    ``encoding`` is 'jpeg' (``quality`` recorded) or 'png' (lossless). JPEG bytes that a source already
    holds at the stored size are kept unchanged.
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
    ):
        if encoding not in imgs.ENCODINGS:
            raise ValueError(f"encoding must be one of {imgs.ENCODINGS}")
        self.path, self.run, self.encoding, self.quality, self.spec = path, run, encoding, quality, targets
        self.max_eps = max_episodes_per_segment
        self.root = _io(path, "open", lambda: create_or_open(path))
        self._committed = StoreIndex.read(self.root).identities()  # identities already in the store
        self._seg: _Segment | None = None
        self.cpu = PhaseClock()  # CPU seconds per phase of ``write`` (printed by the benchmarks)

    # ------------------------------------------------------------------ creation
    def _new_segment(self, ep: Episode, sig: tuple) -> _Segment:
        i, n = self.run.shard
        name = f"{self.run.key}-s{i:04d}of{n:04d}-{uuid.uuid4().hex[:8]}"
        H = self.spec.horizon
        present = {
            "gripper_cmd": ep.gripper_cmd is not None,
            "ee_pose_cmd": ep.ee_pose_cmd is not None,
            "joints": ep.joints is not None,
        }
        dims = {"H": H, "J": 0 if ep.joints is None else ep.joints.shape[1]}
        wanted = {}  # array path in the segment -> (spec, dims)
        for array_name, spec in array_specs("segment").items():
            if not spec.optional or present[array_name]:
                wanted[array_name] = (spec, dims)
        cams_attr = {}
        for cname, cam in ep.cameras.items():
            for array_name, spec in array_specs("camera").items():
                if not spec.optional or (array_name == "depth" and cam.depth is not None):
                    wanted[f"cameras/{cname}/{array_name}"] = (spec, {"H": H, "Hpx": cam.height, "Wpx": cam.width})
            cams_attr[cname] = {
                "width": int(cam.width),
                "height": int(cam.height),
                "encoding": self.encoding,
                "quality": int(self.quality) if self.encoding == "jpeg" else None,
                "wrist": bool(cam.wrist),
            }
        attrs = {
            "run": self.run.provenance(),
            "cameras": cams_attr,
            "targets": self.spec.as_attrs(),
            "episodes": record_table([]),
        }
        g, arrays = create_group(self.root[SEGMENTS], name, attrs, wanted)
        return _Segment(g, sig, arrays)

    def _segment_for(self, ep: Episode) -> _Segment:
        sig = _signature(ep, self.spec, self.encoding)
        if self._seg is None or self._seg.sig != sig or len(self._seg.records) >= self.max_eps:
            self._seg = self._new_segment(ep, sig)
        return self._seg

    # ------------------------------------------------------------------ writing
    def _encoded_frames(self, cam) -> list[bytes]:
        if cam.jpeg is not None and self.encoding == "jpeg":
            return [bytes(b) for b in cam.jpeg]  # keep the source's JPEG bytes
        rgb = cam.rgb if cam.rgb is not None else np.stack([imgs.decode(b) for b in cam.jpeg])
        return imgs.encode_many(rgb, self.encoding, self.quality)

    def write(self, ep: Episode, key: str, ordinal: int) -> dict | None:
        """Normalise, compute targets, append and commit one episode; returns its record, or None when an
        episode with the same identity is already committed (nothing is written then).

        A full disk or a store that became read-only raises one E2DataError line; the store stays valid
        (the rows written so far are past the committed end and invisible)."""
        self.cpu.start()
        ep.normalise()
        self.cpu.lap("normalise")
        identity = self.run.identity(ep.source, str(ep.source_id))
        if identity in self._committed:
            return None
        record = _io(self.path, f"write episode {key}", lambda: self._append(ep, key, ordinal, identity))
        self._committed.add(identity)
        return record

    def _append(self, ep: Episode, key: str, ordinal: int, identity: str) -> dict:
        clock = self.cpu
        seg = self._segment_for(ep)
        clock.lap("segment")
        T, start = len(ep), seg.rows
        rows: dict[str, np.ndarray] = {}  # array path -> the episode's rows, written at `start`
        digest = 0  # the content digest (validate.content_digest): crc32 over the stored bytes
        # crc32 is zlib's CRC-32 computed by ISA-L (same values, ~15x zlib 1.2's speed: the frames' crc32 was
        # 20 % of the writer at 150 steps, benchmarks/bench_droid.py)

        def put(path: str, data: np.ndarray, fold: bool = False) -> None:
            nonlocal digest
            rows[path] = data = np.ascontiguousarray(data, dtype=seg.arrays[path].dtype)
            if fold:
                digest = crc32(data, digest)

        put("timestamp", ep.timestamps, fold=True)
        put("ee_pose", ep.ee_pose, fold=True)
        put("gripper", ep.gripper, fold=True)
        if ep.gripper_cmd is not None:
            put("gripper_cmd", ep.gripper_cmd)
        if ep.ee_pose_cmd is not None:
            put("ee_pose_cmd", ep.ee_pose_cmd)
        if ep.joints is not None:
            put("joints", ep.joints)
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
            put(f"{base}/K", cam.K, fold=True)
            put(f"{base}/pose", cam.T_base_cam, fold=True)
            put(f"{base}/targets", cam_target)
            if cam.depth is not None:
                clock.lap("rows")
                put(f"{base}/depth", _depth_mm(cam.depth))
                clock.lap("depth")
            frames = self._encoded_frames(cam)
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
        _write_all(writes, clock)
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
        seg.commit(record)
        seg.rows = start + T
        seg.frame_end.update(frame_ends)
        clock.lap("commit")
        return record


def _depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres (finite: ``Episode.normalise`` checked them) -> the stored uint16 millimetres, rounded to the
    nearest and saturated to [0, 65535] (0 = invalid), in one pass (OpenCV's saturating multiply). numpy's
    multiply, clip and cast took four passes over the (T, H, W) episode: 4x the time, a third of the writer on
    ManiSkill's two 256x256 depth cameras (benchmarks/bench_rlds.py)."""
    flat = depth_m.reshape(-1, depth_m.shape[-1])  # 2-D: OpenCV would read a third dim as channels
    return cv2.multiply(flat, 1000.0, dtype=cv2.CV_16U).reshape(depth_m.shape)


def _write_all(
    writes: list[tuple[ChunkAppender | ByteAppender, int, np.ndarray | list]], clock: PhaseClock | None = None
) -> None:
    """Write each ``data`` at row (byte) ``at`` of its array, all arrays at once: the chunks are encoded here
    (nothing is read back) and stored together, with the metadata of the arrays that grow (``store_writes``).
    The appenders move on only once every write is stored."""
    staged = [appender.stage(at, data) for appender, at, data in writes]
    if clock:
        clock.lap("encode")
    store_writes([w for s in staged for w in s.writes])
    if clock:
        clock.lap("files")
    for s in staged:
        s.appender.advance(s)


class PhaseClock:
    """CPU seconds of the calling thread (the writer's only thread) spent in each phase of ``StoreWriter.write``
    over all episodes written (``seconds``): what the benchmarks print per episode.
    Phases: normalise (``Episode.normalise``: the episode's checks, which a converter measured alone pays too),
    segment (a new segment's documents), rows (the arrays' rows in their dtypes, the frames' sizes, crc32s and
    offsets, the content digest), targets, depth (metres -> uint16 mm), encode (chunks: zstd, crc32c), files
    (chunk files, frame bytes, metadata growth), commit (the record and the segment's ``zarr.json``)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._t = time.thread_time()

    def start(self) -> None:
        self._t = time.thread_time()

    def lap(self, phase: str) -> None:
        """Charge the CPU time since the last lap (or start) to ``phase``."""
        now = time.thread_time()
        self.seconds[phase] = self.seconds.get(phase, 0.0) + now - self._t
        self._t = now


def _io(path, what: str, fn):
    """Run ``fn``; a failing file system (full disk, read-only store, lost permission) becomes one line."""
    try:
        return fn()
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise E2DataError(
            f"store {path}: cannot {what}: {reason} (errno {exc.errno}); committed episodes are "
            "intact, rerun the command to resume"
        ) from None
