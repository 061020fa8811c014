"""Learning targets: the one owner of the target chunk, its 10-number layout and its decoding.

A target chunk of step t is H future steps f_k = t + k*stride (k = 1..H), clamped to the last step;
``mask[t, k-1]`` is False where the clamp applied. Each future step is 10 numbers::

    [ translation (3) | rotation as rot6d (6) | gripper (1) ]
      TRANSLATION        ROTATION               GRIPPER        (named slices below; POSE = the first 9)

For the paper's camera-relative space ('ours', equation "D design stable") with camera c at step t:
``[R_{c<-e} t_{e<-e*} (metres), rot6d(R_{c<-e*} R_{e<-c}), gripper(f)]``. The baselines ('ee', 'be',
'ce') and the fully equivariant 'full' put the pose part in their own frames (``action_spaces.ACTION_SPACES``);
the gripper number is the same everywhere: openness in [0 closed, 1 open] mapped to [-1, 1], the
commanded openness when the source has it, else the measured one.

Truth and cache: the stored poses (``cameras/<c>/pose``, ``ee_pose``) and openness (``gripper``,
``gripper_cmd``) are the truth. The stored ``cameras/<c>/targets`` and ``targets_mask`` are a cache of
the pure function ``chunk(...)`` of them at the segment's ``TargetSpec`` (action space 'ours'): the
writer fills it, ``e2data calibrate`` rewrites it when it changes a pose, and ``e2data validate``
recomputes it and fails every step where a stored target differs by more than 1e-4 (float32 storage)
or the mask differs at all ("targets match poses", "targets_mask"). Readers may use either: the
dataset reads the cache for 'ours' up to the stored horizon and calls ``chunk`` for anything else.

Uncalibrated cameras: a camera stored ``calibrated: false`` (a source without its geometry) has a placeholder
pose, so its camera-relative targets mean nothing. ``camera_mask`` is the validity of one camera's targets:
the stored horizon mask where the camera is calibrated, all False where it is not. The reader serves it as
``CameraView.targets_mask`` with the calibration in force, so the targets become valid as soon as
``e2data calibrate`` writes a version covering the camera (the version recomputes them from its poses).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import action_spaces, geometry

DEFAULT_HORIZON = 32
DEFAULT_STRIDE = 1

TARGET_DIM = 10
TRANSLATION = slice(0, 3)  # metres, in the action space's frame
ROTATION = slice(3, 9)  # rot6d: the first two rows of the rotation matrix (geometry.rot6d_from_matrix)
POSE = slice(0, 9)  # what the action space's encoder/decoder handles
GRIPPER = slice(9, 10)  # openness mapped to [-1 closed, 1 open]
COMPONENTS = ("tx", "ty", "tz", "r00", "r01", "r02", "r10", "r11", "r12", "gripper")
ACTION_SPACES = tuple(action_spaces.ACTION_SPACES)  # 'ours', 'full', 'be', 'ee', 'ce'


@dataclass(frozen=True)
class TargetSpec:
    """Horizon H (future steps per chunk) and stride (steps between them)."""

    horizon: int = DEFAULT_HORIZON
    stride: int = DEFAULT_STRIDE

    def as_attrs(self) -> dict:
        return {
            "horizon": self.horizon,
            "stride": self.stride,
            "layout": list(COMPONENTS),
            "pose_source": "measured",
            "gripper_source": "commanded if present else measured",
        }

    @classmethod
    def from_attrs(cls, attrs: dict, horizon: int | None = None) -> TargetSpec:
        """The spec a segment was written with (its ``targets`` attributes); ``horizon`` overrides H."""
        return cls(
            horizon=int(horizon if horizon is not None else attrs.get("horizon", DEFAULT_HORIZON)),
            stride=int(attrs.get("stride", DEFAULT_STRIDE)),
        )


def future_indices(T: int, spec: TargetSpec, steps=None) -> tuple[np.ndarray, np.ndarray]:
    """(n,H) future step indices (clamped to T-1) and the (n,H) validity mask, for ``steps`` (default all T)."""
    steps = np.arange(T) if steps is None else np.asarray(steps, dtype=np.int64)
    idx = steps[:, None] + np.arange(1, spec.horizon + 1)[None, :] * spec.stride
    return np.minimum(idx, T - 1), idx <= T - 1


def gripper_for_targets(gripper: np.ndarray, gripper_cmd: np.ndarray | None) -> np.ndarray:
    """The openness the gripper target follows: commanded when the source has it, else measured."""
    return gripper_cmd if gripper_cmd is not None else gripper


def camera_mask(horizon_mask: np.ndarray, calibrated: bool) -> np.ndarray:
    """(T,H) validity of one camera's targets: ``horizon_mask`` (the stored ``targets_mask``) where the camera is
    calibrated, all False where it is not (its pose is a placeholder, so are its targets)."""
    mask = np.asarray(horizon_mask, dtype=bool)
    return mask if calibrated else np.zeros_like(mask)


def chunk(
    T_base_cam: np.ndarray,
    ee_pose: np.ndarray,
    gripper_target: np.ndarray,
    spec: TargetSpec,
    action_space: str = "ours",
    steps=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Target chunks of any action space: ``(...,n,H,10)`` float32 and the ``(n,H)`` mask.

    ``T_base_cam`` (...,T,4,4) the reference camera's pose at every step (OpenCV axes), with any leading
    axes (e.g. (C,T,4,4): all of an episode's cameras in one call, the camera-independent work done once),
    ``ee_pose`` (T,4,4) T_base_ee, ``gripper_target`` (T,) openness 0..1 (``gripper_for_targets``), for
    ``steps`` (default all T).
    """
    ee_pose = np.asarray(ee_pose)
    T = len(ee_pose)
    steps = np.arange(T) if steps is None else np.asarray(steps, dtype=np.int64)
    future, mask = future_indices(T, spec, steps)
    encode_steps = action_spaces.ACTION_SPACES[action_space].encode_steps
    y = encode_steps(np.asarray(T_base_cam)[..., steps, :, :], ee_pose[steps], ee_pose[future])
    out = np.empty(np.shape(T_base_cam)[:-3] + mask.shape + (TARGET_DIM,), dtype=np.float32)
    out[..., POSE] = y
    out[..., GRIPPER.start] = geometry.gripper_to_target(np.asarray(gripper_target)[future])
    return out, mask


