"""Camera-frame learning targets of the seed paper (equation "D design stable"), shared by every source.

For each camera c, step t and k = 1..H the future step is f = t + k*stride, clamped to the last step;
``mask[t, k-1]`` is False where the clamp applied. The 10 numbers are
``[R_{c<-e} t_{e<-e*} (3, metres), rot6d(R_{c<-e*} R_{e<-c}) (6), gripper(f) in [-1, 1] (1)]``,
using the camera pose at step t. The gripper target is the commanded openness when the source has it,
else the measured one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry

DEFAULT_HORIZON = 32
DEFAULT_STRIDE = 1


@dataclass(frozen=True)
class TargetSpec:
    horizon: int = DEFAULT_HORIZON
    stride: int = DEFAULT_STRIDE

    def as_attrs(self) -> dict:
        return {"horizon": self.horizon, "stride": self.stride, "layout": ["tx", "ty", "tz", "r00", "r01", "r02", "r10", "r11", "r12", "gripper"],
                "pose_source": "measured", "gripper_source": "commanded if present else measured"}


def future_indices(T: int, spec: TargetSpec) -> tuple[np.ndarray, np.ndarray]:
    """(T,H) future step indices (clamped) and the (T,H) validity mask."""
    k = np.arange(1, spec.horizon + 1) * spec.stride
    idx = np.arange(T)[:, None] + k[None, :]
    return np.minimum(idx, T - 1), idx <= T - 1


def compute_targets(T_base_cam: np.ndarray, ee_pose: np.ndarray, gripper_target: np.ndarray, spec: TargetSpec) -> np.ndarray:
    """(T,4,4) camera poses, (T,4,4) ee poses, (T,) openness -> (T,H,10) float32 targets."""
    T = len(ee_pose)
    fi, _ = future_indices(T, spec)
    y = geometry.encode(T_base_cam[:, None], ee_pose[:, None], ee_pose[fi])
    g = geometry.gripper_to_target(gripper_target[fi])[..., None]
    return np.concatenate([y, g], axis=-1).astype(np.float32)


def gripper_for_targets(gripper: np.ndarray, gripper_cmd: np.ndarray | None) -> np.ndarray:
    return gripper_cmd if gripper_cmd is not None else gripper
