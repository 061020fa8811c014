"""A procedurally textured MuJoCo scene with known camera poses, for calibration tests and measurements.

The scene: a 1.2 m x 1.2 m textured table (the base frame's z = 0 plane), three textured walls and a few
textured boxes; a mocap ``hand`` body carrying a rigidly mounted wrist camera (``wrist``) and two finger
geoms in its view; fixed cameras looking down at the table from about 30 degrees off vertical. Textures are
multi-octave colour noise plus random shapes (no repetition, so SIFT matches are unambiguous).

The end-effector frame is the ``tcp`` site (z = approach direction, pointing down at rest). Camera poses
come from MuJoCo's ``cam_xpos``/``cam_xmat`` through ``geometry.mujoco_cam_to_opencv`` (OpenCV axes), K from
``cam_fovy`` with the principal point at the image centre in e2data's integer pixel-centre convention.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .. import geometry
from ..episode import Camera, Episode

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

# Fixed cameras: name -> (position m, look-at point m, vertical fov deg).
FIXED_CAMERAS = {
    "front": ((0.25, -0.50, 0.95), (0.0, 0.0, 0.0), 50.0),
    "side": ((-0.55, 0.15, 0.90), (0.0, 0.0, 0.0), 50.0),
}
WRIST_FOVY = 65.0
# Wrist mount, tcp -> camera (OpenCV axes): 9 cm behind the tcp along the approach axis, 6 cm off to the
# side, tilted 25 degrees towards the fingers and rolled 90 degrees about its optical axis.
WRIST_MOUNT = geometry.make_pose(Rotation.from_euler("XZ", [25.0, 90.0], degrees=True).as_matrix(), [0.0, 0.07, -0.10])


def texture(seed: int, size: int = 1024) -> np.ndarray:
    """(size,size,3) uint8 RGB: colour noise over four octaves plus random circles, rectangles and lines."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.zeros((size, size, 3), np.float32)
    for octave, weight in ((8, 0.45), (32, 0.3), (128, 0.15), (512, 0.1)):
        noise = rng.random((octave, octave, 3)).astype(np.float32)
        img += weight * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    img = np.clip(img * 255, 0, 255).astype(np.uint8)
    for _ in range(220):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        kind = rng.integers(3)
        p = tuple(int(v) for v in rng.integers(0, size, 2))
        if kind == 0:
            cv2.circle(img, p, int(rng.integers(4, 40)), colour, -1 if rng.random() < 0.6 else 3, cv2.LINE_AA)
        elif kind == 1:
            q = tuple(int(v) for v in np.add(p, rng.integers(-60, 60, 2)))
            cv2.rectangle(img, p, q, colour, -1 if rng.random() < 0.6 else 3, cv2.LINE_AA)
        else:
            q = tuple(int(v) for v in rng.integers(0, size, 2))
            cv2.line(img, p, q, colour, int(rng.integers(1, 5)), cv2.LINE_AA)
    return img


def _look_at_xyaxes(pos, target) -> str:
    """MuJoCo camera ``xyaxes`` (x right, y up; the camera looks along -z) looking from pos to target."""
    f = np.subtract(target, pos)
    f = f / np.linalg.norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return " ".join(f"{v:.6f}" for v in (*x, *y))


