"""One robosuite task for one arm, as the generator and the closed-loop evaluator see it.

The model is built after seeding robosuite's global NumPy generator with ``s`` (Lift draws its cube size
then). Episode ``idx`` of a simulator with seed ``s`` seeds it with ``s * 100003 + idx`` before ``reset()``
(robosuite draws object placements and the arm's initial joint noise from it) and draws the camera pose from
``numpy.random.default_rng([s, idx])``: the same idx always gives the same scene and the same camera. With a
``start_offset`` r (metres) the end-effector then starts elsewhere: an offset uniform in [-r, r] per world axis,
drawn from ``default_rng([s, idx, 2])``, is added to the reset pose's position (its orientation kept) and
reached with the OSC controller, the gripper held open, before the episode's first step (a start it cannot
reach is that episode's ``EpisodeError``: reported and skipped).
Observations come from the replay core (``e2data.sim.robosuite``) in the robot base frame; actions are
robosuite's (7,) OSC_POSE delta + gripper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import geometry
from ..errors import E2DataError, EpisodeError
from .robosuite import WRIST_CAMERAS, SceneRecorder, camera_names, hide_camera_observables
from .robosuite_control import OscMap
from .robosuite_env import (
    ROBOTS,
    CameraRandomization,
    fingers_of,
    fresh_grippers,
    instruction,
    make_env,
    randomize_camera,
)

TASKS = ("Lift", "PickPlaceCan")
RANDOMIZED_CAMERA = "agentview"
MAX_START_OFFSET = 0.15  # metres per axis: Lift's EE starts about 0.2 m above the table
DEFAULT_CAMERAS = ("agentview", "robot0_eye_in_hand")


@dataclass
class Observation:
    """What the store records at one step (base frame): ``rgb`` (H,W,3) uint8 row 0 = top, ``T_base_cam``
    (4,4) OpenCV axes, ``K`` (3,3) px, ``ee_pose`` T_base_ee (4,4) metres at the grip site, ``gripper``
    openness 0..1, ``joints`` arm joint positions (rad); ``robot_mask`` (H,W) uint8 labels (``e2data.sim.masks``)
    per camera when the simulator renders masks, else None."""

    rgb: dict[str, np.ndarray]
    T_base_cam: dict[str, np.ndarray]
    K: dict[str, np.ndarray]
    ee_pose: np.ndarray
    gripper: float
    joints: np.ndarray
    robot_mask: dict[str, np.ndarray] | None = None


def check(task: str, robot: str) -> None:
    if task not in TASKS:
        raise E2DataError(f"--task {task!r}: scripted experts exist for {', '.join(TASKS)}")
    if robot not in ROBOTS:
        raise E2DataError(f"--robot {robot!r}: expected one of {', '.join(ROBOTS)}")


class RobosuiteSim:
    """``task`` with ``robot``, rendering ``cameras`` at ``size`` px; ``randomize`` draws the third-person
    camera per episode; ``start_offset`` (metres, 0 = robosuite's own start) moves the EE's start per episode
    (``start_draw``: the world-frame offset drawn); ``robot_mask`` renders each camera's robot mask with its
    frame (``SceneRecorder``)."""

    def __init__(
        self,
        task: str,
        robot: str,
        cameras=DEFAULT_CAMERAS,
        size: int = 128,
        seed: int = 0,
        randomize: CameraRandomization | None = None,
        control_freq: float = 20,
        robot_mask: bool = False,
        start_offset: float = 0.0,
    ):
        check(task, robot)
        if not 0.0 <= start_offset <= MAX_START_OFFSET:
            raise E2DataError(f"--randomize-start {start_offset}: expected 0 to {MAX_START_OFFSET} m")
        self.start_offset = float(start_offset)
        self.task, self.robot, self.seed, self.randomize = task, robot, int(seed), randomize
        np.random.seed(self.seed)  # robosuite draws some model parameters (Lift's cube size) when it builds the model
        self.env = make_env(task, robot, control_freq=control_freq)
        sim = self.env.sim
        names = camera_names(sim)
        missing = [c for c in cameras if c not in names]
        if missing:
            self.env.close()
            raise E2DataError(f"--cameras {missing[0]!r}: unknown camera; this scene has {', '.join(names)}")
        hide_camera_observables(self.env, cameras)
        self.recorder = SceneRecorder(self.env, cameras, size, fingers=fingers_of(self.env), robot_mask=robot_mask)
        i = sim.model.camera_name2id(RANDOMIZED_CAMERA) if RANDOMIZED_CAMERA in names else None
        self.nominal = None if i is None else (sim.model.cam_pos[i].copy(), sim.model.cam_quat[i].copy())
        self.table_z = float(getattr(self.env, "table_offset", np.array([0, 0, 0.8]))[2])
        controller = self.env.robots[0].controller
        self.osc = OscMap.from_limits(
            controller.input_max, controller.input_min, controller.output_max, controller.output_min
        )
        self.controller = type(controller).__name__
        self.camera_draw: dict | None = None
        self.start_draw: np.ndarray | None = None

    cameras = property(lambda self: self.recorder.cameras)
    size = property(lambda self: self.recorder.size)
    dt = property(lambda self: float(self.env.control_timestep))
    language = property(lambda self: instruction(self.task))

    def episode_seed(self, idx: int) -> int:
        return self.seed * 100003 + int(idx)

    def reset(self, idx: int) -> None:
        np.random.seed(self.episode_seed(idx) % 2**32)
        self.env.reset()
        fresh_grippers(self.env)
        self.camera_draw = None
        if self.randomize is not None and self.nominal is not None:
            rng = np.random.default_rng([self.seed, int(idx)])
            self.camera_draw = randomize_camera(
                self.env.sim, RANDOMIZED_CAMERA, self.nominal, rng, self.randomize, self.table_z
            )
        self.recorder.sync()
        self.T_base_world = geometry.inv(self.recorder.T_world_base())
        self.start_draw = None
        if self.start_offset > 0:
            rng = np.random.default_rng([self.seed, int(idx), 2])
            self.start_draw = rng.uniform(-self.start_offset, self.start_offset, 3)
            target = self.ee_world().copy()
            target[:3, 3] += self.start_draw
            dp, dr = self.move_to(target)
            if dp > 0.01 or dr > 3.0:  # this episode is reported and skipped, the run goes on
                raise EpisodeError(
                    f"{self.task}/{self.robot}/{int(idx):05d}",
                    "start_offset",
                    f"a reachable EE start; {np.round(self.start_draw, 3).tolist()} m from the reset pose is "
                    f"{dp * 1000:.0f} mm / {dr:.1f} deg off after the OSC settle (a smaller --randomize-start "
                    "draws fewer such starts)",
                )
            fresh_grippers(self.env)
            self.recorder.sync()

    def move_to(self, T_world_target: np.ndarray, max_steps: int = 60) -> tuple[float, float]:
        """Drive the EE (grip site) to ``T_world_target`` (4,4) with OSC steps, the gripper open, until within
        3 mm and 2 deg or after ``max_steps``; returns the remaining position (m) and rotation (deg) error."""
        from scipy.spatial.transform import Rotation

        def error() -> tuple[float, float]:
            T = self.ee_world()
            dr = Rotation.from_matrix(T_world_target[:3, :3] @ T[:3, :3].T).magnitude()
            return float(np.linalg.norm(T_world_target[:3, 3] - T[:3, 3])), float(np.rad2deg(dr))

        for _ in range(max_steps):
            dp, dr = error()
            if dp < 0.003 and dr < 2.0:
                break
            self.step(np.r_[self.osc.action_towards(self.ee_world(), T_world_target), -1.0])
        return error()

    def expert(self, idx: int):
        from .robosuite_experts import EXPERTS

        return EXPERTS[self.task](self.env, self.osc, np.random.default_rng([self.seed, int(idx), 1]))

    def step(self, action: np.ndarray) -> None:
        self.env.step(np.asarray(action, dtype=np.float64))

    def success(self) -> bool:
        return bool(self.env._check_success())

    def ee_world(self) -> np.ndarray:
        self.recorder.sync()
        return self.recorder.ee_world()

    def observe(self) -> Observation:
        snap = self.recorder.snapshot()
        base = self.T_base_world
        return Observation(
            rgb=snap["rgb"],
            T_base_cam={c: base @ T for c, T in snap["T_world_cam"].items()},
            K={c: self.recorder.K(c) for c in self.cameras},
            ee_pose=base @ snap["ee_world"],
            gripper=snap["gripper"],
            joints=snap["joints"],
            robot_mask=snap.get("mask"),
        )

    def ee_pose(self) -> np.ndarray:
        return self.T_base_world @ self.ee_world()

    def wrist(self) -> set[str]:
        return WRIST_CAMERAS & set(self.cameras)

    def close(self) -> None:
        try:
            self.env.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
