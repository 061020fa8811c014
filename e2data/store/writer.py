"""Appending episodes to a store: one writer per worker, its own segments, no locks.

A worker writes rows past the committed end of its segment, then commits by rewriting the segment's
``zarr.json`` attributes (an atomic replace on local disks, an atomic PUT on object stores) with the
episode record appended. Killed workers leave only invisible rows; reruns skip committed keys.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zarr

from .. import images as imgs
from .._version import __version__
from ..episode import Episode
from ..targets import TargetSpec, compute_targets, future_indices, gripper_for_targets
from .arrays import specs as array_specs
from .layout import SEGMENTS, create_or_open, jsonable


@dataclass
class RunInfo:
    """Identity and provenance of one conversion run. Shards of one run share ``key``."""

    source: str
    input: str
    options: dict[str, Any] = field(default_factory=dict)
    shard: tuple[int, int] = (0, 1)

    @property
    def key(self) -> str:
        ident = json.dumps({"source": self.source, "input": self.input, "options": self.options}, sort_keys=True, default=str)
        return f"{self.source}-{hashlib.sha1(ident.encode()).hexdigest()[:10]}"

    def provenance(self) -> dict:
        return {"key": self.key, "converter": self.source, "e2data_version": __version__, "input": self.input,
                "options": jsonable(self.options), "shard": list(self.shard)}


def _signature(ep: Episode, spec: TargetSpec, encoding: str) -> tuple:
    cams = tuple(sorted((n, c.width, c.height, c.depth is not None) for n, c in ep.cameras.items()))
    return (cams, ep.gripper_cmd is not None, ep.ee_pose_cmd is not None,
            None if ep.joints is None else ep.joints.shape[1:], spec.horizon, encoding)


class _Segment:
    def __init__(self, group: zarr.Group, sig: tuple):
        self.group, self.sig = group, sig
        self.records: list[dict] = []
        self.rows = 0


class StoreWriter:
    """Write normalised episodes into ``path`` (created if needed).

    ``encoding`` is 'jpeg' (``quality`` recorded) or 'png' (lossless). JPEG bytes that a source already
    holds at the stored size are kept unchanged.
    """

    def __init__(self, path, run: RunInfo, *, encoding: str = "jpeg", quality: int = 95,
                 targets: TargetSpec = TargetSpec(), max_episodes_per_segment: int = 256):
        if encoding not in imgs.ENCODINGS:
            raise ValueError(f"encoding must be one of {imgs.ENCODINGS}")
        self.path, self.run, self.encoding, self.quality, self.spec = path, run, encoding, quality, targets
        self.max_eps = max_episodes_per_segment
        self.root = create_or_open(path)
        self._seg: _Segment | None = None

    # ------------------------------------------------------------------ creation
    def _new_segment(self, ep: Episode, sig: tuple) -> _Segment:
        i, n = self.run.shard
        name = f"{self.run.key}-s{i:04d}of{n:04d}-{uuid.uuid4().hex[:8]}"
        g = self.root[SEGMENTS].create_group(name)
        H = self.spec.horizon
        present = {"gripper_cmd": ep.gripper_cmd is not None, "ee_pose_cmd": ep.ee_pose_cmd is not None,
                   "joints": ep.joints is not None}
        dims = {"H": H, "J": 0 if ep.joints is None else ep.joints.shape[1]}
        for array_name, spec in array_specs("segment").items():
            if not spec.optional or present[array_name]:
                spec.create(g, **dims)
        cams_attr = {}
        for cname, cam in ep.cameras.items():
            cg = g.create_group(f"cameras/{cname}")
            for array_name, spec in array_specs("camera").items():
                if not spec.optional or (array_name == "depth" and cam.depth is not None):
                    spec.create(cg, H=H, Hpx=cam.height, Wpx=cam.width)
            cams_attr[cname] = {"width": int(cam.width), "height": int(cam.height), "encoding": self.encoding,
                                "quality": int(self.quality) if self.encoding == "jpeg" else None, "wrist": bool(cam.wrist)}
        g.update_attributes({"run": self.run.provenance(), "cameras": cams_attr,
                             "targets": self.spec.as_attrs(), "episodes": []})
        return _Segment(g, sig)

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

    def write(self, ep: Episode, key: str, ordinal: int) -> dict:
        """Normalise, compute targets, append and commit one episode; returns its record."""
        ep.normalise()
        seg = self._segment_for(ep)
        g, T, start = seg.group, len(ep), seg.rows
        # Arrays grow geometrically (one metadata write per doubling, not per episode); rows past the
        # committed `stop` of the last episode are invisible, so the spare capacity is harmless.
        def grow(a: zarr.Array, need: int) -> None:
            if a.shape[0] < need:
                a.resize((max(need, 2 * a.shape[0], a.chunks[0]),) + a.shape[1:])

        def put(path: str, data: np.ndarray) -> None:
            a = g[path]
            need = start + len(data)
            grow(a, need)
            a[start:need] = data

        put("timestamp", ep.timestamps)
        put("ee_pose", ep.ee_pose)
        put("gripper", ep.gripper.astype(np.float32))
        if ep.gripper_cmd is not None:
            put("gripper_cmd", ep.gripper_cmd.astype(np.float32))
        if ep.ee_pose_cmd is not None:
            put("ee_pose_cmd", ep.ee_pose_cmd)
        if ep.joints is not None:
            put("joints", ep.joints)
        _, mask = future_indices(T, self.spec)
        put("targets_mask", mask)
        g_target = gripper_for_targets(ep.gripper, ep.gripper_cmd)
        cams_rec = {}
        for cname, cam in ep.cameras.items():
            base = f"cameras/{cname}"
            put(f"{base}/K", cam.K)
            put(f"{base}/pose", cam.T_base_cam)
            put(f"{base}/targets", compute_targets(cam.T_base_cam, ep.ee_pose, g_target, self.spec))
            if cam.depth is not None:
                put(f"{base}/depth", np.clip(np.nan_to_num(cam.depth) * 1000.0, 0, 65535).astype(np.uint16))
            frames = self._encoded_frames(cam)
            lengths = np.array([len(b) for b in frames], dtype=np.int64)
            fa = g[f"{base}/frames"]
            fi = g[f"{base}/frame_index"]
            byte0 = 0 if start == 0 else int(fi[start - 1, 0] + fi[start - 1, 1])
            offsets = byte0 + np.concatenate([[0], np.cumsum(lengths)[:-1]])
            put(f"{base}/frame_index", np.stack([offsets, lengths], axis=1))
            end = byte0 + int(lengths.sum())
            grow(fa, end)
            fa[byte0:end] = np.frombuffer(b"".join(frames), dtype=np.uint8)
            cams_rec[cname] = {"calibrated": bool(cam.calibrated), "wrist": bool(cam.wrist),
                               "calibration": jsonable(cam.calibration)}
        record = {"run": self.run.key, "ordinal": int(ordinal), "key": str(key), "source": ep.source,
                  "source_id": str(ep.source_id), "start": int(start), "stop": int(start + T),
                  "cameras": cams_rec, "language": [s for s in ep.language if s and s.strip()],
                  "task": ep.task, "robot": ep.robot, "success": None if ep.success is None else bool(ep.success),
                  "metadata": jsonable(ep.metadata)}
        seg.records.append(record)
        seg.rows = start + T
        g.update_attributes({"episodes": seg.records})  # the commit: atomic metadata replace
        return record

