"""Scripted UR5e + Robotiq 85 episodes from the real robosuite 1.4 simulator, written in the UR5 lab layout.

The recording pretends to be a lab's own robot logged with ur_rtde: the TCP pose is a rotation vector
``[x, y, z, rx, ry, rz]`` in the robot base frame (``getActualTCPPose``), the Robotiq position register is
0 (open) .. 255 (closed), timestamps are RTDE seconds, and each camera has a ROS ``camera_info`` YAML plus its
hand-eye result. The fixed camera ("front") has lens distortion: its pinhole render is warped with a known
plumb_bob model, so the converter must undistort it. Its hand-eye result is given relative to ROS's
``base_link`` (the UR base rotated 180 degrees about z), as ROS calibration tools report it.

Ground truth for the tests (never read by the converter) goes to ``<root>/truth/<episode>.npz``: poses in the
base frame, the pinhole frames, and segmentation masks of the gripper (front camera) and the cube (wrist camera).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import yaml

from e2data import geometry

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

FRONT = "agentview"  # robosuite camera used as the lab's fixed camera
WRIST = "robot0_eye_in_hand"
FRONT_SIZE = (160, 120)  # W, H
WRIST_SIZE = (128, 96)
FRONT_D = np.array([-0.28, 0.09, 0.0009, -0.0012, 0.0])  # plumb_bob k1 k2 p1 p2 k3
HZ = 10
FINGER_CLOSED = 0.8  # gripper0_finger_joint range: 0 open .. 0.8 closed
T_BASE_BASELINK = geometry.pose_from_pos_rotvec(np.zeros(3), np.array([0, 0, np.pi]))  # ROS base_link vs UR base
T_FLANGE_TCP = geometry.pose_from_pos_rotvec(
    np.array([0, 0, 0.145]), np.array([0, 0, -np.pi / 2])
)  # right_hand -> grip_site


def _pose(xpos, xmat) -> np.ndarray:
    return geometry.make_pose(np.asarray(xmat).reshape(3, 3), np.asarray(xpos))


def distort_image(img: np.ndarray, K: np.ndarray, D: np.ndarray, nearest: bool = False) -> np.ndarray:
    """What a lens with distortion D would record, given the pinhole image with intrinsics K (same K)."""
    H, W = img.shape[:2]
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    pts = np.stack([xx.ravel(), yy.ravel()], axis=1)[:, None, :]
    und = cv2.undistortPoints(pts, K, D, P=K, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6))
    mx = und[:, 0, 0].reshape(H, W).astype(np.float32)
    my = und[:, 0, 1].reshape(H, W).astype(np.float32)
    return cv2.remap(img, mx, my, cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def camera_info(name, K, size, D=None, extrinsics=None) -> dict:
    """A ROS camera_calibration YAML (camera_info_manager format) plus the hand-eye result."""
    W, H = size
    D = np.zeros(5) if D is None else np.asarray(D)
    d = {
        "image_width": int(W),
        "image_height": int(H),
        "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(x) for x in np.asarray(K).ravel()]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [float(x) for x in D]},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]},
        "projection_matrix": {
            "rows": 3,
            "cols": 4,
            "data": [float(x) for x in np.concatenate([K, np.zeros((3, 1))], 1).ravel()],
        },
    }
    d.update(extrinsics or {})
    return d


class UR5Recorder:
    """Runs robosuite's Lift task on a UR5e with OSC_POSE and scripted waypoints; renders with mujoco.Renderer."""

    def __init__(self):
        import mujoco
        import robosuite as suite
        from robosuite import load_controller_config

        self.mujoco = mujoco
        self.env = suite.make(
            "Lift",
            robots="UR5e",
            controller_configs=load_controller_config(default_controller="OSC_POSE"),
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            control_freq=HZ,
            horizon=1000,
            ignore_done=True,
            hard_reset=False,
        )
        self.env.reset()
        m = self.model
        for size in (FRONT_SIZE, WRIST_SIZE):
            m.vis.global_.offwidth = max(m.vis.global_.offwidth, size[0])
            m.vis.global_.offheight = max(m.vis.global_.offheight, size[1])
        self.rgb = {c: mujoco.Renderer(m, s[1], s[0]) for c, s in ((FRONT, FRONT_SIZE), (WRIST, WRIST_SIZE))}
        self.seg = {c: mujoco.Renderer(m, s[1], s[0]) for c, s in ((FRONT, FRONT_SIZE), (WRIST, WRIST_SIZE))}
        for r in self.seg.values():
            r.enable_segmentation_rendering()
        for r in self.rgb.values():  # software rendering on CI: skip the expensive effects
            for flag in (
                mujoco.mjtRndFlag.mjRND_SHADOW,
                mujoco.mjtRndFlag.mjRND_REFLECTION,
                mujoco.mjtRndFlag.mjRND_SKYBOX,
            ):
                r.scene.flags[flag] = False

    @property
    def model(self):
        return self.env.sim.model._model

    @property
    def data(self):
        return self.env.sim.data._data

    def geoms_of(self, prefix: str) -> np.ndarray:
        m = self.model
        return np.array([g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.startswith(prefix)])

    def K(self, cam: str, size) -> np.ndarray:
        return geometry.K_from_fovy(float(self.model.cam_fovy[self.model.cam(cam).id]), size[0], size[1])

    def state(self) -> dict:
        d = self.data
        T_world_base = _pose(d.body("robot0_base").xpos, d.body("robot0_base").xmat)
        T_base_world = geometry.inv(T_world_base)
        out = {
            "T_base_tcp": T_base_world @ _pose(d.site("gripper0_grip_site").xpos, d.site("gripper0_grip_site").xmat),
            "T_base_flange": T_base_world @ _pose(d.body("robot0_right_hand").xpos, d.body("robot0_right_hand").xmat),
            "cube_base": geometry.transform_points(T_base_world, d.body("cube_main").xpos.copy()),
            "q": d.qpos[:6].copy(),
            "finger": float(d.qpos[6]),
        }
        for cam in (FRONT, WRIST):
            out[f"T_base_{cam}"] = T_base_world @ geometry.mujoco_cam_to_opencv(
                d.cam(cam).xpos.copy(), d.cam(cam).xmat.copy()
            )
            self.rgb[cam].update_scene(d, camera=cam)
            out[f"rgb_{cam}"] = self.rgb[cam].render().copy()
            self.seg[cam].update_scene(d, camera=cam)
            out[f"seg_{cam}"] = self.seg[cam].render()[..., 0].copy()
        return out

    def record(self, seed: int, steps: int = 20) -> list[dict]:
        """One scripted pick: approach above the cube while turning the wrist, descend, close, lift."""
        np.random.seed(seed)
        self.env.reset()
        rng = np.random.default_rng(seed)
        yaw = rng.choice([-1.0, 1.0]) * 0.25
        states = []
        for t in range(steps):
            s = self.state()
            tcp = s["T_base_tcp"][:3, 3]
            cube = s["cube_base"]
            if t < 9:
                goal, grip, rot = cube + [0, 0, 0.03], -1.0, [0.05, 0, yaw]
            elif t < 12:
                goal, grip, rot = cube + [0, 0, 0.0], -1.0, [0, 0, 0]
            elif t < 16:
                goal, grip, rot = cube + [0, 0, 0.0], 1.0, [0, 0, 0]
            else:
                goal, grip, rot = cube + [0, 0, 0.15], 1.0, [0, 0, 0]
            # OSC_POSE deltas are in the world frame; base and world axes are aligned for this robot mount
            a = np.concatenate([np.clip((goal - tcp) / 0.05, -1, 1), rot, [grip]])
            s["action_gripper"] = grip
            states.append(s)
            self.env.step(a)
        return states

    def close(self):
        for r in list(self.rgb.values()) + list(self.seg.values()):
            r.close()
        self.env.close()


