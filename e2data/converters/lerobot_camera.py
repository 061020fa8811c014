"""A LeRobot camera of one episode -> ``episode.Camera``: its frames, K at the stored size and ``T_base_cam``
(camera -> base, OpenCV axes, metres), as the spec's ``cameras`` entries say (``lerobot_spec.CameraSpec``).

K comes from a per-frame feature, fixed values or a nominal field of view, scaled to the stored size
(``geometry.K_scale``, pixel-centre exact), else from a camera_info YAML under ``--calibration`` (its distortion
undone here, once); a pose from a per-frame feature (``T_base_cam``, or a wrist camera's first-step pose that then
follows the hand, or ``T_ee_cam``) or the calibration file; otherwise the camera is uncalibrated (placeholder K
of ``UNCALIBRATED_FOVY`` and identity pose) for ``e2data calibrate``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np

from .. import geometry
from .. import images as imgs
from ..episode import Camera
from ..errors import EpisodeError
from ..formats import lerobot_v3 as fmt
from ..formats.video import decode_range
from .camera_info import load_calibration, undistort_frames, undistort_maps
from .lerobot_spec import WILDCARD, CameraSpec, Columns, LerobotSpec
from .spec_vocabulary import SpecError

UNCALIBRATED_FOVY = 60.0  # placeholder K (degrees) for a camera with no intrinsics at all; flagged uncalibrated


def read_vector(rows: dict, cols: Columns, eid: str, what: str) -> np.ndarray:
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


def read_pose(rows, src, eid: str, what: str) -> np.ndarray:
    a = read_vector(rows, src.columns, eid, what)
    try:
        P = src.pose.to_matrix(a)
    except ValueError as exc:
        raise EpisodeError(eid, src.columns.key, f"{exc} (spec {what}: {src.pose.format})") from None
    if not np.all(np.isfinite(P)):
        raise EpisodeError(eid, src.columns.key, f"finite values ({what})")
    return P


class LerobotCameras:
    """The spec's cameras of the dataset ``data`` (wildcard entries expanded once, here) and their geometry."""

    def __init__(self, data: fmt.LeRobotDir, spec: LerobotSpec, calib_dir: Path | None):
        self.data, self.spec, self.calib_dir = data, spec, calib_dir
        self._calibs: dict[str, Any] = {}
        self.specs = self._specs()

    def _specs(self) -> dict[str, CameraSpec]:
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

    def camera(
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
                read_vector(rows, ks.columns, eid, f"cameras.{cs.name}.intrinsics")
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
            P = read_pose(rows, ex.pose, eid, f"cameras.{cs.name}.extrinsics")
            raw = read_vector(rows, ex.pose.columns, eid, f"cameras.{cs.name}.extrinsics")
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
    c = copy.deepcopy(w)
    c.name, c.image = name, w.image.replace("{camera}", name)
    if c.intrinsics is not None and c.intrinsics.columns is not None:
        c.intrinsics.columns.key = c.intrinsics.columns.key.replace("{camera}", name)
    if c.extrinsics is not None:
        c.extrinsics.pose.columns.key = c.extrinsics.pose.columns.key.replace("{camera}", name)
        c.extrinsics.pose.pose.key = c.extrinsics.pose.columns.key
    return c
