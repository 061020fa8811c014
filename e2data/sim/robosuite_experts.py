"""Scripted experts for robosuite tasks, for any arm: waypoints in the world frame followed with OSC_POSE
delta actions.

The expert reads the object poses from the simulator (ground truth), keeps the end-effector orientation it
had at reset (every robosuite arm starts with its gripper pointing down) turned about the world z axis to
square up with a box, and moves at most ``max_step`` metres and ``max_turn`` radians per control step.
Phases advance when the grip site is within ``tolerance`` of the waypoint (or after ``phase_timeout`` steps:
an arm that cannot quite reach a waypoint carries on from where it got). Actions are (7,): the OSC_POSE
delta (robosuite's action scale, ``robosuite_control.OscMap``) and the gripper command (-1 open, +1 close).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .. import geometry
from .robosuite_control import OscMap

OPEN, CLOSE = -1.0, 1.0


class WaypointExpert:
    """Base class: ``phases()`` lists (name, target position or None to hold, gripper, steps or None = until
    reached); ``act(T_world_ee)`` returns the next action."""

    max_step, max_turn, tolerance, phase_timeout = 0.05, 0.15, 0.008, 80

    def __init__(self, env, osc: OscMap, rng: np.random.Generator):
        self.env, self.osc, self.rng = env, osc, rng
        self.R0 = None
        self.phase, self.count = 0, 0
        self.hold = None

    # ------------------------------------------------------------------ helpers
    def body_pos(self, body_id: int) -> np.ndarray:
        return np.array(self.env.sim.data.body_xpos[body_id], dtype=np.float64)

    def grasp_rotation(self, T_world_ee: np.ndarray, yaw: float | None) -> np.ndarray:
        if self.R0 is None:
            self.R0 = T_world_ee[:3, :3].copy()
        if yaw is None:
            return self.R0
        # turn about world z by the box yaw relative to the gripper's, folded into [-45, 45] degrees
        ee_yaw = np.arctan2(self.R0[1, 0], self.R0[0, 0])
        turn = (yaw - ee_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
        return Rotation.from_rotvec([0.0, 0.0, turn]).as_matrix() @ self.R0

    def phases(self) -> list:
        raise NotImplementedError

    def grasp_yaw(self) -> float | None:
        return None

    @property
    def done(self) -> bool:
        return self.phase >= len(self.phases())

    def act(self, T_world_ee: np.ndarray) -> np.ndarray:
        phases = self.phases()
        p = T_world_ee[:3, 3]
        R_goal = self.grasp_rotation(T_world_ee, self.grasp_yaw())
        if self.phase >= len(phases):
            name, target, grip, steps = "hold", None, phases[-1][2], None
        else:
            name, target, grip, steps = phases[self.phase]
        if target is None:
            if self.hold is None:
                self.hold = p.copy()
            target = self.hold
        else:
            self.hold = None
        error = target - p
        move = error * min(1.0, self.max_step / max(np.linalg.norm(error), 1e-9))
        turn = Rotation.from_matrix(R_goal @ T_world_ee[:3, :3].T).as_rotvec()
        turn = turn * min(1.0, self.max_turn / max(np.linalg.norm(turn), 1e-9))
        goal = geometry.make_pose(Rotation.from_rotvec(turn).as_matrix() @ T_world_ee[:3, :3], p + move)
        action = np.r_[self.osc.action_towards(T_world_ee, goal), grip]
        self.count += 1
        reached = (
            (np.linalg.norm(error) < self.tolerance or self.count >= self.phase_timeout)
            if steps is None
            else self.count >= steps
        )
        if self.phase < len(phases) and reached:
            self.phase, self.count = self.phase + 1, 0
        return action


class LiftExpert(WaypointExpert):
    """Lift: above the cube, down to its centre, close, lift 20 cm."""

    def __init__(self, env, osc, rng):
        super().__init__(env, osc, rng)
        self.above = 0.08 + rng.uniform(0, 0.04)
        self.grasp = None

    def cube(self) -> np.ndarray:
        return self.body_pos(self.env.cube_body_id)

    def grasp_yaw(self) -> float:
        q = self.env.sim.data.body_xquat[self.env.cube_body_id]  # wxyz
        R = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        return float(np.arctan2(R[1, 0], R[0, 0]))

    def phases(self) -> list:
        cube = self.cube()
        if self.phase <= 1:
            self.grasp = cube + np.array([0.0, 0.0, -0.003])
        return [
            ("above", cube + [0, 0, self.above], OPEN, None),
            ("down", self.grasp, OPEN, None),
            ("close", None, CLOSE, 12),
            ("lift", self.grasp + [0, 0, 0.2], CLOSE, None),
        ]


class PickPlaceExpert(WaypointExpert):
    """PickPlace (one object): above it, down, close, up to carrying height, over its bin, down, open, back up
    (robosuite counts an object as placed only once the gripper is more than about 4 cm away)."""

    carry_z = 1.0

    def __init__(self, env, osc, rng):
        super().__init__(env, osc, rng)
        self.name = env.obj_to_use
        self.body_id = env.obj_body_id[self.name]
        self.bin = np.array(env.target_bin_placements[env.object_to_id[self.name.lower()]], dtype=np.float64)
        self.bin[:2] += rng.uniform(-0.02, 0.02, 2)
        self.grasp = None

    def phases(self) -> list:
        obj = self.body_pos(self.body_id)
        if self.phase <= 1:
            self.grasp = obj + np.array([0.0, 0.0, 0.01])
        over_bin = np.array([self.bin[0], self.bin[1], self.carry_z])
        return [
            ("above", obj + [0, 0, 0.12], OPEN, None),
            ("down", self.grasp, OPEN, None),
            ("close", None, CLOSE, 12),
            ("up", np.array([self.grasp[0], self.grasp[1], self.carry_z]), CLOSE, None),
            ("over bin", over_bin, CLOSE, None),
            ("lower", over_bin - [0, 0, 0.08], CLOSE, None),
            ("open", None, OPEN, 8),
            ("retreat", over_bin + [0, 0, 0.02], OPEN, None),
        ]


EXPERTS = {"Lift": LiftExpert, "PickPlaceCan": PickPlaceExpert}
