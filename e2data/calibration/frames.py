"""Which frames of an episode go into the reconstruction.

Wrist frames are spaced evenly along the cumulative end-effector motion, with rotation weighted heavily
(5 degrees count like 5 cm), so that stretches where the robot stands still add nothing and rotating
stretches, which are what makes the mount observable, get their share. Consecutive chosen frames stay
close enough to overlap for sequential matching. Fixed cameras get a few frames spread over the episode
(they are static: more frames add nothing but different arm occlusions).
"""

from __future__ import annotations

import numpy as np

from .. import geometry

ROT_UNIT_DEG = 5.0
TRANS_UNIT_M = 0.05


def motion(T_base_ee: np.ndarray) -> np.ndarray:
    """(T,) cumulative motion: sum of |dtheta| / 5 deg + |dp| / 5 cm between consecutive steps."""
    T_base_ee = np.asarray(T_base_ee, dtype=np.float64)
    if len(T_base_ee) < 2:
        return np.zeros(len(T_base_ee))
    dth = np.degrees(geometry.rotation_angle(T_base_ee[:-1, :3, :3], T_base_ee[1:, :3, :3]))
    dp = np.linalg.norm(np.diff(T_base_ee[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(dth / ROT_UNIT_DEG + dp / TRANS_UNIT_M)])


def select_wrist(T_base_ee: np.ndarray, n: int) -> np.ndarray:
    """Sorted step indices of at most ``n`` wrist frames evenly spaced along the motion."""
    T = len(T_base_ee)
    if n >= T:
        return np.arange(T)
    m = motion(T_base_ee)
    if m[-1] <= 0:
        return np.unique(np.linspace(0, T - 1, n).round().astype(int))
    targets = np.linspace(0.0, m[-1], n)
    idx = np.searchsorted(m, targets, side="left").clip(0, T - 1)
    idx = np.unique(idx)
    if len(idx) < n:  # plateaus collapsed some picks: fill with evenly spaced steps in time
        extra = np.setdiff1d(np.linspace(0, T - 1, 3 * n).round().astype(int), idx)
        idx = np.sort(np.concatenate([idx, extra[np.linspace(0, len(extra) - 1, n - len(idx)).round().astype(int)]]))
    return idx


def select_fixed(T: int, k: int) -> np.ndarray:
    """``k`` steps spread over an episode of T steps (centres of k equal parts)."""
    k = max(1, min(k, T))
    return np.unique(((np.arange(k) + 0.5) * T / k).astype(int).clip(0, T - 1))
