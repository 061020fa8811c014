"""ManiSkill fixtures written in the exact on-disk formats, from a scene with known geometry.

ManiSkill's renderer needs a GPU device, so the images are drawn here: each frame of the fixed camera shows a
white dot where the TCP projects and a green dot 5 cm along the TCP's approach (z) axis; each frame of the hand
camera shows a white dot where a fixed world point (the "cube") projects. A test that reads the stored K and
pose back can then check that they put the end-effector where the pixels are.

* ``write_h5``: ManiSkill3 ``RecordEpisode`` layout (``traj_<id>`` groups, T actions, T+1 observations,
  ``tcp_pose`` [x,y,z,qw,qx,qy,qz], ``extrinsic_cv`` (3,4) world->camera OpenCV, ``cam2world_gl`` camera->world
  OpenGL, ``intrinsic_cv``, rgb, depth int16 mm) plus the JSON beside it.
* ``write_rlds``: a TFDS dataset with the feature spec of ``maniskill_dataset_converted_externally_to_rlds``
  0.1.0 as published in the TFDS catalogue (256x256 PNG images, uint16 depth / 2**10 = m, (4,4) extrinsics).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from e2data import geometry

CUBE = np.array([0.0, 0.02, 0.02])  # a fixed world point seen by the hand camera
T_TCP_HANDCAM = geometry.make_pose(
    np.eye(3), [0.0, 0.03, -0.12]
)  # hand camera 12 cm behind the TCP, looking along its z
AXIS_LEN = 0.1


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_cam`` in OpenCV axes (z forward, y down) for a camera at ``eye`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return geometry.make_pose(np.stack([x, y, z], axis=1), eye)


@dataclass
class Truth:
    """Ground truth of one episode with T actions (T+1 observations)."""

    tcp: np.ndarray  # (T+1,4,4) T_world_tcp
    fingers: np.ndarray  # (T+1,2) metres
    actions: np.ndarray  # (T,7)
    cams: dict  # name -> dict(K (3,3), pose (T+1,4,4) T_world_cam OpenCV, size (W,H))


def make_truth(T: int = 6, seed: int = 0, size=(128, 128), hand_size=(96, 96)) -> Truth:
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, T + 1)
    pos = np.stack([0.06 - 0.12 * s, -0.05 + 0.1 * s, 0.26 - 0.12 * s], axis=1) + rng.normal(0, 0.005, (T + 1, 3))
    # TCP z pointing down onto the table, with a yaw and a tilt that change over time (quaternion order matters)
    rot = (
        Rotation.from_euler("z", (0.3 + 0.8 * s)[:, None])
        * Rotation.from_euler("x", (np.pi + 0.15 * s)[:, None])
        * Rotation.from_euler("y", (0.2 * s)[:, None])
    )
    tcp = geometry.make_pose(rot.as_matrix(), pos)
    fingers = np.stack([0.04 - 0.035 * s, 0.04 - 0.035 * s], axis=1)
    actions = np.concatenate([rng.uniform(-0.5, 0.5, (T, 6)), np.linspace(1, -1, T)[:, None]], axis=1)
    W, H = size
    base_K = geometry.K_from_fovy(90.0, W, H)  # ManiSkill base_camera: fovy pi/2 -> f = H/2
    base_pose = np.broadcast_to(look_at([0.3, 0.0, 0.6], [-0.1, 0.0, 0.1]), (T + 1, 4, 4)).copy()
    hw, hh = hand_size
    hand_K = np.array([[50.0, 0, hw / 2 - 0.5], [0, 52.0, hh / 2 + 1.0], [0, 0, 1]])
    hand_pose = tcp @ T_TCP_HANDCAM
    cams = {
        "base_camera": dict(K=base_K, pose=base_pose, size=size),
        "hand_camera": dict(K=hand_K, pose=hand_pose, size=hand_size),
    }
    return Truth(tcp=tcp, fingers=fingers, actions=actions.astype(np.float32), cams=cams)


def _dot(img, uv, color):
    u, v = (int(round(x * 16)) for x in uv)
    cv2.circle(img, (u, v), 48, color, -1, lineType=cv2.LINE_AA, shift=4)  # radius 3 px, sub-pixel centre


def render(truth: Truth, cam: str, t: int) -> np.ndarray:
    """The frame of ``cam`` at observation t: dark background, dots at the known projections."""
    c = truth.cams[cam]
    W, H = c["size"]
    img = np.full((H, W, 3), 30, np.uint8)
    if cam == "base_camera":
        uv, _ = geometry.project(c["K"], c["pose"][t], truth.tcp[t, :3, 3])
        tip = geometry.transform_points(truth.tcp[t], np.array([0, 0, AXIS_LEN]))
        uv2, _ = geometry.project(c["K"], c["pose"][t], tip)
        _dot(img, uv2, (0, 255, 0))
        _dot(img, uv, (255, 255, 255))
    else:
        uv, _ = geometry.project(c["K"], c["pose"][t], CUBE)
        _dot(img, uv, (255, 255, 255))
    return img


def depth_m(truth: Truth, cam: str, t: int) -> float:
    """The fixture's depth value (the same at every pixel): the TCP's depth in that camera, metres."""
    c = truth.cams[cam]
    return float(geometry.transform_points(geometry.inv(c["pose"][t]), truth.tcp[t, :3, 3])[2])


def dot_centre(img: np.ndarray, color: str = "white") -> np.ndarray:
    """Centroid (u, v) of the white (or green) dot in an RGB frame."""
    img = img.astype(np.int32)
    if color == "white":
        w = np.clip(img.min(axis=-1) - 30, 0, None).astype(float)
    else:
        w = np.clip(img[..., 1] - np.maximum(img[..., 0], img[..., 2]), 0, None).astype(float)
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    return np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])


# ----------------------------------------------------------------------------------------- ManiSkill3 h5
def write_h5(
    path,
    episodes: int = 2,
    T: int = 6,
    env_id: str = "PickCube-v1",
    cv_as_4x4: bool = False,
    corrupt_gl: set = frozenset(),
    successes=None,
    xyzw_quat: bool = False,
    maniskill2: bool = False,
) -> list[Truth]:
    """Write ``path`` (.h5) and its .json in the ManiSkill3 RecordEpisode layout; return the truths.

    ``corrupt_gl``: episode ids whose cam2world_gl is written without the OpenGL axis change (disagrees with
    extrinsic_cv). ``xyzw_quat``: write tcp_pose with the wrong quaternion order (a negative control).
    ``maniskill2``: the older ManiSkill2 names (obs/image, obs/camera_param) with float32 depth in metres.
    """
    data_grp, param_grp = ("image", "camera_param") if maniskill2 else ("sensor_data", "sensor_param")
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    truths, eps = [], []
    with h5py.File(path, "w") as f:
        for i in range(episodes):
            tr = make_truth(T + i, seed=i)
            truths.append(tr)
            n = len(tr.tcp)
            g = f.create_group(f"traj_{i}")
            g.create_dataset("actions", data=tr.actions)
            g.create_dataset("terminated", data=np.zeros(n - 1, bool))
            g.create_dataset("truncated", data=np.zeros(n - 1, bool))
            succ = np.zeros(n - 1, bool)
            succ[-1] = True
            g.create_dataset("success", data=succ)
            g.create_dataset("env_states/actors/cube", data=np.zeros((n, 13), np.float32))
            pos, q = tr.tcp[:, :3, 3], Rotation.from_matrix(tr.tcp[:, :3, :3]).as_quat(scalar_first=not xyzw_quat)
            g.create_dataset("obs/extra/tcp_pose", data=np.concatenate([pos, q], axis=1).astype(np.float32))
            g.create_dataset("obs/extra/goal_pos", data=np.zeros((n, 3), np.float32))
            qpos = np.concatenate([np.tile(np.linspace(-0.5, 0.5, 7), (n, 1)), tr.fingers], axis=1)
            g.create_dataset("obs/agent/qpos", data=qpos.astype(np.float32))
            g.create_dataset("obs/agent/qvel", data=np.zeros_like(qpos, dtype=np.float32))
            for cam, c in tr.cams.items():
                extr = geometry.inv(c["pose"])
                extr = extr if cv_as_4x4 else extr[:, :3, :]
                gl = c["pose"] if i in corrupt_gl else geometry.opencv_to_opengl(c["pose"])
                p = f"obs/{param_grp}/{cam}"
                g.create_dataset(f"{p}/extrinsic_cv", data=extr.astype(np.float32))
                g.create_dataset(f"{p}/cam2world_gl", data=gl.astype(np.float32))
                g.create_dataset(f"{p}/intrinsic_cv", data=np.broadcast_to(c["K"], (n, 3, 3)).astype(np.float32))
                W, H = c["size"]
                rgb = np.stack([render(tr, cam, t) for t in range(n)])
                g.create_dataset(f"obs/{data_grp}/{cam}/rgb", data=rgb, compression="gzip", compression_opts=5)
                if maniskill2:
                    d = np.stack([np.full((H, W, 1), depth_m(tr, cam, t)) for t in range(n)]).astype(np.float32)
                else:
                    d = np.stack([np.full((H, W, 1), round(depth_m(tr, cam, t) * 1000.0)) for t in range(n)]).astype(
                        np.int16
                    )
                g.create_dataset(f"obs/{data_grp}/{cam}/depth", data=d, compression="gzip", compression_opts=5)
            eps.append(
                {
                    "episode_id": i,
                    "episode_seed": 100 + i,
                    "control_mode": "pd_ee_delta_pose",
                    "elapsed_steps": n - 1,
                    "reset_kwargs": {"seed": 100 + i, "options": {}},
                    "success": bool(successes[i]) if successes is not None else True,
                    "fail": False,
                }
            )
    meta = {
        "env_info": {
            "env_id": env_id,
            "max_episode_steps": 50,
            "env_kwargs": {
                "obs_mode": "rgbd",
                "control_mode": "pd_ee_delta_pose",
                "sim_backend": "physx_cpu",
                "render_mode": "rgb_array",
                "reward_mode": "dense",
            },
        },
        "commit_info": {"commit": "0" * 40},
        "source_type": "motionplanning",
        "source_desc": "e2data test fixture",
        "episodes": eps,
    }
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    return truths


# ----------------------------------------------------------------------------------------- RLDS
RLDS_SIZE = 256


def rlds_features(encoding: str = "png"):
    """The feature spec of maniskill_dataset_converted_externally_to_rlds 0.1.0 (TFDS catalogue)."""
    import tensorflow_datasets as tfds

    tfds_features = tfds.features
    S = RLDS_SIZE
    f32 = np.float32
    obs = {
        "base_pose": tfds_features.Tensor(shape=(7,), dtype=f32),
        "depth": tfds_features.Image(shape=(S, S, 1), dtype=np.uint16, encoding_format="png"),
        "image": tfds_features.Image(shape=(S, S, 3), dtype=np.uint8, encoding_format=encoding),
        "main_camera_cam2world_gl": tfds_features.Tensor(shape=(4, 4), dtype=f32),
        "main_camera_extrinsic_cv": tfds_features.Tensor(shape=(4, 4), dtype=f32),
        "main_camera_intrinsic_cv": tfds_features.Tensor(shape=(3, 3), dtype=f32),
        "state": tfds_features.Tensor(shape=(18,), dtype=f32),
        "target_object_or_part_final_pose": tfds_features.Tensor(shape=(7,), dtype=f32),
        "target_object_or_part_final_pose_valid": tfds_features.Tensor(shape=(7,), dtype=np.uint8),
        "target_object_or_part_initial_pose": tfds_features.Tensor(shape=(7,), dtype=f32),
        "target_object_or_part_initial_pose_valid": tfds_features.Tensor(shape=(7,), dtype=np.uint8),
        "tcp_pose": tfds_features.Tensor(shape=(7,), dtype=f32),
        "wrist_camera_cam2world_gl": tfds_features.Tensor(shape=(4, 4), dtype=f32),
        "wrist_camera_extrinsic_cv": tfds_features.Tensor(shape=(4, 4), dtype=f32),
        "wrist_camera_intrinsic_cv": tfds_features.Tensor(shape=(3, 3), dtype=f32),
        "wrist_depth": tfds_features.Image(shape=(S, S, 1), dtype=np.uint16, encoding_format="png"),
        "wrist_image": tfds_features.Image(shape=(S, S, 3), dtype=np.uint8, encoding_format=encoding),
    }
    return tfds_features.FeaturesDict(
        {
            "episode_metadata": tfds_features.FeaturesDict(
                {"episode_id": tfds_features.Text(), "file_path": tfds_features.Text()}
            ),
            "steps": tfds_features.Dataset(
                {
                    "action": tfds_features.Tensor(shape=(7,), dtype=f32),
                    "discount": tfds_features.Scalar(dtype=f32),
                    "is_first": np.bool_,
                    "is_last": np.bool_,
                    "is_terminal": np.bool_,
                    "language_embedding": tfds_features.Tensor(shape=(512,), dtype=f32),
                    "language_instruction": tfds_features.Text(),
                    "observation": tfds_features.FeaturesDict(obs),
                    "reward": tfds_features.Scalar(dtype=f32),
                }
            ),
        }
    )


def _rlds_episode(tr: Truth, name: str, instruction: str) -> dict:
    steps = []
    n = len(tr.tcp)
    q = Rotation.from_matrix(tr.tcp[:, :3, :3]).as_quat(scalar_first=True)
    rename = {"base_camera": "main_camera", "hand_camera": "wrist_camera"}
    for t in range(n):
        o = {
            "base_pose": np.array([-0.615, 0, 0, 1, 0, 0, 0], np.float32),
            "state": np.concatenate([np.linspace(-0.5, 0.5, 7), tr.fingers[t], np.zeros(9)]).astype(np.float32),
            "tcp_pose": np.concatenate([tr.tcp[t, :3, 3], q[t]]).astype(np.float32),
        }
        for k in ("final", "initial"):
            o[f"target_object_or_part_{k}_pose"] = np.zeros(7, np.float32)
            o[f"target_object_or_part_{k}_pose_valid"] = np.zeros(7, np.uint8)
        for cam, c in tr.cams.items():
            pre = rename[cam]
            o[f"{pre}_extrinsic_cv"] = geometry.inv(c["pose"][t]).astype(np.float32)
            o[f"{pre}_cam2world_gl"] = geometry.opencv_to_opengl(c["pose"][t]).astype(np.float32)
            o[f"{pre}_intrinsic_cv"] = c["K"].astype(np.float32)
            img = render(tr, cam, t)
            o["image" if cam == "base_camera" else "wrist_image"] = img
            dval = int(round(depth_m(tr, cam, t) * 2**10))
            o["depth" if cam == "base_camera" else "wrist_depth"] = np.full((RLDS_SIZE, RLDS_SIZE, 1), dval, np.uint16)
        steps.append(
            {
                "observation": o,
                "action": tr.actions[t] if t < n - 1 else np.zeros(7, np.float32),
                "discount": 1.0,
                "reward": float(t == n - 1),
                "is_first": t == 0,
                "is_last": t == n - 1,
                "is_terminal": t == n - 1,
                "language_instruction": instruction,
                "language_embedding": np.zeros(512, np.float32),
            }
        )
    return {
        "steps": steps,
        "episode_metadata": {"episode_id": name, "file_path": f"/demos/{name.split('_traj_')[0]}/trajectory.h5"},
    }


def write_rlds(data_dir, episodes: int = 2, T: int = 4, encoding: str = "png") -> tuple[Path, list[Truth]]:
    """Build a tiny RLDS dataset with the published feature spec; return its builder folder and the truths.

    Both cameras render at 256x256 (the published size). ``encoding='jpeg'`` writes JPEG frames instead (the
    converter keeps such bytes as they are).
    """
    import tensorflow_datasets as tfds

    size = (RLDS_SIZE, RLDS_SIZE)
    truths = [make_truth(T + i, seed=10 + i, size=size, hand_size=size) for i in range(episodes)]
    names = [f"PickCube-v0_traj_{i}" for i in range(episodes)]
    features = rlds_features(encoding)

    class Builder(tfds.core.GeneratorBasedBuilder, skip_registration=True):
        name = "maniskill_dataset_converted_externally_to_rlds"
        VERSION = tfds.core.Version("0.1.0")
        RELEASE_NOTES = {"0.1.0": "Initial release."}

        def _info(self):
            return tfds.core.DatasetInfo(builder=self, features=features)

        def _split_generators(self, dl_manager):
            return {"train": self._generate_examples()}

        def _generate_examples(self):
            for nm, tr in zip(names, truths):
                yield nm, _rlds_episode(tr, nm, "Pick up the red cube and move it to a goal position.")

    b = Builder(data_dir=str(data_dir))
    b.download_and_prepare(download_config=tfds.download.DownloadConfig(try_download_gcs=False))
    return Path(b.data_dir), truths
