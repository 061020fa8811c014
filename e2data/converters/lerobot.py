"""LeRobot datasets (v3.0; v2.1 / v2.0 too) -> Episodes, mapped by a spec (``lerobot_spec``). Reads the files
directly with pyarrow and PyAV (``e2data.formats``); the ``lerobot`` package is not needed.

Conversions done here, once:

* poses from the spec's feature columns, format and units (``spec_vocabulary.PoseSpec``) -> ``T_base_ee``;
* the gripper from its raw range and direction -> openness 0 closed .. 1 open;
* timestamps = the dataset's ``timestamp`` (seconds from the episode start);
* frames: video features decoded once with PyAV at ``from_timestamp + timestamp`` of each step (nearest
  frame within half a frame period), image features decoded from their bytes (JPEG bytes are kept
  unchanged when no transform applies), then the spec's ``transform`` (fliplr / flipud / rot180) that turns
  them into the camera's true image; the store re-encodes decoded frames once (JPEG at ``--jpeg-quality``);
* cameras (``lerobot_camera``): K from a per-frame feature, fixed values or a nominal field of view, scaled to
  the stored size (``geometry.K_scale``, pixel-centre exact), else from a camera_info YAML under ``--calibration``;
* camera poses from a per-frame feature (camera -> base, OpenCV axes; the spec's pose format), a wrist
  camera's first-step pose that then follows the hand (``T_base_ee(t) inv(T_base_ee(0)) T_base_cam(0)``), a
  ``T_ee_cam`` feature, or the calibration file; otherwise the camera is marked uncalibrated (identity
  placeholder pose) for ``e2data calibrate``. All-zero extrinsics (LeRobot's DROID port where DROID has no
  calibration) count as missing, with a warning.

Source and source id are ``lerobot`` and ``episode_<index>``, except for a dataset written by ``e2data export
lerobot``: its episode table's ``e2data/source`` and ``e2data/source_id`` are restored, and its ``e2data/id``
(the stored episode it was exported from) becomes ``metadata["parent"]``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..episode import Episode
from ..errors import E2DataError, EpisodeError
from ..formats import lerobot_v3 as fmt
from .base import Converter, Item
from .custom import GRIPPER_SLACK
from .lerobot_camera import LerobotCameras, read_pose, read_vector
from .lerobot_options import LerobotOptions
from .lerobot_spec import Columns, LerobotSpec, ValueSource, load_spec, resolve_spec
from .spec_vocabulary import SpecError


class LerobotConverter(Converter):
    """The LeRobot dataset ``input`` read as the spec ``spec`` says (options: ``LerobotOptions``)."""

    name = "lerobot"

    def __init__(self, **options):
        o = LerobotOptions.of(options, unknown="LeRobot")
        path = resolve_spec(o.spec)
        super().__init__(
            input=str(o.input),
            spec=str(path),
            calibration=o.calibration,
            instruction=o.instruction,
            spec_sha1=hashlib.sha1(path.read_bytes()).hexdigest()[:12],
        )
        self.spec: LerobotSpec = load_spec(path)
        self.data = fmt.LeRobotDir(o.input)
        sp = self.spec  # optional sources the dataset lacks are dropped once, here
        for name in ("ee_pose_cmd", "gripper_cmd", "joints"):
            src = getattr(sp, name)
            key = None if src is None else (src.key if isinstance(src, Columns) else src.columns.key)
            if src is not None and src.optional and key not in self.data.features:
                setattr(sp, name, None)
        self.calib_dir = Path(o.calibration) if o.calibration else None
        if self.calib_dir is not None and not self.calib_dir.is_dir():
            raise E2DataError(f"--calibration {o.calibration}: not a folder (camera_info YAML files named by the spec)")
        self.camera_geometry = LerobotCameras(self.data, self.spec, self.calib_dir)
        self.cameras = self.camera_geometry.specs
        self._tasks: dict[int, str] | None = None

    def run_options(self) -> dict:
        return {
            "spec_sha1": self.options["spec_sha1"],
            "calibration": self.options["calibration"],
            "instruction": self.options["instruction"],
        }

    # ------------------------------------------------------------------ listing
    def items(self) -> list[Item]:
        eps = self.data.episodes()
        if not eps:
            raise E2DataError(f"--input {self.data.root}: the episode table is empty")
        return [Item(key=f"episode_{e.index:06d}", ordinal=i, payload=e, group=e.group) for i, e in enumerate(eps)]

    def episodes(self, items):
        for item in items:
            try:
                yield item, self.convert(item)
            except SpecError:
                raise
            except Exception as exc:
                yield item, exc

    def close(self) -> None:
        self.data.close()

    # ------------------------------------------------------------------ helpers
    def _gripper(self, rows, src, eid: str, what: str) -> np.ndarray:
        raw = read_vector(rows, src.columns, eid, what)
        if raw.shape[1] != 1:
            raise EpisodeError(
                eid,
                src.columns.key,
                f"one gripper value per step ({what}; pick it with columns: [i, i+1]), got {raw.shape[1]}",
            )
        o = src.gripper.openness(raw[:, 0])
        if not np.all(np.isfinite(o)) or o.min() < -GRIPPER_SLACK or o.max() > 1 + GRIPPER_SLACK:
            raise EpisodeError(
                eid,
                src.columns.key,
                f"values between open={src.gripper.open:g} and closed={src.gripper.closed:g} "
                f"(spec {what}), got [{raw.min():g}, {raw.max():g}]",
            )
        return np.clip(o, 0.0, 1.0)

    def _value(self, vs: ValueSource, rows: dict, ep: fmt.EpisodeEntry):
        if vs.kind == "task":
            return [t for t in ep.tasks if t] or None
        if vs.kind == "value":
            return vs.value
        if vs.kind == "episode_column":
            return ep.extra.get(vs.name)
        if vs.kind == "key":
            col = rows[vs.name].combine_chunks() if hasattr(rows[vs.name], "combine_chunks") else rows[vs.name]
            v = col[0].as_py() if len(col) else None
            return v[0] if isinstance(v, list) and len(v) == 1 else v
        return None

    # ------------------------------------------------------------------ converting
    def convert(self, item: Item) -> Episode:
        s, ep = self.spec, item.payload
        eid = f"lerobot:{item.key}"
        needed = {"timestamp", s.ee_pose.columns.key, s.gripper.columns.key}
        for src in (s.ee_pose_cmd, s.gripper_cmd):
            if src is not None:
                needed.add(src.columns.key)
        if s.joints:
            needed.add(s.joints.key)
        for vs in (s.language, s.task, s.success):
            if vs.kind == "key":
                needed.add(vs.name)
        for c in self.cameras.values():
            if self.data.features[c.image]["dtype"] == "image":
                needed.add(c.image)
            if c.intrinsics is not None and c.intrinsics.kind == "key":
                needed.add(c.intrinsics.columns.key)
            if c.extrinsics is not None:
                needed.add(c.extrinsics.pose.columns.key)
        for k in needed:
            self.data.feature(k, "named by the spec")
        rows = self.data.read_rows(ep, sorted(needed))
        ts = fmt.vectors(rows["timestamp"]).astype(np.float64).reshape(-1)
        ee = read_pose(rows, s.ee_pose, eid, "ee_pose")
        if s.ee_pose.pose.recorded == "flange":
            ee = ee @ s.ee_pose.pose.tcp_offset
        ee_cmd = None
        if s.ee_pose_cmd is not None:
            ee_cmd = read_pose(rows, s.ee_pose_cmd, eid, "ee_pose_cmd")
            if s.ee_pose.pose.recorded == "flange":
                ee_cmd = ee_cmd @ s.ee_pose.pose.tcp_offset
        grip = self._gripper(rows, s.gripper, eid, "gripper")
        grip_cmd = self._gripper(rows, s.gripper_cmd, eid, "gripper_cmd") if s.gripper_cmd else None
        joints = None
        if s.joints is not None:
            joints = read_vector(rows, s.joints, eid, "joints")
            if s.joints_unit == "deg":
                joints = np.deg2rad(joints)
        warnings: list[str] = []
        cameras = {n: self.camera_geometry.camera(c, rows, ep, ts, ee, eid, warnings) for n, c in self.cameras.items()}
        if self.options["instruction"]:
            language = [self.options["instruction"]]
        else:
            v = self._value(s.language, rows, ep)
            language = [x for x in ([v] if isinstance(v, str) else list(v or [])) if isinstance(x, str) and x.strip()]
        if not language:
            raise EpisodeError(eid, "language", "an instruction (spec language, the episode's task, or --instruction)")
        task = self._value(s.task, rows, ep)
        success = self._value(s.success, rows, ep)
        if success is not None and not isinstance(success, (bool, np.bool_)):
            raise EpisodeError(eid, "success", f"true or false (spec success), got {success!r}")
        metadata = {
            "lerobot_episode": ep.index,
            "dataset": str(self.data.root),
            "codebase_version": self.data.version,
            "fps": self.data.fps,
            "spec": s.path,
            "spec_sha1": self.options["spec_sha1"],
            "ee_pose_convention": s.ee_pose.pose.describe(),
            "tasks": ep.tasks,
        }
        if warnings:
            metadata["warnings"] = warnings
        source, source_id = "lerobot", item.key
        if ep.extra.get("e2data/source") and ep.extra.get("e2data/source_id") is not None:
            # an e2data export: the episode keeps its source and source id, and names the stored episode it
            # was exported from (its own identity is new: the frames went through the export's encoding)
            source, source_id = str(ep.extra["e2data/source"]), str(ep.extra["e2data/source_id"])
            if ep.extra.get("e2data/id"):
                metadata["parent"] = str(ep.extra["e2data/id"])
        return Episode(
            source=source,
            source_id=source_id,
            ee_pose=ee,
            ee_pose_cmd=ee_cmd,
            gripper=grip,
            gripper_cmd=grip_cmd,
            timestamps=ts - ts[0],
            cameras=cameras,
            language=language,
            task=str(task or language[0]),
            robot=s.robot or str(self.data.info.get("robot_type") or ""),
            joints=joints,
            success=None if success is None else bool(success),
            metadata=metadata,
        )