def write_ur5_recordings(root, episodes: int = 2, steps: int = 20) -> dict:
    """Record ``episodes`` scripted episodes into ``root`` in the UR5 layout; returns a summary."""
    import h5py
    from scipy.spatial.transform import Rotation

    root = Path(root)
    (root / "calibration").mkdir(parents=True, exist_ok=True)
    (root / "truth").mkdir(exist_ok=True)
    rec = UR5Recorder()
    try:
        gripper_geoms, cube_geoms = rec.geoms_of("gripper0_"), rec.geoms_of("cube")
        Kf, Kw = rec.K(FRONT, FRONT_SIZE), rec.K(WRIST, WRIST_SIZE)
        calib_done = False
        t0 = 1712345678.25
        for e in range(episodes):
            states = rec.record(seed=e, steps=steps)
            T = len(states)
            tcp = np.stack([s["T_base_tcp"] for s in states])
            flange = np.stack([s["T_base_flange"] for s in states])
            T_front = np.stack([s[f"T_base_{FRONT}"] for s in states])
            T_wrist = np.stack([s[f"T_base_{WRIST}"] for s in states])
            T_ee_cam = geometry.inv(tcp) @ T_wrist
            assert np.abs(T_ee_cam - T_ee_cam[:1]).max() < 1e-6, "the wrist camera must be rigid on the hand"
            assert np.abs(geometry.inv(flange) @ tcp - T_FLANGE_TCP).max() < 1e-6
            if not calib_done:
                T_baselink_front = geometry.inv(T_BASE_BASELINK) @ T_front[0]
                q = Rotation.from_matrix(T_baselink_front[:3, :3]).as_quat()
                front = camera_info(
                    "front",
                    Kf,
                    FRONT_SIZE,
                    FRONT_D,
                    {
                        "extrinsics": {
                            "parent_frame": "base_link",
                            "child_frame": "front_color_optical_frame",
                            "eye_on_hand": False,
                            "translation": T_baselink_front[:3, 3].tolist(),
                            "rotation_quat_xyzw": q.tolist(),
                        }
                    },
                )
                wrist = camera_info("wrist", Kw, WRIST_SIZE, None, {"T_ee_cam": T_ee_cam[0].tolist()})
                (root / "calibration" / "front.yaml").write_text(yaml.safe_dump(front, sort_keys=False))
                (root / "calibration" / "wrist.yaml").write_text(yaml.safe_dump(wrist, sort_keys=False))
                calib_done = True
            pin_front = np.stack([s[f"rgb_{FRONT}"] for s in states])
            dist_front = np.stack([distort_image(f, Kf, FRONT_D) for f in pin_front])
            wrist_rgb = np.stack([s[f"rgb_{WRIST}"] for s in states])
            raw_grip = np.round(255 * np.clip([s["finger"] / FINGER_CLOSED for s in states], 0, 1)).astype(np.uint8)
            pos, rv = geometry.pose_to_pos_rotvec(tcp)
            ep = root / f"episode_{e:06d}"
            ep.mkdir(exist_ok=True)
            nxt = np.minimum(np.arange(T) + 1, T - 1)
            cmd_pos, cmd_rv = geometry.pose_to_pos_rotvec(tcp[nxt])
            with h5py.File(ep / "data.h5", "w") as f:
                f["timestamps"] = t0 + e * 100 + np.arange(T) / HZ
                f["joint_positions"] = np.stack([s["q"] for s in states])
                f["tcp_pose"] = np.concatenate([pos, rv], axis=1)
                f["gripper_position"] = raw_grip[:, None]
                f["action/tcp_pose"] = np.concatenate([cmd_pos, cmd_rv], axis=1)
                f["action/gripper"] = np.array([[0 if s["action_gripper"] < 0 else 255] for s in states], np.uint8)
                f.create_dataset("images/front", data=dist_front, compression="gzip")
                f.create_dataset("images/wrist", data=wrist_rgb, compression="gzip")
            lifted = bool(states[-1]["cube_base"][2] - states[0]["cube_base"][2] > 0.03)
            (ep / "meta.json").write_text(
                json.dumps(
                    {
                        "episode_id": e,
                        "language_instruction": "pick up the red cube",
                        "task": "lift_cube",
                        "success": lifted,
                        "robot": "ur5e",
                        "control_hz": HZ,
                        "gripper": "robotiq_2f85",
                        "cameras": ["front", "wrist"],
                        "start_time_unix_ns": int((t0 + e * 100) * 1e9),
                    }
                )
            )
            np.savez_compressed(
                root / "truth" / f"{ep.name}.npz",
                T_base_tcp=tcp,
                T_base_flange=flange,
                T_base_front=T_front,
                T_base_wrist=T_wrist,
                K_front=Kf,
                K_wrist=Kw,
                openness=1 - raw_grip / 255.0,
                pin_front=pin_front,
                dist_front=dist_front,
                cube=np.stack([s["cube_base"] for s in states]),
                seg_front_gripper=np.isin(np.stack([s[f"seg_{FRONT}"] for s in states]), gripper_geoms),
                seg_wrist_cube=np.isin(np.stack([s[f"seg_{WRIST}"] for s in states]), cube_geoms),
            )
    finally:
        rec.close()
    return {"root": root, "episodes": episodes, "steps": steps}