def compute_targets(
    T_base_cam: np.ndarray, ee_pose: np.ndarray, gripper_target: np.ndarray, spec: TargetSpec
) -> np.ndarray:
    """The stored cache: (...,T,4,4) camera poses (leading axes: cameras), (T,4,4) ee poses, (T,) openness
    -> (...,T,H,10) float32 'ours' targets."""
    return chunk(T_base_cam, ee_pose, gripper_target, spec)[0]


def decode(
    y: np.ndarray, T_base_cam: np.ndarray, ee_pose: np.ndarray, action_space: str = "ours"
) -> tuple[np.ndarray, np.ndarray]:
    """(...,H,10) targets -> future ``T_base_ee*`` (...,H,4,4) and openness (...,H) in [0, 1].

    ``T_base_cam`` and ``ee_pose`` (...,4,4) are the reference camera and end-effector poses of the step the
    chunk belongs to (broadcast over H); for 'ours' this is the paper's decoder D_r."""
    decoder = action_spaces.ACTION_SPACES[action_space].decode
    y = np.asarray(y, dtype=np.float64)
    T_base_cam, ee_pose = np.asarray(T_base_cam, np.float64), np.asarray(ee_pose, np.float64)
    poses = decoder(T_base_cam[..., None, :, :], ee_pose[..., None, :, :], y[..., POSE])
    return poses, geometry.gripper_from_target(np.clip(y[..., GRIPPER.start], -1.0, 1.0))
