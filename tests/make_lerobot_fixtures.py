"""Writes tests/data/lerobot/{libero_like,droid_like} with lerobot's own writer (LeRobotDataset.create /
add_frame / save_episode / finalize). Run in the lerobot venv (`make venv-lerobot`):

    .venv-lerobot/bin/python tests/make_lerobot_fixtures.py tests/data/lerobot

The feature layouts are those of LeRobot's LIBERO copies (observation.images.image / image2, state = EE
position + axis-angle + 2 finger joint positions, 10 fps, frames rotated 180 degrees from the raw render, i.e.
the true image mirrored left-right) and of LeRobot's DROID port (examples/port_datasets/droid_rlds/port_droid.py:
cartesian_position xyz + extrinsic xyz Euler, gripper_position closure 0 open .. 1 closed,
camera_extrinsics.* 6-D camera -> base, 15 fps, 320x180). Frames are synthetic: a white dot drawn where the
end-effector projects through the camera whose K and pose are written to geometry.json next to the data,
so a test can check that an import puts the geometry and the pixels back together.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from scipy.spatial.transform import Rotation


def look_at(eye, target):
    """T_base_cam (OpenCV axes) of a camera at ``eye`` looking at ``target`` with base +z up."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = eye
    return T


def draw(K, T_base_cam, p_base, W, H, seed):
    rng = np.random.default_rng(seed)
    img = np.full((H, W, 3), 40, np.uint8) + rng.integers(0, 20, (1, 1, 3), dtype=np.uint8)
    pc = np.linalg.inv(T_base_cam) @ np.append(p_base, 1.0)
    u, v = (K @ (pc[:3] / pc[2]))[:2]
    yy, xx = np.mgrid[0:H, 0:W]
    img[(xx - u) ** 2 + (yy - v) ** 2 <= 4.0] = 255
    return img, (float(u), float(v))


def trajectory(T, seed):
    t = np.linspace(0, 1, T)
    pos = np.stack([0.45 + 0.15 * t, -0.12 + 0.05 * np.sin(2 * t + seed), 0.25 + 0.05 * t], axis=1)
    rot = Rotation.from_euler("xyz", np.stack([np.pi + 0.1 * t, 0.2 * t, 0.3 * t + seed], axis=1))
    return pos, rot


