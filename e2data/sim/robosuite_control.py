"""robosuite's action and gripper conventions as pure numpy (no robosuite or MuJoCo import).

Shared by the LIBERO and robosuite sources (LIBERO is robosuite 1.4 underneath), by LIBERO's direct mode
(which has no simulator) and by closed-loop evaluation. Facts from robosuite 1.4's source
(``robosuite/controllers/base_controller.py`` ``Controller.scale_action``, ``osc.py``, the gripper models):

* OSC_POSE delta actions: ``a[:6]`` is clipped to ``[input_min, input_max]`` and mapped linearly,
  ``out = (a - input_mid) * |output_max - output_min| / |input_max - input_min| + output_mid``
  (defaults: input [-1, 1], output 0.05 m and 0.5 rad). The goal is ``p* = p + out[:3]`` and
  ``R* = Exp(out[3:6]) R``: a rotation vector applied on the left, in the world (base-axes) frame.
* Gripper command ``a[-1]`` in [-1 open, +1 close] -> commanded openness ``(1 - a) / 2`` in
  [0 closed, 1 open].
* Measured openness from the finger joints: each joint has a closed and an open end (for the Panda
  gripper ``finger_joint1`` opens towards +0.04 m, ``finger_joint2`` towards -0.04 m); openness =
  sum_j s_j (q_j - closed_j) / sum_j |open_j - closed_j| with s_j = sign(open_j - closed_j), clipped
  to [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .. import geometry

DEFAULT_SCALE = np.array([0.05, 0.05, 0.05, 0.5, 0.5, 0.5])
# Panda gripper (robosuite 1.4 panda_gripper.xml): joint ranges (0, 0.04) and (-0.04, 0).
PANDA_FINGER_RANGES = ((0.0, 0.04), (-0.04, 0.0))


def osc_scale(input_max, input_min, output_max, output_min):
    """robosuite's linear action map: out = (clip(a, in_min, in_max) - in_mid) * scale + out_mid.
    Returns (scale, in_mid, out_mid, in_min, in_max), each (6,)."""
    in_max = np.broadcast_to(np.asarray(input_max, float), (6,))
    in_min = np.broadcast_to(np.asarray(input_min, float), (6,))
    out_max = np.broadcast_to(np.asarray(output_max, float), (6,))
    out_min = np.broadcast_to(np.asarray(output_min, float), (6,))
    scale = np.abs(out_max - out_min) / np.abs(in_max - in_min)
    return scale, (in_max + in_min) / 2.0, (out_max + out_min) / 2.0, in_min, in_max


@dataclass(frozen=True)
class OscMap:
    """The OSC_POSE delta map of one controller (robosuite 1.4 ``Controller.scale_action``)."""

    scale: np.ndarray = field(default_factory=lambda: DEFAULT_SCALE.copy())
    in_mid: np.ndarray = field(default_factory=lambda: np.zeros(6))
    out_mid: np.ndarray = field(default_factory=lambda: np.zeros(6))
    in_min: np.ndarray = field(default_factory=lambda: -np.ones(6))
    in_max: np.ndarray = field(default_factory=lambda: np.ones(6))

    @classmethod
    def from_limits(cls, input_max, input_min, output_max, output_min) -> OscMap:
        scale, in_mid, out_mid, low, high = osc_scale(input_max, input_min, output_max, output_min)
        return cls(scale, in_mid, out_mid, np.array(low), np.array(high))

    @classmethod
    def from_config(cls, config: dict | None) -> OscMap:
        """From a controller config dict (``input_max`` ...); the robosuite 1.4 defaults where keys are missing."""
        try:
            return cls.from_limits(config["input_max"], config["input_min"], config["output_max"], config["output_min"])
        except (KeyError, TypeError, ValueError):
            return cls()

    def delta(self, action: np.ndarray) -> np.ndarray:
        """(6,) [dp (m), rotvec (rad)] that the controller aims for."""
        clipped = np.clip(np.asarray(action, dtype=np.float64)[:6], self.in_min, self.in_max)
        return (clipped - self.in_mid) * self.scale + self.out_mid

    def commanded_pose(self, T_world_ee: np.ndarray, action: np.ndarray) -> np.ndarray:
        """T_world_ee* = [Exp(dr) R | p + dp] for the OSC goal relative to the current pose."""
        d = self.delta(action)
        R = Rotation.from_rotvec(d[3:]).as_matrix() @ T_world_ee[:3, :3]
        return geometry.make_pose(R, T_world_ee[:3, 3] + d[:3])

    def action_towards(self, T_world_ee: np.ndarray, T_world_target: np.ndarray) -> np.ndarray:
        """The inverse map: the (6,) action whose goal is ``T_world_target`` (clipped to the input range)."""
        dp = T_world_target[:3, 3] - T_world_ee[:3, 3]
        dr = Rotation.from_matrix(T_world_target[:3, :3] @ T_world_ee[:3, :3].T).as_rotvec()
        out = np.concatenate([dp, dr])
        return np.clip((out - self.out_mid) / self.scale + self.in_mid, self.in_min, self.in_max)

    def as_dict(self) -> dict:
        return {"scale": self.scale.tolist(), "input_mid": self.in_mid.tolist(), "output_mid": self.out_mid.tolist()}


def gripper_cmd_openness(action: np.ndarray) -> float:
    """robosuite gripper command in [-1 open, +1 close] -> commanded openness in [0 closed, 1 open]."""
    return float(np.clip((1.0 - float(np.clip(action[-1], -1.0, 1.0))) / 2.0, 0.0, 1.0))


def openness_to_gripper_action(openness: float) -> float:
    """Commanded openness in [0 closed, 1 open] -> robosuite gripper command in [-1 open, +1 close]."""
    return float(np.clip(1.0 - 2.0 * float(openness), -1.0, 1.0))


def panda_finger_ends(ranges=PANDA_FINGER_RANGES) -> tuple[np.ndarray, np.ndarray]:
    """(open, closed) joint positions of the Panda fingers from their ranges: finger 1 opens towards +,
    finger 2 towards -."""
    (low1, high1), (low2, high2) = ranges
    return np.array([high1, low2]), np.array([low1, high2])


def finger_openness(q: np.ndarray, open_q=None, closed_q=None) -> np.ndarray:
    """Finger joint positions (..., J) -> openness (...,) in [0, 1] between the closed and open ends
    (default: the Panda gripper)."""
    if open_q is None or closed_q is None:
        open_q, closed_q = panda_finger_ends()
    q = np.asarray(q, dtype=np.float64)
    open_q, closed_q = np.asarray(open_q, np.float64), np.asarray(closed_q, np.float64)
    sign = np.sign(open_q - closed_q)
    return np.clip(np.sum(sign * (q - closed_q), axis=-1) / np.sum(np.abs(open_q - closed_q)), 0.0, 1.0)
