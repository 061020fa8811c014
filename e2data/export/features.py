"""The features of a LeRobot export (``export/lerobot.py``): their declaration in ``meta/info.json`` (dtype,
shape, names, a description stating frames and units; a video feature's codec settings, the store's own where
its GOPs are copied: ``export/videos.py``) and one episode's per-frame arrays, keyed by feature.
"""

from __future__ import annotations

import numpy as np

from .. import geometry
from ..formats.video import CODEC_NAMES, CODECS, PIX_FMT
from ..targets import TargetSpec, chunk, compute_targets, gripper_for_targets
from .extras import Extra

STATE_NAMES = ["x", "y", "z", "r00", "r01", "r02", "r10", "r11", "r12", "gripper"]
MATRIX_NAMES = [f"m{i}{j}" for i in range(4) for j in range(4)]
K_NAMES = [f"k{i}{j}" for i in range(3) for j in range(3)]
ACTION_LAYOUT = ["tx", "ty", "tz", "r00", "r01", "r02", "r10", "r11", "r12", "gripper"]
CAMERA_SPACES = ("ours", "full", "ce")  # action spaces that need a camera


def declare_features(cams: dict[str, dict], opts, extras: list[Extra], horizon: int, fps: int, plans: dict) -> dict:
    """``meta/info.json``'s features: key -> {dtype, shape, names, description[, info]}, for the cameras
    ``cams`` (name -> {size: (W, H), wrist}) under ``opts`` (``lerobot.ExportOptions``) and their ``plans``
    (``videos.plan_cameras``), the ``extras`` and a targets ``horizon``."""
    f: dict[str, dict] = {}
    for c, meta in cams.items():
        W, H = meta["size"]
        ft = {
            "dtype": "video" if opts.video != "none" else "image",
            "shape": [H, W, 3],
            "names": ["height", "width", "channels"],
            "description": f"camera {c}: RGB, row 0 = top"
            + (", wrist camera (moves with the hand)" if meta["wrist"] else ""),
        }
        if opts.video != "none":
            ft["info"] = {
                "video.height": H,
                "video.width": W,
                "video.codec": CODEC_NAMES[CODECS[opts.video][0]],
                "video.pix_fmt": PIX_FMT,
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
                "video.g": int(CODECS[opts.video][1]["g"]),
                "video.crf": int(opts.crf if opts.crf is not None else CODECS[opts.video][1]["crf"]),
            }
            if plans[c].copy:  # the store's own GOPs (export/videos.py)
                ft["info"].update({"video.g": plans[c].gop, "video.crf": plans[c].crf, "e2data.copied_gops": True})
        f[f"observation.images.{c}"] = ft
    f["observation.state"] = {
        "dtype": "float32",
        "shape": [10],
        "names": STATE_NAMES,
        "description": "end-effector position (m, base frame), rot6d of R_base_ee (first two rows), "
        "gripper openness (0 closed, 1 open), measured",
    }
    n = opts.action_horizon
    names = ACTION_LAYOUT if n == 1 else [f"k{k}.{x}" for k in range(1, n + 1) for x in ACTION_LAYOUT]
    cam_txt = f" relative to camera {opts.action_camera}" if opts.action_space in CAMERA_SPACES else ""
    f["action"] = {
        "dtype": "float32",
        "shape": [10 * n],
        "names": names,
        "description": f"for k = 1..{n}: action space {opts.action_space!r}{cam_txt} "
        "(e2data.action_spaces.ACTION_SPACES) of the end-effector pose at step t+k (9), gripper target at t+k "
        "in [-1, 1] (1); past the end the last step repeats",
    }
    f["observation.ee_pose"] = {
        "dtype": "float64",
        "shape": [16],
        "names": MATRIX_NAMES,
        "description": "T_base_ee, end-effector -> base, metres, row-major 4x4",
    }
    for x in extras:
        if x.camera is None:
            f[x.key] = x.feature()
    for c, meta in cams.items():
        W, H = meta["size"]
        f[f"observation.cameras.{c}.intrinsics"] = {
            "dtype": "float64",
            "shape": [9],
            "names": K_NAMES,
            "description": f"K of camera {c}, row-major 3x3, pixels at {W}x{H}",
        }
        f[f"observation.cameras.{c}.T_base_cam"] = {
            "dtype": "float64",
            "shape": [16],
            "names": MATRIX_NAMES,
            "description": f"T_base_cam of camera {c}: camera -> base, OpenCV axes "
            "(x right, y down, z forward), metres, row-major 4x4",
        }
        if opts.targets:
            f[f"targets.{c}"] = {
                "dtype": "float32",
                "shape": [horizon, 10],
                "names": ["k", "component"],
                "description": f"e2data targets of camera {c} (e2data.targets): per k = 1..{horizon} "
                "[R_c<-e t_e<-e* (3), rot6d(R_c<-e* R_e<-c) (6), gripper in [-1, 1] (1)]; "
                "NaN in episodes where the camera is uncalibrated",
            }
        for x in extras:
            if x.camera == c:
                f[x.key] = x.feature()
    f["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in ("frame_index", "episode_index", "index", "task_index"):
        f[k] = {"dtype": "int64", "shape": [1], "names": None}
    return f


def episode_arrays(ep, rows: np.ndarray, cams: list[str], opts, extras: list[Extra], horizon: int) -> dict:
    """Per-frame arrays of one store episode at the exported ``rows`` (store steps), keyed by feature: poses
    row-major in metres, K in pixels, the action and targets as ``declare_features`` describes them."""
    ee = ep.ee_pose[rows]
    grip = ep.gripper[rows].astype(np.float64)
    grip_cmd = None if ep.gripper_cmd is None else ep.gripper_cmd[rows].astype(np.float64)
    poses = {c: ep.cameras[c].pose[rows] for c in cams}
    out = {
        "observation.state": np.concatenate(
            [ee[:, :3, 3], geometry.rot6d_from_matrix(ee[:, :3, :3]), grip[:, None]], axis=1
        ),
        "observation.ee_pose": ee.reshape(len(rows), 16),
    }
    ref = poses[opts.action_camera] if opts.action_space in CAMERA_SPACES else ee  # ignored by 'be'/'ee'
    action, _ = chunk(
        ref, ee, gripper_for_targets(grip, grip_cmd), TargetSpec(horizon=opts.action_horizon), opts.action_space
    )  # future steps clamped to the episode's last, as in the stored targets
    out["action"] = action.reshape(len(rows), -1)
    for x in extras:
        out[x.key] = x.rows(ep, rows)
    for c in cams:
        out[f"observation.cameras.{c}.intrinsics"] = ep.cameras[c].K[rows].reshape(len(rows), 9)
        out[f"observation.cameras.{c}.T_base_cam"] = poses[c].reshape(len(rows), 16)
        if opts.targets:
            # An uncalibrated camera's pose is a placeholder, so are its targets: NaN, never numbers that look valid.
            out[f"targets.{c}"] = (
                compute_targets(poses[c], ee, gripper_for_targets(grip, grip_cmd), TargetSpec(horizon=horizon))
                if ep.cameras[c].calibrated
                else np.full((len(rows), horizon, 10), np.nan, np.float32)
            )
    return out
