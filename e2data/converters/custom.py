"""A lab's own robot recordings, mapped onto the store by a declarative spec (``custom_spec``).

Per episode: one data file (HDF5 or NPZ) in an episode folder, an optional meta JSON, and images as arrays in
the data file, image files or a video. Conversions done here, once:

* the end-effector pose from the spec's convention (rotation vector as ur_rtde ``getActualTCPPose``,
  quaternion xyzw / wxyz, Euler with its scipy order, 4x4) and units (m / cm / mm, rad / deg) -> ``T_base_ee``;
* the gripper from its raw range and direction -> openness 0 closed .. 1 open;
* timestamps (s / ms / us / ns, or a fixed rate) -> seconds, starting at 0 unless told otherwise;
* cameras from their calibration files: K (scaled when the frames are a resized copy of the calibrated
  size), ``T_base_cam`` = ``T_base_frame @ T_frame_cam`` for fixed cameras and ``T_base_ee(t) @ T_ee_cam`` for
  wrist cameras (``T_ee_cam = inv(T_flange_tcp) @ T_flange_cam`` when calibrated against the flange);
* lens distortion: frames are undistorted to a pinhole with OpenCV (``initUndistortRectifyMap`` + ``remap``,
  the fisheye variant for ``equidistant``) onto the calibrated K (``undistort: same_K``) or OpenCV's optimal
  new K (``undistort: optimal``); the camera's ``calibration`` records that it was done.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .. import geometry
from ..episode import Camera, Episode, pose_problem
from ..errors import E2DataError, EpisodeError
from .base import Converter, Item
from .camera_info import Calibration, load_calibration, undistort_frames, undistort_maps
from .custom_files import DataFile, match, read_image_files, read_video
from .custom_options import CustomOptions
from .custom_spec import Spec, load_spec
from .spec_vocabulary import FLANGE_FRAMES, GRIPPER_SLACK, LENGTH_UNITS, GripperSpec, SpecError

SPECS_DIR = Path(__file__).resolve().parent.parent / "specs"


def shipped_specs() -> list[str]:
    """Names of the ready robot specs shipped in e2data/specs (usable as ``--spec <name>``); the
    ``*_lerobot.yaml`` there are ``convert lerobot``'s."""
    return sorted(p.stem for p in SPECS_DIR.glob("*.yaml") if not p.stem.endswith("_lerobot"))


def resolve_spec(spec: str) -> Path:
    """A spec path, or the name of a shipped spec (``ur5_robotiq``)."""
    p = Path(spec)
    if p.is_file():
        return p
    if p.parent == Path(".") and p.stem in shipped_specs():
        return SPECS_DIR / f"{p.stem}.yaml"
    hint = " (a LeRobot spec: use e2data convert lerobot)" if (SPECS_DIR / f"{p.stem}.yaml").is_file() else ""
    raise E2DataError(f"--spec {spec}: not a file, nor a shipped spec ({', '.join(shipped_specs())}){hint}")


