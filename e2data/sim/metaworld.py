"""Meta-world 3.x in MuJoCo: one task, its cameras and the observation conventions of the store.

Conventions (from Meta-world 3.x's source: ``SawyerXYZEnv``, ``xyz_base.xml``, ``metaworld.policies``),
converted here once:
* MuJoCo cameras look along -z with y up: ``T_base_cam`` = ``[cam_xmat | cam_xpos] @ diag(1,-1,-1,1)``
  (OpenCV axes), read at every observation (tracking cameras move with the hand).
* K from ``cam_fovy`` (vertical, degrees) at the render size; images come from ``mujoco.Renderer``,
  row 0 = top, which agrees with that K and pose.
* Upright views (``upright=True``, the default): the MJCF orientation of ``corner``, ``corner2``,
  ``corner3`` and ``corner4`` renders them upside down (their image "down" axis points to world +z: 0.96,
  0.87, 0.53, 0.87; ``geometry.upside_down``). Such a camera is rotated 180 degrees about its optical axis:
  image ``[::-1, ::-1]``, ``geometry.K_rotate_180``, ``T_base_cam`` times diag(-1,-1,1,1)
  (``geometry.rotate_image_180``): a rotation, never a mirror, so K and pose still project every point
  where the image shows it. ``turned`` names those cameras; ``upright=False`` keeps MuJoCo's raw view.
* Robot masks (``robot_mask=True``, ``e2data.sim.masks``, ``METAWORLD_BODIES``): a segmentation
  ``mujoco.Renderer`` of the same size, scene options and camera as the RGB one, same rows (top first), and
  the same turn of a ``turned`` camera (``orient``), so mask and frame agree pixel for pixel.
* End-effector ``T_base_ee``: position ``tcp_center`` (between the fingertips, metres), rotation of the
  ``hand`` body. The base frame is the MuJoCo world.
* Gripper openness measured = obs[3] (finger distance / 0.1) clipped to [0, 1] (0 closed, 1 open).
* Actions (4,) in [-1, 1]: xyz = mocap displacement / ``action_scale`` (0.01 m), a[3] = grip effort
  (+1 close, -1 open). The hand orientation is fixed by the mocap weld. The store records the commanded
  openness ``(1 - a[3]) / 2`` (``openness_from_effort``); a policy's openness is executed as
  ``a[3] = 1 - 2 * openness`` (``effort_from_openness``, its inverse) by ``action_towards``.
* Episode ``idx`` of a simulator with seed ``s`` uses task variation ``idx % 50`` of ``MT1(task, seed=s)``
  and ``reset(seed=s * 100003 + idx)``: the same idx always gives the same initial state.
* Drawn views (``randomize_cameras``, off by default; off, nothing below runs and the simulator is the one
  above, bit for bit): at every ``reset(idx)`` each fixed camera (not in ``TRACKING_CAMERAS``) is moved to a
  pose drawn around its MJCF pose by the ranges of ``sim.robosuite_env.CameraRandomization`` (yaw and pitch
  about the point where its nominal optical axis meets the table plane z = ``TABLE_Z``, distance, look-at
  shift, roll), from ``default_rng([seed, idx, CAMERA_STREAM])``, so the same idx always draws the same view.
  The drawn pose is written to ``model.cam_pos``/``cam_quat`` (every Meta-world camera hangs on the world
  body) and the stored ``T_base_cam`` is read back from ``cam_xpos``/``cam_xmat`` as for any camera. A
  ``turned`` camera's draw is written upside down (``rotate_image_180`` of the drawn upright view), so the
  turn of its images stays what it is at the nominal pose and every view is stored upright.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import numpy as np

from .. import geometry
from ..errors import E2DataError
from .masks import METAWORLD_BODIES, MaskRenderer

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

DEFAULT_CAMERAS = ("corner", "corner2", "gripperPOV")
TRACKING_CAMERAS = {"gripperPOV", "behindGripper"}  # attached to the hand: wrist cameras
TABLE_Z = 0.0  # m, world frame: the table top of Meta-world's scene (``tablebody`` top surface)
CAMERA_STREAM = 7  # the third word of a drawn view's seed (``default_rng([seed, idx, CAMERA_STREAM])``)

INSTRUCTIONS = {
    "assembly-v3": "put the ring on the peg",
    "basketball-v3": "put the ball into the basket",
    "bin-picking-v3": "move the block from one bin to the other",
    "box-close-v3": "put the lid on the box",
    "button-press-topdown-v3": "press the button from the top",
    "button-press-topdown-wall-v3": "press the button from the top behind the wall",
    "button-press-v3": "press the button",
    "button-press-wall-v3": "press the button behind the wall",
    "coffee-button-v3": "press the button on the coffee machine",
    "coffee-pull-v3": "pull the mug away from the coffee machine",
    "coffee-push-v3": "push the mug under the coffee machine",
    "dial-turn-v3": "turn the dial",
    "disassemble-v3": "take the ring off the peg",
    "door-close-v3": "close the door",
    "door-lock-v3": "lock the door",
    "door-open-v3": "open the door",
    "door-unlock-v3": "unlock the door",
    "drawer-close-v3": "close the drawer",
    "drawer-open-v3": "open the drawer",
    "faucet-close-v3": "turn the faucet off",
    "faucet-open-v3": "turn the faucet on",
    "hammer-v3": "hammer the nail into the wall",
    "hand-insert-v3": "move the block into the hole",
    "handle-press-side-v3": "press the handle down from the side",
    "handle-press-v3": "press the handle down",
    "handle-pull-side-v3": "pull the handle up from the side",
    "handle-pull-v3": "pull the handle up",
    "lever-pull-v3": "pull the lever up",
    "peg-insert-side-v3": "insert the peg into the hole from the side",
    "peg-unplug-side-v3": "unplug the peg from the side",
    "pick-out-of-hole-v3": "pick the block out of the hole",
    "pick-place-v3": "pick up the block and place it at the goal",
    "pick-place-wall-v3": "pick up the block and place it behind the wall",
    "plate-slide-back-side-v3": "slide the plate back into the cabinet from the side",
    "plate-slide-back-v3": "slide the plate back into the cabinet",
    "plate-slide-side-v3": "slide the plate into the cabinet from the side",
    "plate-slide-v3": "slide the plate into the cabinet",
    "push-back-v3": "push the block back to the goal",
    "push-v3": "push the block to the goal",
    "push-wall-v3": "push the block past the wall to the goal",
    "reach-v3": "reach the goal position",
    "reach-wall-v3": "reach the goal position behind the wall",
    "shelf-place-v3": "place the block on the shelf",
    "soccer-v3": "kick the ball into the goal",
    "stick-pull-v3": "pull the box with the stick",
    "stick-push-v3": "push the box with the stick",
    "sweep-into-v3": "sweep the block into the hole",
    "sweep-v3": "sweep the block off the table",
    "window-close-v3": "close the window",
    "window-open-v3": "open the window",
}


def _quat_to_xmat(quat) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) -> row-major rotation (9,), as ``cam_xmat``."""
    import mujoco

    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat, dtype=np.float64))
    return m


