"""The robosuite replay core: read one instant of a robosuite scene the way the store records it.

Shared by the LIBERO source (LIBERO scenes are robosuite 1.4 environments) and the robosuite source
(replayed demonstration files and generated episodes), so both record cameras, poses, the end-effector
and the gripper identically. robosuite and MuJoCo are imported lazily. Conventions translated here, once
(facts from robosuite 1.4's ``utils/camera_utils.py``, ``utils/binding_utils.py`` and MuJoCo's docs):

* One instant per step: after each control step (or each state set from a file) the cameras are rendered
  and every pose is read from the same ``sim.data``, positions recomputed for the current ``qpos``.
  robosuite's own observables are sampled a couple of substeps before the end of a step and are not used.
* Frames: every pose is in the robot base frame (body ``robot0_base``): ``T_base_x = T_world_base^-1 T_world_x``.
* Images: robosuite renders OpenGL-style, bottom row first; ``img[::-1]`` (a vertical flip, not a 180 degree
  rotation, which would mirror the view) gives row 0 = top, matching K and the OpenCV pose.
* K from the camera's ``fovy`` at the render size (``geometry.K_from_fovy``): f = (H/2)/tan(fovy/2), principal
  point at the image centre in OpenCV's pixel-centre convention, ((W-1)/2, (H-1)/2); robosuite's
  ``get_camera_intrinsic_matrix`` writes W/2, the same centre with pixel edges at integers.
* Camera pose: ``cam_xpos``/``cam_xmat`` right-multiplied by diag(1,-1,-1) (robosuite's
  ``get_camera_extrinsic_matrix``): camera -> world, OpenCV axes; read every step (wrist cameras move).
* End-effector: site ``gripper0_grip_site`` (position and orientation), every robosuite gripper's grip point.
* Gripper openness from the finger joints (``robosuite_control.finger_openness``), 0 closed, 1 open.
* Robot masks (``robot_mask=True``, ``e2data.sim.masks``): MuJoCo's segmentation pass in the frame's render
  context (robosuite's ``MjRenderContext``: its scene, camera and options, which hide collision geoms, group
  0), its hidden sites (negative alpha) dropped, read back with ``mjr_readPixels`` like the frame and flipped
  by the same ``upright``. robosuite 1.4's own ``render(segmentation=True)`` draws the hidden sites and
  overflows uint8 under NumPy 2; a second ``mujoco.Renderer`` is not used either: robosuite renders without
  making its GL context current, so another context would take its frames.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .. import geometry
from ..episode import Camera
from ..errors import E2DataError
from .masks import ARM, GRIPPER, RobotBodies, label_lookup, render_segment, robosuite_bodies
from .robosuite_control import finger_openness, panda_finger_ends

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

GRIP_SITE = "gripper0_grip_site"
BASE_BODY = "robot0_base"
HAND_BODY = "robot0_right_hand"
PANDA_FINGER_JOINTS = ("gripper0_finger_joint1", "gripper0_finger_joint2")
WRIST_CAMERAS = {"robot0_eye_in_hand"}


@dataclass(frozen=True)
class FingerJoints:
    """Which joints measure the gripper and where each is open and closed (radians or metres)."""

    names: tuple[str, ...]
    open_q: np.ndarray
    closed_q: np.ndarray

    @classmethod
    def panda(cls, model) -> FingerJoints:
        """The Panda gripper's two fingers, their ends read from the model's joint ranges."""
        ranges = tuple(tuple(float(x) for x in model.jnt_range[model.joint_name2id(j)]) for j in PANDA_FINGER_JOINTS)
        open_q, closed_q = panda_finger_ends(ranges)
        return cls(PANDA_FINGER_JOINTS, open_q, closed_q)


def hide_camera_observables(env, cameras) -> None:
    """Stop robosuite rendering ``<cam>_image`` observables itself (the recorder renders every step)."""
    for c in cameras:
        name = f"{c}_image"
        if name in env._observables:
            env.modify_observable(name, "enabled", False)


def upright(img: np.ndarray) -> np.ndarray:
    """A robosuite render (bottom row first) with row 0 = top: the vertical flip of frames and masks alike."""
    return np.ascontiguousarray(img[::-1])


def robot_lookup(model, bodies: RobotBodies):
    """``masks.label_lookup`` of ``model`` (robosuite's wrapper or a ``mujoco.MjModel``) by ``bodies``;
    E2DataError (one line) when no geom of the model belongs to an arm or gripper body: such a model has no
    robot to mask (its bodies are not named the way ``bodies`` expects, e.g. a robosuite 0.x model)."""
    lookup = label_lookup(model, bodies)
    if not np.isin(lookup.geom, (ARM, GRIPPER)).any():
        rules = ", ".join(f"{p}*" for p, _ in bodies.prefixes) or ", ".join(n for n, _ in bodies.names)
        raise E2DataError(f"robot mask: no geom of the model belongs to a robot body (bodies named {rules})")
    return lookup


def camera_names(sim) -> list[str]:
    return [sim.model.camera_id2name(i) for i in range(sim.model.ncam)]


def set_state(sim, state: np.ndarray) -> None:
    """Set a flattened MuJoCo state (time, qpos, qvel) and recompute everything derived from it."""
    sim.set_state_from_flattened(np.asarray(state, dtype=np.float64))
    sim.forward()


def state_error(sim, state: np.ndarray) -> tuple[float, float]:
    """Max |qpos - recorded qpos| and max |qvel - recorded qvel| against a flattened recorded state."""
    nq = sim.model.nq
    now = sim.get_state().flatten()
    state = np.asarray(state, dtype=np.float64)
    return float(np.abs(now[1 : 1 + nq] - state[1 : 1 + nq]).max()), float(
        np.abs(now[1 + nq :] - state[1 + nq :]).max()
    )


@dataclass
class Recording:
    """What the recorder collected, one entry per recorded instant, in the MuJoCo world frame; ``masks``
    per camera (size, size) uint8 robot labels when the recorder renders them, else empty."""

    frames: dict[str, list] = field(default_factory=dict)
    T_world_cam: dict[str, list] = field(default_factory=dict)
    ee_world: list = field(default_factory=list)
    gripper: list = field(default_factory=list)
    joints: list = field(default_factory=list)
    masks: dict[str, list] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ee_world)


class SceneRecorder:
    """Reads a robosuite env's scene at the current instant: cameras rendered upright at ``size`` px, their
    OpenCV poses, the grip-site pose, finger openness and arm joints, and with ``robot_mask`` each camera's
    robot mask (``e2data.sim.masks`` labels) of the same instant, its robot bodies named by ``bodies``
    (default: the prefixes of the env's robots, ``masks.robosuite_bodies``). Build it after the env's (hard)
    reset: it keeps ids of the current model. Without ``robot_mask`` nothing of the masks is built or
    rendered."""

    def __init__(
        self,
        env,
        cameras,
        size: int,
        fingers: FingerJoints | None = None,
        robot: int = 0,
        robot_mask: bool = False,
        bodies: RobotBodies | None = None,
    ):
        self.env, self.sim = env, env.sim
        model = self.sim.model
        self.cameras, self.size = list(cameras), int(size)
        self.site = model.site_name2id(GRIP_SITE)
        self.base = model.body_name2id(BASE_BODY)
        self.cam_ids = {c: model.camera_name2id(c) for c in self.cameras}
        self.fingers = fingers or FingerJoints.panda(model)
        self.finger_adr = [int(model.jnt_qposadr[model.joint_name2id(j)]) for j in self.fingers.names]
        self.arm = list(env.robots[robot]._ref_joint_pos_indexes)
        self.robot_mask = bool(robot_mask)
        self.bodies = bodies if bodies is not None else robosuite_bodies(len(env.robots)) if robot_mask else None
        self.lookup = None  # the labels of this model's geoms and sites, built by the first render_mask
        self.restart()

    def sync(self) -> None:
        """Poses of the current qpos (``mj_step`` leaves xpos one integration behind). Position stages only: a
        full ``mj_forward`` would also touch the solver's warm start and change a replay in the last bits."""
        import mujoco

        model, data = self.sim.model._model, self.sim.data._data
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_camlight(model, data)

    def T_world_base(self) -> np.ndarray:
        data = self.sim.data
        return geometry.make_pose(data.body_xmat[self.base].reshape(3, 3).copy(), data.body_xpos[self.base].copy())

    def ee_world(self) -> np.ndarray:
        """T_world_ee (4,4) of the grip site at the last sync."""
        data = self.sim.data
        return geometry.make_pose(data.site_xmat[self.site].reshape(3, 3).copy(), data.site_xpos[self.site].copy())

    def openness(self) -> float:
        q = np.array([self.sim.data.qpos[a] for a in self.finger_adr])
        return float(finger_openness(q, self.fingers.open_q, self.fingers.closed_q))

    def render(self, cam: str) -> np.ndarray:
        """(size, size, 3) uint8, row 0 = top."""
        return upright(self.sim.render(camera_name=cam, height=self.size, width=self.size))

    def render_mask(self, cam: str) -> np.ndarray:
        """(size, size) uint8 robot labels of ``cam``, row 0 = top, pixel for pixel with ``render``: the
        segmentation pass of the frame's render context (module docstring)."""
        import mujoco

        if self.lookup is None:
            self.lookup = robot_lookup(self.sim.model, self.bodies)
        context, s = self.sim._render_context_offscreen, self.size
        if s > context.con.offWidth or s > context.con.offHeight:  # as robosuite's render grows its buffer
            model_vis = self.sim.model.vis.global_
            context.update_offscreen_size(max(s, model_vis.offwidth), max(s, model_vis.offheight))
        context.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        context.cam.fixedcamid = self.cam_ids[cam]
        mujoco.mjv_updateScene(
            self.sim.model._model,
            self.sim.data._data,
            context.vopt,
            context.pert,
            context.cam,
            mujoco.mjtCatBit.mjCAT_ALL,
            context.scn,
        )
        return upright(render_segment(context.scn, context.con, s, s, self.lookup))

    def T_world_cam(self, cam: str) -> np.ndarray:
        i, data = self.cam_ids[cam], self.sim.data
        return geometry.mujoco_cam_to_opencv(data.cam_xpos[i].copy(), data.cam_xmat[i].copy())

    def snapshot(self) -> dict:
        """Sync and read the current instant (world frame): rgb, T_world_cam per camera, ee_world, gripper,
        joints, and with ``robot_mask`` the masks per camera ("mask")."""
        self.sync()
        snap = {
            "rgb": {c: self.render(c) for c in self.cameras},
            "T_world_cam": {c: self.T_world_cam(c) for c in self.cameras},
            "ee_world": self.ee_world(),
            "gripper": self.openness(),
            "joints": np.array(self.sim.data.qpos[self.arm], dtype=np.float64),
        }
        if self.robot_mask:
            snap["mask"] = {c: self.render_mask(c) for c in self.cameras}
        return snap

    def record(self) -> None:
        """Append the current instant to ``recording``."""
        snap, rec = self.snapshot(), self.recording
        for c in self.cameras:
            rec.frames[c].append(snap["rgb"][c])
            rec.T_world_cam[c].append(snap["T_world_cam"][c])
            if self.robot_mask:
                rec.masks[c].append(snap["mask"][c])
        rec.ee_world.append(snap["ee_world"])
        rec.gripper.append(snap["gripper"])
        rec.joints.append(snap["joints"])

    def restart(self) -> None:
        """Start a new, empty recording."""
        self.recording = Recording(
            frames={c: [] for c in self.cameras},
            T_world_cam={c: [] for c in self.cameras},
            masks={c: [] for c in self.cameras} if self.robot_mask else {},
        )

    def fovy(self, cam: str) -> float:
        return float(self.sim.model.cam_fovy[self.cam_ids[cam]])

    def K(self, cam: str) -> np.ndarray:
        return geometry.K_from_fovy(self.fovy(cam), self.size, self.size)

    def episode_masks(self) -> dict[str, np.ndarray]:
        """The recorded robot masks per camera, (T, size, size) uint8; empty without ``robot_mask``."""
        return {c: np.stack(m) for c, m in self.recording.masks.items()}

    def episode_cameras(self, T_base_world: np.ndarray, wrist=WRIST_CAMERAS) -> dict[str, Camera]:
        """The recorded cameras as store cameras in the base frame; with ``robot_mask`` each holds its masks
        (``Camera.robot_mask``, (T, size, size), one per recorded frame)."""
        rec, size = self.recording, self.size
        masks = self.episode_masks() if self.robot_mask else {}
        return {
            c: Camera(
                K=self.K(c),
                T_base_cam=T_base_world @ np.stack(rec.T_world_cam[c]),
                rgb=np.stack(rec.frames[c]),
                robot_mask=masks.get(c),
                wrist=c in wrist,
                calibration={
                    "K": f"cam_fovy {self.fovy(c):g} deg at {size}x{size}",
                    "pose": "simulator cam_xpos/cam_xmat, OpenCV axes, every step",
                    "image": "robosuite render flipped vertically (img[::-1])",
                },
            )
            for c in self.cameras
        }