# ----------------------------------------------------------------------------------------- the converter
class CustomConverter(Converter):
    """Episodes under ``input`` described by the spec file ``spec``; option ``instruction`` overrides the language
    (options: ``CustomOptions``)."""

    name = "custom"

    def __init__(self, **options):
        o = CustomOptions.of(options)
        if not o.spec:
            raise E2DataError(
                "--spec: expected a robot spec YAML (e.g. e2data/specs/ur5_robotiq.yaml; see docs/sources/custom.md)"
            )
        if not o.input:
            raise E2DataError("--input: expected the folder holding the episodes")
        root = Path(o.input)
        if not root.is_dir():
            raise E2DataError(f"--input {o.input}: expected a folder of episodes (not found or not a folder)")
        spec_path = resolve_spec(o.spec)
        self.spec: Spec = load_spec(spec_path)
        # the parsed spec's content, not its text: a comment or a move of the file changes no episode
        content = {k: v for k, v in dataclasses.asdict(self.spec).items() if k != "path"}
        digest = hashlib.sha1(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()[:12]
        super().__init__(
            input=str(root.resolve()),
            spec=str(spec_path.resolve()),
            spec_sha1=digest,
            instruction=o.instruction or None,
        )
        self._calib: dict[str, Calibration] = {}
        self._roots = (Path(self.options["input"]), Path(self.options["spec"]).parent)
        self._check_paths()

    def run_options(self) -> dict:
        return {"spec_sha1": self.options["spec_sha1"], "instruction": self.options["instruction"]}

    # ------------------------------------------------------------------ paths
    def _inside(self, base: Path, text: str, key: str, absolute_ok: bool = True) -> Path:
        """``text`` (a path or glob from the spec, relative to ``base``) as a path that stays inside --input or
        the spec's folder; an absolute path is taken as given (the user wrote it explicitly)."""
        if Path(text).is_absolute():
            if absolute_ok:
                return Path(text)
            raise SpecError(f"{Path(self.spec.path).name}: {key}: expected a pattern relative to --input, got {text!r}")
        path = Path(os.path.normpath(base / text))
        if any(path == root or root in path.parents for root in self._roots):
            return path
        raise SpecError(
            f"{Path(self.spec.path).name}: {key}: expected a path inside --input ({self._roots[0]}) or the "
            f"spec's folder ({self._roots[1]}), or an absolute path; got {text!r}"
        )

    def _check_paths(self) -> None:
        """Every path of the spec, checked once before anything is read (an episode folder stands in for each)."""
        s, root = self.spec, self._roots[0]
        episode = self._inside(root, s.episode_glob, "episodes.glob", absolute_ok=False)
        if s.data != "{episode}":
            self._inside(episode, s.data, "episodes.data")
        if s.meta:
            self._inside(episode, s.meta, "episodes.meta")
        for name, cam in s.cameras.items():
            self._inside(root, cam.calibration.replace("{episode}", "episode"), f"cameras.{name}.calibration")
            if cam.image.kind != "key":
                self._inside(episode, cam.image.source, f"cameras.{name}.image.{cam.image.kind}")

    # ------------------------------------------------------------------ listing
    def items(self) -> list[Item]:
        root, s = Path(self.options["input"]), self.spec
        found = match(self._inside(root, s.episode_glob, "episodes.glob", absolute_ok=False), root)
        if s.data == "{episode}":
            found = [f for f in found if Path(f).is_file()]
        else:
            found = [f for f in found if Path(f).is_dir()]
        if not found:
            kind = "files" if s.data == "{episode}" else "folders"
            raise E2DataError(f"--input {root}: no episode {kind} match the spec's episodes.glob {s.episode_glob!r}")
        return [Item(key=str(Path(f).relative_to(root)), ordinal=i, payload=f) for i, f in enumerate(found)]

    # ------------------------------------------------------------------ helpers
    def _calibration(self, cam, ep_dir: Path, eid: str) -> Calibration:
        p = self._inside(
            Path(self.options["input"]),
            cam.calibration.replace("{episode}", ep_dir.name),
            f"cameras.{cam.name}.calibration",
        )
        key = str(p)
        if key not in self._calib:
            self._calib[key] = load_calibration(p, cam.mount, self.spec.frames)
        return self._calib[key]

    def _value(self, vs, meta: dict, data: DataFile, meta_name: str | None):
        if vs.meta_key and vs.meta_key in meta:
            return meta[vs.meta_key], f"{meta_name}:{vs.meta_key}"
        if vs.attr:
            v = data.attr(vs.attr)
            if v is not None:
                return v, f"attribute {vs.attr}"
        if vs.value is not None:
            return vs.value, "spec value"
        return None, None

    def _gripper(self, gs: GripperSpec, data: DataFile, T: int, eid: str, spec_key: str) -> np.ndarray:
        raw = data.get(
            gs.key, f"({T},) gripper values from {gs.open:g} (open) to {gs.closed:g} (closed) (spec {spec_key}.key)"
        )
        raw = raw.reshape(len(raw), -1) if raw.ndim > 1 else raw
        if raw.ndim == 2 and raw.shape[1] == 1:
            raw = raw[:, 0]
        if raw.shape != (T,):
            raise EpisodeError(eid, f"{data.path.name}:{gs.key}", f"({T},) or ({T}, 1) gripper values, got {raw.shape}")
        o = gs.openness(raw)
        lo, hi = float(np.nanmin(o)), float(np.nanmax(o))
        if not np.all(np.isfinite(o)) or lo < -GRIPPER_SLACK or hi > 1 + GRIPPER_SLACK:
            raise EpisodeError(
                eid,
                f"{data.path.name}:{gs.key}",
                f"values between open={gs.open:g} and closed={gs.closed:g} "
                f"(spec {spec_key}), got [{np.nanmin(raw):g}, {np.nanmax(raw):g}]",
            )
        return np.clip(o, 0.0, 1.0)

    def _frames(self, cam, data: DataFile, ep_dir: Path, T: int, eid: str) -> np.ndarray:
        img = cam.image
        field = f"cameras.{cam.name}.image"
        if img.kind == "key":
            frames = data.get(img.source, f"(T={T}, H, W, 3) uint8 images (spec {field}.key)")
        else:
            if img.kind == "files":
                paths = match(self._inside(ep_dir, img.source, f"{field}.files"), ep_dir)
                if not paths:
                    raise EpisodeError(eid, f"{ep_dir.name}/{img.source}", f"image files (spec {field}.files)")
                frames = read_image_files(paths, eid)
            else:
                vp = self._inside(ep_dir, img.source, f"{field}.video")
                if not vp.is_file():
                    raise EpisodeError(eid, f"{ep_dir.name}/{img.source}", f"a video file (spec {field}.video)")
                frames = read_video(vp, eid)
            if img.frame_index:
                idx = (
                    data.get(img.frame_index, f"({T},) integer frame indices (spec {field}.frame_index)")
                    .astype(np.int64)
                    .ravel()
                )
                if idx.shape != (T,) or idx.min() < 0 or idx.max() >= len(frames):
                    raise EpisodeError(
                        eid,
                        f"{data.path.name}:{img.frame_index}",
                        f"({T},) indices in [0, {len(frames)}), got shape {idx.shape} range [{idx.min()}, {idx.max()}]",
                    )
                frames = frames[idx]
        if frames.ndim == 3:  # grayscale
            frames = np.repeat(frames[..., None], 3, axis=-1)
        if frames.ndim != 4 or frames.shape[-1] not in (3, 4) or len(frames) != T:
            raise EpisodeError(
                eid, f"{cam.name} images ({field})", f"{T} frames of (H, W, 3), got shape {frames.shape}"
            )
        if frames.dtype != np.uint8:
            raise EpisodeError(eid, f"{cam.name} images ({field})", f"uint8 pixels, got {frames.dtype}")
        frames = frames[..., :3]
        if cam.color == "bgr":
            frames = frames[..., ::-1]
        return np.ascontiguousarray(frames)

    # ------------------------------------------------------------------ converting
    def convert(self, item: Item) -> Episode:
        s = self.spec
        path = Path(item.payload)
        ep_dir = path.parent if s.data == "{episode}" else path
        data_path = path if s.data == "{episode}" else self._inside(ep_dir, s.data, "episodes.data")
        eid = f"custom:{item.key}"
        meta: dict = {}
        if s.meta:
            mp = self._inside(ep_dir, s.meta, "episodes.meta")
            if mp.is_file():
                try:
                    meta = json.loads(mp.read_text())
                except json.JSONDecodeError as exc:
                    raise EpisodeError(eid, mp.name, f"valid JSON ({exc})") from None
                if not isinstance(meta, dict):
                    raise EpisodeError(eid, mp.name, "a JSON object")
        data = DataFile(data_path, eid)
        try:
            return self._convert(item, s, ep_dir, data, meta, eid)
        finally:
            data.close()

    def _pose(self, ps, data: DataFile, eid: str, spec_key: str, T: int | None = None) -> np.ndarray:
        raw = data.get(ps.key, f"{ps.describe()} (spec {spec_key}.key)")
        try:
            P = ps.to_matrix(raw)
        except ValueError as exc:
            raise EpisodeError(eid, f"{data.path.name}:{ps.key}", f"{exc} (spec {spec_key}: {ps.format})") from None
        if T is not None and len(P) != T:
            raise EpisodeError(
                eid,
                f"{data.path.name}:{ps.key}",
                f"{T} rows (one per step, like {self.spec.ee_pose.key}), got {len(P)}",
            )
        problem = pose_problem(P)
        if problem:
            raise EpisodeError(
                eid, f"{data.path.name}:{ps.key}", f"{problem} (spec {spec_key}: {ps.format}, {ps.position_unit})"
            )
        return P

    def _convert(self, item: Item, s: Spec, ep_dir: Path, data: DataFile, meta: dict, eid: str) -> Episode:
        ee = self._pose(s.ee_pose, data, eid, "ee_pose")
        if s.ee_pose.recorded == "flange":  # the file holds the flange pose: move it to the TCP
            ee = ee @ s.ee_pose.tcp_offset
        T = len(ee)
        if T < 1:
            raise EpisodeError(eid, f"{data.path.name}:{s.ee_pose.key}", "at least one step")
        ee_cmd = self._pose(s.ee_pose_cmd, data, eid, "ee_pose_cmd", T) if s.ee_pose_cmd else None
        if ee_cmd is not None and s.ee_pose.recorded == "flange":
            ee_cmd = ee_cmd @ s.ee_pose.tcp_offset
        # ---- time
        timing = s.timing
        raw_ts = None
        if timing.key:
            raw_ts = data.get(timing.key, f"({T},) timestamps in {timing.unit} (spec timestamps.key)")
        try:
            timestamps, start = timing.seconds(raw_ts, T)
        except ValueError as exc:
            raise EpisodeError(eid, f"{data.path.name}:{timing.key}", f"{exc} (spec timestamps)") from None
        # ---- gripper, joints
        grip = self._gripper(s.gripper, data, T, eid, "gripper")
        grip_cmd = self._gripper(s.gripper_cmd, data, T, eid, "gripper_cmd") if s.gripper_cmd else None
        joints = None
        if s.joints_key:
            joints = data.get(s.joints_key, f"(T={T}, J) joint positions in {s.joints_unit} (spec joints.key)").astype(
                np.float64
            )
            joints = joints.reshape(len(joints), -1)
            if len(joints) != T:
                raise EpisodeError(eid, f"{data.path.name}:{s.joints_key}", f"{T} rows, got {len(joints)}")
            if s.joints_unit == "deg":
                joints = np.deg2rad(joints)
        # ---- cameras
        cams = {}
        for name, cs in s.cameras.items():
            calib = self._calibration(cs, ep_dir, eid)
            frames = self._frames(cs, data, ep_dir, T, eid)
            H, W = frames.shape[1:3]
            cw, ch = calib.size
            K = calib.K.copy()
            prov: dict[str, Any] = {"file": calib.path, "K": f"camera_matrix of {Path(calib.path).name} at {cw}x{ch}"}
            if (W, H) != (cw, ch):
                if abs(W / H - cw / ch) > 0.01:
                    raise EpisodeError(
                        eid,
                        f"{name} images",
                        f"the calibrated size {cw}x{ch} or a resize of it with the same "
                        f"aspect ratio ({calib.path}), got {W}x{H}",
                    )
                K = geometry.K_scale(K, W / cw, H / ch)
                prov["K"] += f", scaled to {W}x{H}"
            depth = None
            if cs.depth:
                d = data.get(cs.depth.key, f"(T={T}, {H}, {W}) depth in {cs.depth.unit} (spec cameras.{name}.depth)")
                d = d[..., 0] if d.ndim == 4 else d
                if d.shape != (T, H, W):
                    raise EpisodeError(eid, f"{data.path.name}:{cs.depth.key}", f"({T}, {H}, {W}) depth, got {d.shape}")
                depth = np.clip(d.astype(np.float32), 0, None) * np.float32(LENGTH_UNITS[cs.depth.unit])
            if calib.distorted:
                mx, my, K_new = undistort_maps(calib, (W, H), K, s.undistort)
                frames = undistort_frames(frames, mx, my)
                if depth is not None:
                    depth = undistort_frames(depth, mx, my, nearest=True)
                prov.update(
                    {
                        "undistorted": True,
                        "distortion_model": calib.distortion_model,
                        "distortion": calib.D.tolist(),
                        "new_K": "the calibrated K"
                        if s.undistort == "same_K"
                        else "OpenCV optimal new camera matrix (alpha 0)",
                        "method": "cv2.initUndistortRectifyMap + remap (bilinear)",
                    }
                )
                K = K_new
            else:
                prov["undistorted"] = False
            if cs.mount == "fixed":
                T_base_parent = np.eye(4) if calib.parent == "base" else s.frames[calib.parent]
                pose = T_base_parent @ calib.T_parent_cam
                prov["pose"] = f"T_base_cam = T_base_{calib.parent} @ T_{calib.parent}_cam (fixed)"
            else:
                if calib.parent in FLANGE_FRAMES:
                    if s.ee_pose.tcp_offset is None:
                        raise SpecError(
                            f"{Path(s.path).name}: ee_pose.tcp_offset: expected T_flange_tcp [x, y, z, rx, ry, rz] "
                            f"(missing; {calib.path} gives the wrist camera relative to {calib.parent!r})"
                        )
                    T_ee_cam = geometry.inv(s.ee_pose.tcp_offset) @ calib.T_parent_cam
                    prov["pose"] = f"T_base_cam(t) = T_base_ee(t) @ inv(T_flange_tcp) @ T_{calib.parent}_cam (wrist)"
                else:
                    T_ee_cam = calib.T_parent_cam
                    prov["pose"] = "T_base_cam(t) = T_base_ee(t) @ T_ee_cam (wrist)"
                pose = ee @ T_ee_cam
            cams[name] = Camera(
                K=K, T_base_cam=pose, rgb=frames, wrist=cs.mount == "wrist", depth=depth, calibration=prov
            )
        # ---- language, task, success
        lang_src = "option --instruction"
        if self.options["instruction"]:
            language = [self.options["instruction"]]
        else:
            v, lang_src = self._value(s.language, meta, data, s.meta)
            language = [v] if isinstance(v, str) else list(v or [])
            language = [x for x in language if isinstance(x, str) and x.strip()]
            if not language:
                raise EpisodeError(
                    eid,
                    "language",
                    "an instruction: spec language.meta_key in the meta JSON, language.attr, "
                    "language.value, or --instruction",
                )
        task, _ = self._value(s.task, meta, data, s.meta)
        success, _ = self._value(s.success, meta, data, s.meta)
        if success is not None and not isinstance(success, (bool, np.bool_)):
            raise EpisodeError(eid, "success", f"true or false (spec success), got {success!r}")
        metadata = {
            "spec": s.path,
            "spec_sha1": self.options["spec_sha1"],
            "episode_dir": str(ep_dir),
            "data_file": data.path.name,
            "ee_pose_convention": s.ee_pose.describe(),
            "gripper": f"openness = (raw - {s.gripper.closed:g}) / ({s.gripper.open:g} - {s.gripper.closed:g})",
            "start_time_s": start,
            "language_source": lang_src,
            "meta": meta,
        }
        return Episode(
            source="custom",
            source_id=item.key,
            ee_pose=ee,
            ee_pose_cmd=ee_cmd,
            gripper=grip,
            gripper_cmd=grip_cmd,
            timestamps=timestamps,
            cameras=cams,
            language=language,
            task=str(task or language[0]),
            robot=s.robot,
            success=None if success is None else bool(success),
            joints=joints,
            metadata=metadata,
        )
