"""Store validation: schema, finite values, rigid rotations, sane intrinsics, targets that match the poses,
and the end-effector projecting in front of and inside the fixed cameras.

``step_flags`` gives per-step booleans (used by `view`); ``validate_episode`` aggregates them into
failures that name the episode, the check and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry
from .store.arrays import specs as array_specs
from .targets import TargetSpec, compute_targets, future_indices, gripper_for_targets

ROT_TOL = geometry.RIGID_TOL
TARGET_TOL = 1e-4  # float32 storage
DEFAULT_MIN_VISIBLE = 0.5


@dataclass
class Failure:
    episode: int
    source_id: str
    check: str
    message: str

    def __str__(self) -> str:
        return f"episode {self.episode} ({self.source_id}): {self.check}: {self.message}"


def _rigid_ok(T: np.ndarray) -> np.ndarray:
    return geometry.is_rigid(T, ROT_TOL)


def _K_ok(K: np.ndarray, w: int, h: int) -> np.ndarray:
    return geometry.is_pinhole(K, w, h)  # no skew: K[0,1] and K[1,0] both 0


def projection_flags(cam, ee_pose: np.ndarray) -> np.ndarray:
    """(T,) True where the end-effector is in front of the camera and inside the image (``geometry.visible``)."""
    return geometry.visible(cam.K, cam.pose, ee_pose[:, :3, 3], cam.width, cam.height)


def step_flags(ep) -> dict[str, np.ndarray]:
    """Per-step checks of one episode view: name -> (T,) bool (True = ok)."""
    T = len(ep)
    flags = {"ee_pose rigid": _rigid_ok(ep.ee_pose),
             "gripper in [0,1]": np.isfinite(ep.gripper) & (ep.gripper >= 0) & (ep.gripper <= 1)}
    if ep.ee_pose_cmd is not None:
        flags["ee_pose_cmd rigid"] = _rigid_ok(ep.ee_pose_cmd)
    ts = ep.timestamps
    flags["timestamps increasing"] = np.concatenate([[True], np.diff(ts) >= 0]) & np.isfinite(ts)
    spec = TargetSpec(horizon=int(ep.target_spec.get("horizon", 32)), stride=int(ep.target_spec.get("stride", 1)))
    _, mask = future_indices(T, spec)
    flags["targets_mask"] = (ep.targets_mask == mask).all(axis=1)
    g = gripper_for_targets(ep.gripper.astype(np.float64), None if ep.gripper_cmd is None else ep.gripper_cmd.astype(np.float64))
    for name, cam in ep.cameras.items():
        flags[f"{name}: pose rigid"] = _rigid_ok(cam.pose)
        flags[f"{name}: K sane"] = _K_ok(cam.K, cam.width, cam.height)
        ref = compute_targets(cam.pose, ep.ee_pose, g, spec)
        stored = cam.targets
        flags[f"{name}: targets match poses"] = (np.isfinite(stored).all(axis=(1, 2))
                                                 & (np.abs(stored - ref).max(axis=(1, 2)) < TARGET_TOL))
        if not cam.wrist and cam.calibrated:
            flags[f"{name}: ee projects into image"] = projection_flags(cam, ep.ee_pose)
    return flags


def _schema_failures(ep) -> list[str]:
    out = []
    seg = ep._seg
    for kind, prefixes in (("segment", [""]), ("camera", [f"cameras/{c}/" for c in ep.cameras])):
        for prefix in prefixes:
            for name, spec in array_specs(kind).items():
                a = seg.array(prefix + name)
                if a is None:
                    if not spec.optional:
                        out.append(f"missing array {prefix + name}")
                    continue
                rows = ep.entry.stop if spec.shape[0] == "N" else 0
                out += [f"{prefix + name}: {p}" for p in spec.problems(a, rows)]
    return out


def validate_episode(ep, min_visible: float = DEFAULT_MIN_VISIBLE, decode_frames: str = "ends") -> list[Failure]:
    """All failures of one episode. ``decode_frames``: 'ends' (first and last frame), 'all' or 'none'."""
    fails = []

    def add(check, msg):
        fails.append(Failure(ep.index, ep.source_id, check, msg))

    for msg in _schema_failures(ep):
        add("schema", msg)
    if fails:
        return fails
    if not ep.language:
        add("language", "at least one non-empty instruction")
    for name, ok in step_flags(ep).items():
        bad = np.flatnonzero(~ok)
        if name.endswith("ee projects into image"):
            frac = ok.mean()
            if frac < min_visible:
                add(name, f"in front of and inside the image for >= {min_visible:.0%} of steps, got {frac:.0%}")
        elif len(bad):
            add(name, f"{len(bad)} of {len(ok)} steps fail (first at step {bad[0]})")
    for name, cam in ep.cameras.items():
        steps = {"ends": sorted({0, len(cam) - 1}), "all": range(len(cam)), "none": []}[decode_frames]
        for t in steps:
            try:
                img = cam.frame(t)
            except Exception as exc:
                add(f"{name}: frames", f"step {t} decodes ({exc})")
                break
            if img.shape != (cam.height, cam.width, 3):
                add(f"{name}: frames", f"step {t}: {cam.width}x{cam.height} RGB, got shape {img.shape}")
                break
    return fails


def validate_store(store, episodes=None, min_visible: float = DEFAULT_MIN_VISIBLE, decode_frames: str = "ends", progress=None) -> list[Failure]:
    fails = []
    idx = range(len(store)) if episodes is None else episodes
    for i in idx:
        fails += validate_episode(store.episode(i), min_visible, decode_frames)
        if progress:
            progress(1)
    return fails