def instruction(task: str) -> str:
    """The natural-language instruction stored with (and given to policies for) a task."""
    return INSTRUCTIONS.get(task, task.removesuffix("-v3").replace("-", " "))


def known_tasks() -> list[str]:
    from metaworld.policies import ENV_POLICY_MAP

    return sorted(ENV_POLICY_MAP)


def check_tasks(tasks) -> None:
    """Raise E2DataError when no task is given, or naming the first unknown task."""
    from metaworld.policies import ENV_POLICY_MAP

    unknown = [t for t in tasks if t not in ENV_POLICY_MAP]
    if not tasks:
        raise E2DataError(
            f"--tasks: expected at least one Meta-world task; known tasks: {', '.join(sorted(ENV_POLICY_MAP))}"
        )
    if unknown:
        raise E2DataError(f"unknown Meta-world task {unknown[0]!r}; known tasks: {', '.join(sorted(ENV_POLICY_MAP))}")


def openness_from_effort(effort: float) -> float:
    """Grip effort a[3] (+1 close, -1 open) -> commanded openness in [0 closed, 1 open]."""
    return float(np.clip((1.0 - float(effort)) / 2.0, 0.0, 1.0))


def effort_from_openness(openness: float) -> float:
    """Openness in [0 closed, 1 open] -> grip effort a[3] in [-1, 1] (the inverse of ``openness_from_effort``)."""
    return float(np.clip(1.0 - 2.0 * float(openness), -1.0, 1.0))


def action_towards(
    target_pose: np.ndarray, openness: float, current_pose: np.ndarray, action_scale: float
) -> np.ndarray:
    """Meta-world action (4,) that moves the EE from ``current_pose`` towards ``target_pose`` (T_base_ee,
    metres): ``(p* - p_now) / action_scale`` clipped to [-1, 1], then the grip effort of ``openness``."""
    xyz = np.clip((target_pose[:3, 3] - current_pose[:3, 3]) / action_scale, -1.0, 1.0)
    return np.concatenate([xyz, [effort_from_openness(openness)]])