def libero_like(root: Path):
    W = H = 64
    fovy = 45.0
    f = 0.5 * H / np.tan(np.deg2rad(fovy) / 2)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    cam = look_at(
        np.array([1.3, 0.3, 0.9]), np.array([0.5, 0.12, 0.25])
    )  # aimed beside the path: mirroring moves the dot
    features = {
        "observation.images.image": {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channel"]},
        "observation.images.image2": {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channel"]},
        "observation.state": {
            "dtype": "float32",
            "shape": (8,),
            "names": {"motors": ["x", "y", "z", "axis_angle1", "axis_angle2", "axis_angle3", "gripper", "gripper"]},
        },
        "action": {
            "dtype": "float32",
            "shape": (7,),
            "names": {"motors": ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]},
        },
    }
    ds = LeRobotDataset.create(
        "e2data/libero_like", fps=10, features=features, root=root, robot_type="panda", use_videos=True
    )
    truth = []
    for e in range(2):
        T = 8
        pos, rot = trajectory(T, e)
        q = np.linspace(0.039, 0.002, T)  # finger joint 1 (m): 0.04 open .. 0 closed; joint 2 = -joint 1
        pixels = []
        for t in range(T):
            img, uv = draw(K, cam, pos[t], W, H, e)
            pixels.append(uv)
            ds.add_frame(
                {
                    "observation.images.image": img[:, ::-1].copy(),  # stored = true image mirrored left-right
                    "observation.images.image2": np.full((H, W, 3), 90, np.uint8),
                    "observation.state": np.concatenate([pos[t], rot[t].as_rotvec(), [q[t], -q[t]]]).astype(np.float32),
                    "action": np.zeros(7, np.float32),
                    "task": f"put the bowl on plate {e}",
                }
            )
        ds.save_episode()
        truth.append({"pixels_true_image": pixels})
    ds.finalize()
    return {"image": {"K": K.tolist(), "T_base_cam": cam.tolist(), "size": [W, H], "fovy_deg": fovy}, "episodes": truth}


def droid_like(root: Path):
    W, H = 320, 180
    K = np.array([[522.42, 0, 653.96], [0, 522.42, 358.79], [0, 0, 1.0]])  # DROID's nominal ZED 2 K at 1280x720
    K_small = K.copy()
    K_small[0] *= W / 1280
    K_small[1] *= H / 720
    K_small[0, 2] = (K[0, 2] + 0.5) * W / 1280 - 0.5  # pixel-centre exact resize
    K_small[1, 2] = (K[1, 2] + 0.5) * H / 720 - 0.5
    cams = {
        "exterior_1_left": look_at(np.array([0.55, 0.7, 0.6]), np.array([0.5, -0.1, 0.25])),
        "exterior_2_left": look_at(np.array([0.6, -0.8, 0.55]), np.array([0.5, -0.1, 0.25])),
    }
    vec6 = {"dtype": "float32", "shape": (6,), "names": {"axes": ["x", "y", "z", "roll", "pitch", "yaw"]}}
    video = {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channels"]}
    features = {
        "language_instruction": {"dtype": "string", "shape": (1,), "names": None},
        "observation.state.gripper_position": {"dtype": "float32", "shape": (1,), "names": {"axes": ["gripper"]}},
        "observation.state.cartesian_position": vec6,
        "observation.state.joint_position": {
            "dtype": "float32",
            "shape": (7,),
            "names": {"axes": [f"joint_{i}" for i in range(7)]},
        },
        "observation.images.wrist_left": video,
        "observation.images.exterior_1_left": video,
        "observation.images.exterior_2_left": video,
        "action.gripper_position": {"dtype": "float32", "shape": (1,), "names": {"axes": ["gripper"]}},
        "action.cartesian_position": vec6,
        "camera_extrinsics.wrist_left": vec6,
        "camera_extrinsics.exterior_1_left": vec6,
        "camera_extrinsics.exterior_2_left": vec6,
        "is_episode_successful": {"dtype": "bool", "shape": (1,), "names": None},
    }
    ds = LeRobotDataset.create(
        "e2data/droid_like", fps=15, features=features, root=root, robot_type="Franka", use_videos=True
    )
    truth = []
    for e in range(2):
        T = 6
        pos, rot = trajectory(T, e)
        ee0 = np.eye(4)
        ee0[:3, :3], ee0[:3, 3] = rot[0].as_matrix(), pos[0]
        wrist0 = ee0 @ np.array([[0, -1, 0, 0.05], [1, 0, 0, 0], [0, 0, 1, 0.02], [0, 0, 0, 1.0]])
        closure = np.linspace(0.0, 0.8, T)
        pixels = {c: [] for c in cams}
        for t in range(T):
            frame = {
                "language_instruction": f"pick up the marker {e}",
                "task": f"pick up the marker {e}",
                "observation.state.gripper_position": np.array([closure[t]], np.float32),
                "observation.state.cartesian_position": np.concatenate([pos[t], rot[t].as_euler("xyz")]).astype(
                    np.float32
                ),
                "observation.state.joint_position": np.zeros(7, np.float32),
                "observation.images.wrist_left": np.full((H, W, 3), 70, np.uint8),
                "action.gripper_position": np.array([min(closure[t] + 0.1, 1.0)], np.float32),
                "action.cartesian_position": np.concatenate(
                    [pos[min(t + 1, T - 1)], rot[min(t + 1, T - 1)].as_euler("xyz")]
                ).astype(np.float32),
                "camera_extrinsics.wrist_left": np.concatenate(
                    [wrist0[:3, 3], Rotation.from_matrix(wrist0[:3, :3]).as_euler("xyz")]
                ).astype(np.float32),
                "is_episode_successful": np.array([e == 0]),
            }
            for c, T_cam in cams.items():
                img, uv = draw(K_small, T_cam, pos[t], W, H, e)
                pixels[c].append(uv)
                frame[f"observation.images.{c}"] = img
                frame[f"camera_extrinsics.{c}"] = np.concatenate(
                    [T_cam[:3, 3], Rotation.from_matrix(T_cam[:3, :3]).as_euler("xyz")]
                ).astype(np.float32)
            ds.add_frame(frame)
        ds.save_episode()
        truth.append({"pixels": pixels})
    ds.finalize()
    return {"K_1280x720": K.tolist(), "K_320x180": K_small.tolist(), "episodes": truth}


def main(out: str) -> None:
    out_dir = Path(out)
    for name, make in (("libero_like", libero_like), ("droid_like", droid_like)):
        root = out_dir / name
        shutil.rmtree(root, ignore_errors=True)
        geometry = make(root)
        shutil.rmtree(root / "images", ignore_errors=True)  # lerobot's temporary frame folder
        (root / "geometry.json").write_text(json.dumps(geometry, indent=1))


if __name__ == "__main__":
    main(sys.argv[1])
