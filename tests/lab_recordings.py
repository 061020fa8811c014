"""Cheap recordings in the shipped UR5 + Robotiq lab layout (``e2data/specs/ur5_robotiq.yaml``), for the
scale-out tests and benchmarks, where the converter must be real but the simulator's cost would dominate.

The layout is exactly the one docs/sources/custom.md describes (``calibration/front.yaml`` with ``T_base_cam``,
``calibration/wrist.yaml`` with ``T_ee_cam``, ``episode_<i>/data.h5`` + ``meta.json``, TCP pose as
``[x, y, z, rx, ry, rz]``, Robotiq register 0 open .. 255 closed); the trajectories, camera poses and
images are those of ``tests/synthetic.py`` (an end-effector sweeping in front of a fixed camera, a wrist
camera rigid on the hand, gradient images with per-step noise), so every converted episode validates.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml
from synthetic import synthetic_episode

from e2data import geometry

SPEC = "ur5_robotiq"


def _camera_info(name: str, K: np.ndarray, width: int, height: int, extrinsic: dict) -> dict:
    return {
        "image_width": int(width),
        "image_height": int(height),
        "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(x) for x in K.ravel()]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5},
        **extrinsic,
    }


def write_lab_recordings(root, episodes: int = 6, steps: int = 24, size=(64, 48)) -> Path:
    """Write ``episodes`` recordings of ``steps`` steps with a front and a wrist camera of ``size`` (W, H)."""
    import h5py

    root = Path(root)
    (root / "calibration").mkdir(parents=True, exist_ok=True)
    for e in range(episodes):
        ep = synthetic_episode(T=steps, seed=e, cams=("front", "wrist"), size=size)
        if e == 0:  # synthetic_episode: K (3,3), a fixed front camera (4,4), the wrist camera (T,4,4)
            front, wrist = ep.cameras["front"], ep.cameras["wrist"]
            T_ee_cam = geometry.inv(ep.ee_pose[0]) @ wrist.T_base_cam[0]
            for name, cam, extrinsic in (
                ("front", front, {"T_base_cam": np.asarray(front.T_base_cam).tolist()}),
                ("wrist", wrist, {"T_ee_cam": T_ee_cam.tolist()}),
            ):
                info = _camera_info(name, np.asarray(cam.K), *size, extrinsic)
                (root / "calibration" / f"{name}.yaml").write_text(yaml.safe_dump(info, sort_keys=False))
        pos, rotvec = geometry.pose_to_pos_rotvec(ep.ee_pose)
        register = np.round(255 * (1 - ep.gripper)).astype(np.uint8)[:, None]
        folder = root / f"episode_{e:06d}"
        folder.mkdir(exist_ok=True)
        with h5py.File(folder / "data.h5", "w") as f:
            f["timestamps"] = 1712345678.0 + e * 100 + ep.timestamps
            f["tcp_pose"] = np.concatenate([pos, rotvec], axis=1)
            f["joint_positions"] = ep.joints[:, :6]
            f["gripper_position"] = register
            f["action/tcp_pose"] = np.concatenate([pos, rotvec], axis=1)
            f["action/gripper"] = register
            f["images/front"] = ep.cameras["front"].rgb
            f["images/wrist"] = ep.cameras["wrist"].rgb
        (folder / "meta.json").write_text(
            json.dumps({"language_instruction": "sweep past the camera", "task": "sweep", "success": True})
        )
    return root