def scene_xml(tex_dir: str, width: int, height: int) -> str:
    R_mj = WRIST_MOUNT[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes -> MuJoCo (y up, looks -z)
    q = Rotation.from_matrix(R_mj).as_quat(scalar_first=True)
    # the tcp site sits 0.1 m along the hand's z; the camera is given in the hand frame
    cam_pos = WRIST_MOUNT[:3, 3] + np.array([0.0, 0.0, 0.10])
    pos, quat = " ".join(f"{v:.6f}" for v in cam_pos), " ".join(f"{v:.8f}" for v in q)
    fixed = "\n".join(
        f'<camera name="{n}" pos="{" ".join(map(str, p))}" xyaxes="{_look_at_xyaxes(p, t)}" fovy="{fov}"/>'
        for n, (p, t, fov) in FIXED_CAMERAS.items()
    )
    mats = "\n".join(
        f'<texture name="t{i}" type="2d" file="{tex_dir}/tex{i}.png"/>'
        f'<material name="m{i}" texture="t{i}" texrepeat="1 1" texuniform="false" specular="0.1"/>'
        for i in range(6)
    )
    return f"""
<mujoco model="e2data-calibration-scene">
  <visual><global offwidth="{max(width, 640)}" offheight="{max(height, 480)}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/><quality shadowsize="0"/></visual>
  <asset>{mats}</asset>
  <worldbody>
    <geom name="table" type="plane" size="0.6 0.6 0.01" material="m0"/>
    <geom type="plane" pos="0 0.6 0.4" size="0.6 0.4 0.01" euler="90 0 0" material="m1"/>
    <geom type="plane" pos="-0.6 0 0.4" size="0.4 0.6 0.01" euler="0 90 0" material="m2"/>
    <geom type="plane" pos="0.6 0 0.4" size="0.4 0.6 0.01" euler="0 -90 0" material="m3"/>
    <geom type="box" pos="0.18 0.2 0.05" size="0.06 0.05 0.05" euler="0 0 25" material="m4"/>
    <geom type="box" pos="-0.2 -0.15 0.04" size="0.05 0.08 0.04" euler="0 0 -10" material="m5"/>
    {fixed}
    <body name="hand" mocap="true" pos="0 0 0.45">
      <geom type="box" size="0.03 0.03 0.02" rgba="0.3 0.3 0.35 1" contype="0" conaffinity="0"/>
      <geom type="box" pos="0.025 0 0.09" size="0.005 0.01 0.025" rgba="0.85 0.85 0.9 1" contype="0" conaffinity="0"/>
      <geom type="box" pos="-0.025 0 0.09" size="0.005 0.01 0.025" rgba="0.85 0.85 0.9 1" contype="0" conaffinity="0"/>
      <site name="tcp" pos="0 0 0.10"/>
      <camera name="wrist" pos="{pos}" quat="{quat}" fovy="{WRIST_FOVY}"/>
    </body>
  </worldbody>
</mujoco>"""


def trajectory(steps: int, rotate: bool = True, seed: int = 0) -> np.ndarray:
    """(steps,4,4) T_base_tcp: a smooth path 0.25-0.35 m above the table pointing down, with tilts of up
    to about 20 degrees and yaw of about 40 degrees (``rotate=False``: pure translation, a degenerate
    trajectory for hand-eye calibration)."""
    rng = np.random.default_rng(seed)
    u = np.linspace(0.0, 1.0, steps)
    ph = rng.uniform(0, 2 * np.pi, 6)
    pos = np.stack(
        [
            0.13 * np.sin(2 * np.pi * u + ph[0]),
            0.10 * np.sin(2 * np.pi * 1.5 * u + ph[1]) - 0.02,
            0.30 + 0.05 * np.sin(2 * np.pi * u + ph[2]),
        ],
        axis=1,
    )
    down = Rotation.from_euler("x", 180.0, degrees=True)  # tcp z pointing at the table
    if rotate:
        tilt = np.stack(
            [
                18 * np.sin(2 * np.pi * u + ph[3]),
                18 * np.sin(2 * np.pi * 1.3 * u + ph[4]),
                40 * np.sin(2 * np.pi * 0.8 * u + ph[5]),
            ],
            axis=1,
        )
    else:
        tilt = np.zeros((steps, 3))
    R = (Rotation.from_euler("xyz", tilt, degrees=True) * down).as_matrix()
    return geometry.make_pose(R, pos)


@dataclass
class Scene:
    """The compiled model, a renderer and the true wrist mount (T_tcp_cam)."""

    model: object
    data: object
    renderer: object
    width: int
    height: int

    def close(self) -> None:
        self.renderer.close()


def make_scene(width: int = 320, height: int = 240, seed: int = 0) -> Scene:
    import cv2
    import mujoco

    tex_dir = tempfile.mkdtemp(prefix="e2data-scene-")
    for i in range(6):
        cv2.imwrite(f"{tex_dir}/tex{i}.png", texture(seed * 10 + i)[:, :, ::-1])
    model = mujoco.MjModel.from_xml_string(scene_xml(tex_dir, width, height))
    data = mujoco.MjData(model)
    return Scene(model, data, mujoco.Renderer(model, height=height, width=width), width, height)


def record(scene: Scene, poses: np.ndarray, fixed_frames: bool = True) -> tuple[Episode, dict[str, np.ndarray]]:
    """Drive the hand along ``poses`` (T_base_tcp), render every camera; returns the Episode (all cameras
    calibrated with their true poses) and the true poses ``{camera: (T,4,4) T_base_cam}``."""
    import mujoco

    m, d = scene.model, scene.data
    tcp_in_hand = np.array([0.0, 0.0, 0.10])
    names = ["wrist"] + list(FIXED_CAMERAS)
    ids = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, n) for n in names}
    frames = {n: [] for n in names}
    cam_poses = {n: [] for n in names}
    ee = []
    for T in poses:
        R = T[:3, :3]
        d.mocap_pos[0] = T[:3, 3] - R @ tcp_in_hand
        d.mocap_quat[0] = Rotation.from_matrix(R).as_quat(scalar_first=True)
        mujoco.mj_forward(m, d)
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        ee.append(geometry.make_pose(d.site_xmat[sid].reshape(3, 3).copy(), d.site_xpos[sid].copy()))
        for n, i in ids.items():
            scene.renderer.update_scene(d, camera=i)
            frames[n].append(scene.renderer.render().copy())
            cam_poses[n].append(geometry.mujoco_cam_to_opencv(d.cam_xpos[i].copy(), d.cam_xmat[i].copy()))
    W, H = scene.width, scene.height
    cams = {
        n: Camera(
            K=geometry.K_from_fovy(float(m.cam_fovy[i]), W, H),
            T_base_cam=np.stack(cam_poses[n]),
            rgb=np.stack(frames[n]),
            wrist=(n == "wrist"),
            calibration={"K": "cam_fovy", "pose": "simulator"},
        )
        for n, i in ids.items()
    }
    steps = len(poses)
    ep = Episode(
        source="synthetic",
        source_id="scene",
        ee_pose=np.stack(ee),
        gripper=np.ones(steps),
        timestamps=np.arange(steps) * 0.1,
        cameras=cams,
        language=["move over the table"],
        task="scene",
        robot="mocap-hand",
    )
    return ep, {n: np.stack(p) for n, p in cam_poses.items()}