def load_truth(root, name: str) -> dict:
    with np.load(Path(root) / "truth" / f"{name}.npz") as z:
        return {k: z[k] for k in z.files}


# ----------------------------------------------------------------------------------------- other layouts
POSE_VARIANTS = ("quat_xyzw", "quat_wxyz", "euler_ZYX_deg", "matrix_mm")
GRIPPER_WIDTH_MM = 85.0  # the variant logs the finger gap in mm: 85 = open, 0 = closed


def encode_pose(T: np.ndarray, variant: str) -> np.ndarray:
    """T_base_tcp (T,4,4) in metres -> the raw array a lab would log in ``variant``."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_matrix(T[:, :3, :3])
    p = T[:, :3, 3]
    if variant == "quat_xyzw":
        return np.concatenate([p, R.as_quat()], axis=1)
    if variant == "quat_wxyz":
        return np.concatenate([p, R.as_quat(scalar_first=True)], axis=1)
    if variant == "euler_ZYX_deg":
        return np.concatenate([p, R.as_euler("ZYX", degrees=True)], axis=1)
    if variant == "matrix_mm":
        M = T.copy()
        M[:, :3, 3] *= 1000.0
        return M.reshape(-1, 16)
    raise ValueError(variant)


def variant_spec(variant: str) -> dict:
    """The spec (as a mapping) that describes ``write_variant``'s layout for ``variant``."""
    fmt = {
        "quat_xyzw": dict(format="quat_xyzw"),
        "quat_wxyz": dict(format="quat_wxyz"),
        "euler_ZYX_deg": dict(format="euler", euler_order="ZYX", angle_unit="deg"),
        "matrix_mm": dict(format="matrix", position_unit="mm"),
    }[variant]
    return {
        "spec_version": 1,
        "robot": "ur5e_variant",
        "episodes": {"glob": "run_*", "data": "episode.npz"},
        "timestamps": {"key": "t_ns", "unit": "ns"},
        "ee_pose": {"key": "pose", **fmt, "tcp_offset": [0, 0, 0.145, 0, 0, -np.pi / 2]},
        "gripper": {"key": "gap_mm", "open": GRIPPER_WIDTH_MM, "closed": 0},
        "joints": {"key": "q_deg", "unit": "deg"},
        "language": {"value": "pick up the red cube"},
        "task": {"value": "lift_cube"},
        "cameras": {
            "front": {"image": {"files": "front/*.png"}, "calibration": "calib/front.yaml", "mount": "fixed"},
            "wrist": {"image": {"video": "wrist.mp4"}, "calibration": "calib/wrist.yaml", "mount": "wrist"},
        },
    }