@dataclass
class Observation:
    """What the store records at one step. ``rgb`` (H,W,3) uint8 row 0 = top; ``T_base_cam`` (4,4)
    OpenCV axes; ``K`` (3,3) px; ``ee_pose`` T_base_ee (4,4) metres; ``gripper`` openness 0..1;
    ``robot_mask`` (H,W) uint8 labels (``e2data.sim.masks``) per camera when the simulator renders masks."""

    rgb: dict[str, np.ndarray]
    T_base_cam: dict[str, np.ndarray]
    K: dict[str, np.ndarray]
    ee_pose: np.ndarray
    gripper: float
    robot_mask: dict[str, np.ndarray] | None = None


class MetaworldSim:
    """One Meta-world task with a headless renderer for ``cameras`` at ``size`` x ``size`` pixels; with
    ``robot_mask`` a second (segmentation) renderer gives each observation the robot masks; with
    ``randomize_cameras`` (a ``sim.robosuite_env.CameraRandomization``) each episode draws the fixed cameras'
    views (module docstring)."""

    def __init__(
        self,
        task: str,
        cameras=DEFAULT_CAMERAS,
        size: int = 224,
        seed: int = 0,
        upright: bool = True,
        robot_mask: bool = False,
        randomize_cameras=None,
    ):
        import metaworld
        import mujoco

        check_tasks([task])
        self.task, self.cameras, self.size, self.seed = task, list(cameras), int(size), int(seed)
        self.upright = bool(upright)
        self.mt1 = metaworld.MT1(task, seed=self.seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.env = self.mt1.train_classes[task]()
        model = self.env.model
        self.camera_ids: dict[str, int] = {}
        for cam in self.cameras:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
            if cid < 0:
                names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
                self.env.close()
                raise E2DataError(f"unknown Meta-world camera {cam!r}; cameras: {', '.join(names)}")
            self.camera_ids[cam] = cid
        s = self.size
        # A 1024 px shadow map instead of Meta-world's 4096: rendering dominates on a CPU renderer (Mesa
        # llvmpipe), and at the sizes a policy uses the images are the same to a fraction of a grey level.
        model.vis.quality.shadowsize = min(int(model.vis.quality.shadowsize), 1024)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, s)
        model.vis.global_.offheight = max(model.vis.global_.offheight, s)
        self.renderer = mujoco.Renderer(model, height=s, width=s)
        self.mask_renderer = MaskRenderer(model, METAWORLD_BODIES, s, s) if robot_mask else None
        mujoco.mj_forward(model, self.env.data)  # camera poses of the initial state
        # the cameras rendered upside down by their MJCF orientation, turned upright (module docstring)
        self.turned = sorted(c for c in self.camera_ids if self.upright and geometry.upside_down(self._mujoco_pose(c)))
        self.K = {c: geometry.K_from_fovy(float(model.cam_fovy[i]), s, s) for c, i in self.camera_ids.items()}
        for c in self.turned:
            self.K[c] = geometry.K_rotate_180(self.K[c], s, s)
        self.randomize_cameras = randomize_cameras
        self.nominal = {  # the MJCF pose (OpenCV axes, world frame) each drawn view is drawn around
            c: geometry.mujoco_cam_to_opencv(model.cam_pos[i].copy(), _quat_to_xmat(model.cam_quat[i]))
            for c, i in self.camera_ids.items()
            if c not in TRACKING_CAMERAS
        }
        self.camera_draw: dict[str, dict] | None = None  # the views drawn at the last reset

    # ------------------------------------------------------------------ properties
    model = property(lambda self: self.env.model)
    data = property(lambda self: self.env.data)
    dt = property(lambda self: float(self.env.dt))
    action_scale = property(lambda self: float(self.env.action_scale))
    n_variations = property(lambda self: len(self.mt1.train_tasks))

    def episode_seed(self, idx: int) -> int:
        return self.seed * 100003 + int(idx)

    def variation(self, idx: int) -> int:
        return int(idx) % self.n_variations

    # ------------------------------------------------------------------ control
    def reset(self, idx: int) -> np.ndarray:
        """Reset to episode ``idx`` (task variation idx % 50, reset seed from idx); returns the obs (39,)."""
        self.env.set_task(self.mt1.train_tasks[self.variation(idx)])
        obs, _ = self.env.reset(seed=self.episode_seed(idx))
        if self.randomize_cameras is not None:
            self.draw_views(idx)
        return obs

    def draw_views(self, idx: int) -> None:
        """Move every fixed camera to the view episode ``idx`` draws (module docstring); ``camera_draw`` keeps
        the draws (degrees, metres) and each resulting ``T_world_cam`` (OpenCV axes, the upright view)."""
        import mujoco

        from .robosuite_env import look_at

        r, rng = self.randomize_cameras, np.random.default_rng([self.seed, int(idx), CAMERA_STREAM])
        self.camera_draw = {}
        for c in sorted(self.nominal):
            T0 = self.nominal[c]
            if c in self.turned:
                T0 = geometry.rotate_image_180(T0)  # the upright view of the nominal pose
            pos, axis = T0[:3, 3], T0[:3, 2]
            target = pos + axis * (TABLE_Z - pos[2]) / axis[2] if abs(axis[2]) > 1e-6 else pos + axis
            draw = {
                "yaw_deg": rng.uniform(-1, 1) * r.yaw_deg,
                "pitch_deg": rng.uniform(-1, 1) * r.pitch_deg,
                "distance_scale": 1.0 + rng.uniform(-1, 1) * r.distance_frac,
                "target_shift_m": (rng.uniform(-1, 1, 2) * r.target_m).tolist(),
                "roll_deg": rng.uniform(-1, 1) * r.roll_deg,
            }
            offset = pos - target
            elevation = np.arctan2(offset[2], np.hypot(offset[0], offset[1])) + np.deg2rad(draw["pitch_deg"])
            azimuth = np.arctan2(offset[1], offset[0]) + np.deg2rad(draw["yaw_deg"])
            distance = np.linalg.norm(offset) * draw["distance_scale"]
            new_target = target + np.r_[draw["target_shift_m"], 0.0]
            eye = new_target + distance * np.array(
                [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
            )
            T = look_at(eye, new_target, np.deg2rad(draw["roll_deg"]))
            T_mj = geometry.rotate_image_180(T) if c in self.turned else T  # the raw view of a turned camera
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, (T_mj[:3, :3] @ np.diag([1.0, -1.0, -1.0])).reshape(9))  # -> MuJoCo axes
            i = self.camera_ids[c]
            self.model.cam_pos[i], self.model.cam_quat[i] = eye, q
            draw["T_world_cam"] = T.tolist()
            self.camera_draw[c] = draw
        mujoco.mj_forward(self.model, self.data)

    def expert(self):
        """A fresh scripted expert policy for the task (``get_action(obs)``)."""
        from metaworld.policies import ENV_POLICY_MAP

        return ENV_POLICY_MAP[self.task]()

    def step(self, action) -> tuple[np.ndarray, dict]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, _, _, _, info = self.env.step(action)
        return obs, info

    # ------------------------------------------------------------------ observation
    def ee_pose(self) -> np.ndarray:
        """T_base_ee (4,4): rotation of the ``hand`` body, position ``tcp_center`` (metres)."""
        R = self.data.body("hand").xmat.reshape(3, 3).copy()
        return geometry.make_pose(R, np.array(self.env.tcp_center, dtype=np.float64))

    def orient(self, cam: str, img: np.ndarray) -> np.ndarray:
        """A fresh copy of a ``mujoco.Renderer`` image of ``cam`` (rows top first), rotated 180 degrees
        (``[::-1, ::-1]``) when ``cam`` is ``turned``: the one orientation of frames and masks."""
        return np.ascontiguousarray(img[::-1, ::-1]) if cam in self.turned else img.copy()

    def render(self, cam: str) -> np.ndarray:
        """(H,W,3) uint8, row 0 = top; a ``turned`` camera's render rotated 180 degrees."""
        self.renderer.update_scene(self.data, camera=self.camera_ids[cam])
        return self.orient(cam, self.renderer.render())

    def render_mask(self, cam: str) -> np.ndarray:
        """(H,W) uint8 robot labels of ``cam`` at the current state, pixel for pixel with ``render``."""
        if self.mask_renderer is None:
            raise E2DataError("this Meta-world simulator renders no robot masks (robot_mask=False)")
        return self.orient(cam, self.mask_renderer.render(self.data, self.camera_ids[cam]))

    def _mujoco_pose(self, cam: str) -> np.ndarray:
        i = self.camera_ids[cam]
        return geometry.mujoco_cam_to_opencv(self.data.cam_xpos[i].copy(), self.data.cam_xmat[i].copy())

    def camera_pose(self, cam: str) -> np.ndarray:
        """T_base_cam (4,4), OpenCV axes, of the image ``render`` returns."""
        T = self._mujoco_pose(cam)
        return geometry.rotate_image_180(T) if cam in self.turned else T

    def observe(self, obs: np.ndarray) -> Observation:
        rgb, poses = {}, {}
        for c in self.camera_ids:
            rgb[c] = self.render(c)
            poses[c] = self.camera_pose(c)
        masks = None if self.mask_renderer is None else {c: self.render_mask(c) for c in self.camera_ids}
        return Observation(
            rgb=rgb,
            T_base_cam=poses,
            K=dict(self.K),
            ee_pose=self.ee_pose(),
            gripper=float(np.clip(obs[3], 0.0, 1.0)),
            robot_mask=masks,
        )

    def close(self) -> None:
        try:
            if self.mask_renderer is not None:  # first: it leaves no GL context current (MaskRenderer.close)
                self.mask_renderer.close()
            self.renderer.close()
            self.env.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