def metaworld_rotating(
    steps: int = 30, size: int = 240, seed: int = 0, task: str = "reach-v3"
) -> tuple[Episode, np.ndarray]:
    """An episode in a real Meta-world scene whose hand rotates, seen by a rigid wrist camera.

    Meta-world's scripted experts never rotate the hand and its ``gripperPOV`` camera keeps a fixed
    orientation in the world (MuJoCo camera mode 'track'), so converted Meta-world stores cannot
    calibrate a wrist mount. Here the same camera is fixed rigidly to the ``hand`` body (mode 'fixed', as
    a real wrist camera is) and the mocap target moves and tilts the hand (+-15 degrees, yaw +-30
    degrees). Returns the episode (camera ``gripperPOV``, wrist, calibrated with its true poses; the end
    effector as in the converter: tcp_center with the hand's orientation) and the true T_ee_cam."""
    import mujoco

    from ..sim.metaworld import MetaworldSim

    sim = MetaworldSim(task, cameras=("gripperPOV",), size=size)
    try:
        sim.reset(0)
        m, d = sim.model, sim.data
        cid = sim.camera_ids["gripperPOV"]
        mujoco.mj_forward(m, d)
        R_hand, p_hand = d.body("hand").xmat.reshape(3, 3).copy(), d.body("hand").xpos.copy()
        R_cam, p_cam = d.cam_xmat[cid].reshape(3, 3).copy(), d.cam_xpos[cid].copy()
        # keep the camera where 'track' mode puts it at reset, but rigidly attached to the hand from now on
        m.cam_mode[cid] = int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)
        m.cam_pos[cid] = R_hand.T @ (p_cam - p_hand)
        m.cam_quat[cid] = Rotation.from_matrix(R_hand.T @ R_cam).as_quat(scalar_first=True)
        p0, R0 = d.mocap_pos[0].copy(), Rotation.from_quat(d.mocap_quat[0].copy(), scalar_first=True)
        rng = np.random.default_rng(seed)
        ph = rng.uniform(0, 2 * np.pi, 6)
        u = np.linspace(0.0, 1.0, steps)
        frames, poses, ee = [], [], []
        for k in range(steps):
            w = 2 * np.pi * u[k]
            d.mocap_pos[0] = p0 + [0.08 * np.sin(w + ph[0]), 0.06 * np.sin(1.5 * w + ph[1]), 0.04 * np.sin(w + ph[2])]
            tilt = [15 * np.sin(w + ph[3]), 15 * np.sin(1.3 * w + ph[4]), 30 * np.sin(0.8 * w + ph[5])]
            d.mocap_quat[0] = (Rotation.from_euler("xyz", tilt, degrees=True) * R0).as_quat(scalar_first=True)
            for _ in range(60):  # let the weld constraint pull the arm to the target
                mujoco.mj_step(m, d)
            mujoco.mj_forward(m, d)
            frames.append(sim.render("gripperPOV"))
            poses.append(sim.camera_pose("gripperPOV"))
            ee.append(sim.ee_pose())
        ee, poses = np.stack(ee), np.stack(poses)
        X = geometry.inv(ee) @ poses
        cam = Camera(
            K=sim.K["gripperPOV"],
            T_base_cam=poses,
            rgb=np.stack(frames),
            wrist=True,
            calibration={"K": "cam_fovy", "pose": "simulator cam_xpos/cam_xmat (camera fixed to the hand)"},
        )
        ep = Episode(
            source="metaworld",
            source_id=f"{task}/rotating-hand",
            ee_pose=ee,
            gripper=np.ones(steps),
            timestamps=np.arange(steps) * sim.dt,
            cameras={"gripperPOV": cam},
            language=["move the hand around"],
            task=task,
            robot="sawyer",
        )
        return ep, X
    finally:
        sim.close()
