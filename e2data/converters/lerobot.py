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
* K from a per-frame feature, fixed values or a nominal field of view, scaled to the stored size
  (``geometry.K_scale``, pixel-centre exact), else from a camera_info YAML under ``--calibration``;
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
from typing import Any

import numpy as np

from .. import geometry
from .. import images as imgs
from ..episode import Camera, Episode
from ..errors import E2DataError, EpisodeError
from ..formats import lerobot_v3 as fmt
from ..formats.video import decode_range
from .base import Converter, Item
from .camera_info import load_calibration
from .custom import GRIPPER_SLACK, undistort_frames, undistort_maps
from .lerobot_options import LerobotOptions
from .lerobot_spec import WILDCARD, CameraSpec, Columns, LerobotSpec, ValueSource, load_spec, resolve_spec
from .spec_vocabulary import SpecError

UNCALIBRATED_FOVY = (
    60.0  # placeholder K (degrees) for a camera with no intrinsics at all; the camera is flagged uncalibrated
)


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
        self.cameras = self._cameras()
        self._tasks: dict[int, str] | None = None
        self._calibs: dict[str, Any] = {}

    def run_options(self) -> dict:
        return {
            "spec_sha1": self.options["spec_sha1"],
            "calibration": self.options["calibration"],
            "instruction": self.options["instruction"],
        }

    def _cameras(self) -> dict[str, CameraSpec]:
        s = self.spec
        if WILDCARD not in s.cameras:
            out = dict(s.cameras)
        else:
            w = s.cameras[WILDCARD]
            prefix, suffix = w.image.split("{camera}", 1) if "{camera}" in w.image else (w.image, "")
            names = [
                k[len(prefix) : len(k) - len(suffix)]
                for k in self.data.video_keys + self.data.image_keys
                if k.startswith(prefix) and k.endswith(suffix)
            ]
            if not names:
                raise SpecError(
                    f"{Path(s.path).name}: cameras.{WILDCARD}.image: expected features named {w.image!r}; the dataset "
                    f"has {', '.join(self.data.video_keys + self.data.image_keys) or 'no image features'}"
                )
            out = {n: _substitute(w, n) for n in names}
        for c in out.values():
            self.data.feature(c.image, f"spec cameras.{c.name}.image")
            if self.data.features[c.image]["dtype"] not in fmt.IMAGE_DTYPES:
                raise SpecError(
                    f"{Path(s.path).name}: cameras.{c.name}.image: expected a video or image feature, "
                    f"{c.image!r} is {self.data.features[c.image]['dtype']}"
                )
        return out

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
    def _vector(self, rows: dict, cols: Columns, eid: str, what: str) -> np.ndarray:
        a = fmt.vectors(rows[cols.key]).astype(np.float64)
        a = a.reshape(len(a), -1)
        if cols.start is not None:
            if a.shape[1] < cols.stop:
                raise EpisodeError(
                    eid,
                    cols.key,
                    f"at least {cols.stop} elements per row ({what}, spec columns "
                    f"[{cols.start}, {cols.stop}]), got {a.shape[1]}",
                )
            a = a[:, cols.start : cols.stop]
        return a

    def _pose(self, rows, src, eid: str, what: str) -> np.ndarray:
        a = self._vector(rows, src.columns, eid, what)
        try:
            P = src.pose.to_matrix(a)
        except ValueError as exc:
            raise EpisodeError(eid, src.columns.key, f"{exc} (spec {what}: {src.pose.format})") from None
        if not np.all(np.isfinite(P)):
            raise EpisodeError(eid, src.columns.key, f"finite values ({what})")
        return P

    def _gripper(self, rows, src, eid: str, what: str) -> np.ndarray:
        raw = self._vector(rows, src.columns, eid, what)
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

    def _frames(self, cs: CameraSpec, rows: dict, ep: fmt.EpisodeEntry, ts: np.ndarray, eid: str):
        """(rgb (T,H,W,3) or None, jpeg bytes or None, (W, H), how)"""
        ft = self.data.features[cs.image]
        if ft["dtype"] == "video":
            path, start = ep.videos[cs.image]
            if not path.is_file():
                raise EpisodeError(eid, cs.image, f"the video file {path}")
            try:
                rgb = decode_range(path, start, ts, tolerance_s=0.5 / self.data.fps)
            except ValueError as exc:
                raise EpisodeError(eid, f"{cs.image} ({path.name})", str(exc)) from None
            how = f"decoded from {path.relative_to(self.data.root)} at {start:.4f} s + timestamp"
        else:
            data = fmt.image_bytes(rows[cs.image])
            if cs.transform == "none" and all(d[:2] == b"\xff\xd8" for d in data) and data:
                H, W = imgs.decode(data[0]).shape[:2]
                return None, data, (W, H), "the dataset's JPEG bytes, kept"
            rgb = np.stack([imgs.decode(d) for d in data])
            how = "decoded from the image feature's bytes"
        if cs.transform == "fliplr":
            rgb = rgb[:, :, ::-1]
        elif cs.transform == "flipud":
            rgb = rgb[:, ::-1]
        elif cs.transform == "rot180":
            rgb = rgb[:, ::-1, ::-1]
        if cs.transform != "none":
            how += f", {cs.transform} to the true image"
        rgb = np.ascontiguousarray(rgb)
        return rgb, None, (rgb.shape[2], rgb.shape[1]), how

    def _calibration(self, cs: CameraSpec, mount: str):
        if self.calib_dir is None:
            name = cs.calibration
            if name is None:
                return None
            raise SpecError(
                f"{Path(self.spec.path).name}: cameras.{cs.name}.calibration: {name!r} needs --calibration DIR "
                "(the folder holding the camera_info YAML files)"
            )
        name = (cs.calibration or "{camera}.yaml").replace("{camera}", cs.name)
        p = self.calib_dir / name
        if not p.is_file():
            if cs.calibration is None:
                return None  # no file for this camera: geometry from the spec or uncalibrated
            raise SpecError(f"{p}: calibration file not found (spec cameras.{cs.name}.calibration)")
        key = f"{p}:{mount}"
        if key not in self._calibs:
            self._calibs[key] = load_calibration(p, mount, {})
        return self._calibs[key]

    def _camera(
        self,
        cs: CameraSpec,
        rows: dict,
        ep: fmt.EpisodeEntry,
        ts: np.ndarray,
        ee: np.ndarray,
        eid: str,
        warnings: list[str],
    ) -> Camera:
        T = len(ee)
        mount = cs.mount
        if mount == "auto":
            mount = (
                "wrist"
                if (self.data.info.get("e2data") or {}).get("cameras", {}).get(cs.name, {}).get("wrist")
                else "fixed"
            )
        rgb, jpeg, (W, H), how = self._frames(cs, rows, ep, ts, eid)
        prov: dict[str, Any] = {"image": how}
        calib = self._calibration(cs, mount)
        # ---- K at the stored size
        K, k_known = None, True
        ks = cs.intrinsics
        if ks is not None and ks.kind == "fovy":
            K = geometry.K_from_fovy(ks.fovy_deg, W, H)
            prov["K"] = f"nominal: fovy {ks.fovy_deg:g} deg at {W}x{H} (spec)"
        elif ks is not None:
            vals = (
                self._vector(rows, ks.columns, eid, f"cameras.{cs.name}.intrinsics")
                if ks.kind == "key"
                else np.tile(np.asarray(ks.values), (T, 1))
            )
            K = _k_from(vals, ks.layout)
            sw, sh = ks.size or (W, H)
            if (sw, sh) != (W, H):
                K = geometry.K_scale(K, W / sw, H / sh)
            prov["K"] = (f"feature {ks.columns.key}" if ks.kind == "key" else "spec values") + (
                f" at {sw}x{sh}, scaled to {W}x{H}" if (sw, sh) != (W, H) else ""
            )
        elif calib is not None:
            K = calib.K.copy()
            cw, ch = calib.size
            if (cw, ch) != (W, H):
                if abs(W / H - cw / ch) > 0.01:
                    raise EpisodeError(
                        eid,
                        f"{cs.name} images",
                        f"the calibrated size {cw}x{ch} or a resize of it ({calib.path}), got {W}x{H}",
                    )
                K = geometry.K_scale(K, W / cw, H / ch)
            prov["K"] = f"camera_matrix of {calib.path} at {cw}x{ch}" + (
                f", scaled to {W}x{H}" if (cw, ch) != (W, H) else ""
            )
            if calib.distorted:
                if rgb is None:
                    rgb = np.stack([imgs.decode(b) for b in jpeg])
                    jpeg = None
                mx, my, K = undistort_maps(calib, (W, H), K, "same_K")
                rgb = undistort_frames(rgb, mx, my)
                prov.update(
                    {"undistorted": True, "distortion_model": calib.distortion_model, "distortion": calib.D.tolist()}
                )
        else:
            K, k_known = geometry.K_from_fovy(UNCALIBRATED_FOVY, W, H), False
            prov["K"] = f"unknown: placeholder fovy {UNCALIBRATED_FOVY:g} deg at {W}x{H}"
        # ---- pose
        pose, pose_known = None, True
        ex = cs.extrinsics
        if ex is not None:
            P = self._pose(rows, ex.pose, eid, f"cameras.{cs.name}.extrinsics")
            raw = self._vector(rows, ex.pose.columns, eid, f"cameras.{cs.name}.extrinsics")
            if not np.any(raw[0] != 0):
                warnings.append(
                    f"camera {cs.name}: all-zero extrinsics in {ex.pose.columns.key} (no calibration): uncalibrated"
                )
                pose_known = False
            elif ex.frame == "base":
                pose, prov["pose"] = (
                    P,
                    f"feature {ex.pose.columns.key} (T_base_cam per frame, {ex.pose.pose.describe()})",
                )
            elif ex.frame == "base_first_step":
                pose = ee @ geometry.inv(ee[0]) @ P[0]
                prov["pose"] = (
                    "T_base_ee(t) @ inv(T_base_ee(0)) @ T_base_cam(0), "
                    f"T_base_cam(0) from {ex.pose.columns.key} (wrist)"
                )
            else:
                pose, prov["pose"] = ee @ P, f"T_base_ee(t) @ T_ee_cam, T_ee_cam from {ex.pose.columns.key} (wrist)"
        elif calib is not None:
            if mount == "wrist":
                pose, prov["pose"] = ee @ calib.T_parent_cam, f"T_base_ee(t) @ T_ee_cam of {calib.path} (wrist)"
            else:
                pose, prov["pose"] = (
                    np.broadcast_to(calib.T_parent_cam, (T, 4, 4)),
                    f"T_base_cam of {calib.path} (fixed)",
                )
        else:
            pose_known = False
        if not pose_known:
            pose, prov["pose"] = (
                np.broadcast_to(np.eye(4), (T, 4, 4)),
                "unknown: identity placeholder (e2data calibrate fills it in)",
            )
        return Camera(
            K=K,
            T_base_cam=np.asarray(pose),
            rgb=rgb,
            jpeg=jpeg,
            width=W,
            height=H,
            wrist=mount == "wrist",
            calibrated=k_known and pose_known,
            calibration=prov,
        )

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
        ee = self._pose(rows, s.ee_pose, eid, "ee_pose")
        if s.ee_pose.pose.recorded == "flange":
            ee = ee @ s.ee_pose.pose.tcp_offset
        ee_cmd = None
        if s.ee_pose_cmd is not None:
            ee_cmd = self._pose(rows, s.ee_pose_cmd, eid, "ee_pose_cmd")
            if s.ee_pose.pose.recorded == "flange":
                ee_cmd = ee_cmd @ s.ee_pose.pose.tcp_offset
        grip = self._gripper(rows, s.gripper, eid, "gripper")
        grip_cmd = self._gripper(rows, s.gripper_cmd, eid, "gripper_cmd") if s.gripper_cmd else None
        joints = None
        if s.joints is not None:
            joints = self._vector(rows, s.joints, eid, "joints")
            if s.joints_unit == "deg":
                joints = np.deg2rad(joints)
        warnings: list[str] = []
        cameras = {n: self._camera(c, rows, ep, ts, ee, eid, warnings) for n, c in self.cameras.items()}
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


def _k_from(vals: np.ndarray, layout: str) -> np.ndarray:
    """(T, 9) row-major K or (T, 4) focal/centre values -> (T, 3, 3)."""
    if layout == "matrix":
        return vals.reshape(-1, 3, 3)
    fx, a, b, cy = vals.T
    fy, cx = (a, b) if layout == "fx_fy_cx_cy" else (b, a)
    K = np.zeros((len(vals), 3, 3))
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = fx, fy, cx, cy, 1.0
    return K


def _substitute(w: CameraSpec, name: str) -> CameraSpec:
    """The wildcard camera's spec with ``{camera}`` replaced by ``name`` in every feature name."""
    import copy

    c = copy.deepcopy(w)
    c.name, c.image = name, w.image.replace("{camera}", name)
    if c.intrinsics is not None and c.intrinsics.columns is not None:
        c.intrinsics.columns.key = c.intrinsics.columns.key.replace("{camera}", name)
    if c.extrinsics is not None:
        c.extrinsics.pose.columns.key = c.extrinsics.pose.columns.key.replace("{camera}", name)
        c.extrinsics.pose.pose.key = c.extrinsics.pose.columns.key
    return c