def write_variant(src, dst, variant: str, front_scale: float = 0.5) -> Path:
    """Re-log the recordings of ``src`` in another lab's layout: NPZ files, pose in ``variant``, timestamps in
    int64 ns, gripper gap in mm (open high), joints in degrees, the front camera as PNG files resized by
    ``front_scale`` (calibration stays at full size, with its extrinsic as a 4x4 T_base_cam) and the wrist
    camera as an MP4 calibrated against the flange (tool0). Returns the spec file written beside it."""
    import h5py
    import imageio.v3 as iio

    src, dst = Path(src), Path(dst)
    (dst / "calib").mkdir(parents=True, exist_ok=True)
    front = yaml.safe_load((src / "calibration" / "front.yaml").read_text())
    wrist = yaml.safe_load((src / "calibration" / "wrist.yaml").read_text())
    from scipy.spatial.transform import Rotation

    e = front.pop("extrinsics")
    T_bl_cam = geometry.pose_from_pos_quat_xyzw(np.array(e["translation"]), np.array(e["rotation_quat_xyzw"]))
    front["T_base_cam"] = (T_BASE_BASELINK @ T_bl_cam).tolist()
    T_ee_cam = np.array(wrist.pop("T_ee_cam"))
    T_tool0_cam = T_FLANGE_TCP @ T_ee_cam
    wrist["extrinsics"] = {
        "parent_frame": "tool0",
        "translation": T_tool0_cam[:3, 3].tolist(),
        "rotation_quat_xyzw": Rotation.from_matrix(T_tool0_cam[:3, :3]).as_quat().tolist(),
    }
    (dst / "calib" / "front.yaml").write_text(yaml.safe_dump(front, sort_keys=False))
    (dst / "calib" / "wrist.yaml").write_text(yaml.safe_dump(wrist, sort_keys=False))
    for ep in sorted(src.glob("episode_*")):
        out = dst / ep.name.replace("episode_", "run_")
        (out / "front").mkdir(parents=True, exist_ok=True)
        with h5py.File(ep / "data.h5", "r") as f:
            tcp = geometry.pose_from_pos_rotvec(f["tcp_pose"][:, :3], f["tcp_pose"][:, 3:])
            ts_ns = np.round(f["timestamps"][()] * 1e9).astype(np.int64)
            gap = (1.0 - f["gripper_position"][:, 0] / 255.0) * GRIPPER_WIDTH_MM
            q = np.rad2deg(f["joint_positions"][()])
            fr, wr = f["images/front"][()], f["images/wrist"][()]
        np.savez(out / "episode.npz", t_ns=ts_ns, pose=encode_pose(tcp, variant), gap_mm=gap, q_deg=q)
        W, H = int(round(fr.shape[2] * front_scale)), int(round(fr.shape[1] * front_scale))
        for t, img in enumerate(fr):
            cv2.imwrite(
                str(out / "front" / f"{t:04d}.png"), cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)[..., ::-1]
            )
        iio.imwrite(out / "wrist.mp4", wr, fps=HZ, codec="libx264", quality=9, macro_block_size=16)
    spec_path = dst / "spec.yaml"
    spec_path.write_text(yaml.safe_dump(variant_spec(variant), sort_keys=False))
    return spec_path
