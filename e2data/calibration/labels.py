"""Training labels of the end-effector detector, taken from calibrated stores, and the check that they are right.

The label of a frame is the end-effector point (the origin of ``T_base_ee``, metres, base frame) projected
through the frame's stored K (px, e2data's pixel-centre convention) and ``T_base_cam`` (camera -> base,
OpenCV axes): ``uv = project(K, T_base_cam, p)``. It is *visible* where the point is in front of the camera,
inside the image (``geometry.visible``) and, where the camera stores a ``robot_mask`` (per-pixel labels,
``GRIPPER`` = the gripper), not occluded: some gripper pixel lies within ``MASK_RADIUS`` px of it (the point
itself sits between the fingers, often on background). Frames where it is not visible are negatives.

A store whose calibration is wrong (a K with its principal point or rows flipped, a pose transposed or
inverted) teaches the detector the wrong place, so every (store, camera) is checked before training:

* with a robot mask: the fraction of labels in view that fall on the gripper (``>= MIN_MASK_SCORE``);
* without one: the robot moves and the background does not (the camera is fixed), so the pixels around the
  point where the end-effector *was* change when it moves away. For pairs of frames whose labels are at least
  ``2 * window`` apart, ``score`` is the fraction whose label window holds a changed pixel (mean absolute
  RGB difference > ``CHANGE``), and ``chance`` the same fraction at the labels of *other* pairs (other steps,
  the same image statistics). Right labels give ``score`` near 1; wrong ones give about ``chance``.

``check`` passes when ``score >= MIN_SCORE`` and ``score >= chance + MIN_LIFT``. Cost: a few resized frames
per episode, no network.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import geometry

GRIPPER = 2  # robot_mask label of the gripper
MASK_RADIUS = 2  # px at the stored resolution
CHANGE = 20.0 / 255.0  # mean absolute RGB difference of a changed pixel (images in [0, 1])
MIN_SCORE = 0.6
MIN_MASK_SCORE = 0.5  # the gripper may be occluded in some frames
MIN_LIFT = 0.25


def project_ee(K: np.ndarray, T_base_cam: np.ndarray, ee_pose: np.ndarray, width: int, height: int):
    """Per step: ``uv`` (T,2) px of the end-effector point and ``visible`` (T,) bool (in front, inside)."""
    p = np.asarray(ee_pose, dtype=np.float64)[:, :3, 3]
    uv, _ = geometry.project(np.asarray(K, dtype=np.float64), np.asarray(T_base_cam, dtype=np.float64), p)
    vis = geometry.visible(np.asarray(K, dtype=np.float64), np.asarray(T_base_cam, dtype=np.float64), p, width, height)
    return uv, vis


def unoccluded(mask: np.ndarray, uv: np.ndarray, visible: np.ndarray, radius: int = MASK_RADIUS) -> np.ndarray:
    """(T,) True where a ``GRIPPER`` pixel of ``mask`` (T,H,W) lies within ``radius`` px of ``uv`` (T,2)."""
    T, H, W = mask.shape
    out = np.zeros(T, bool)
    for t in np.flatnonzero(visible):
        u, v = int(round(uv[t, 0])), int(round(uv[t, 1]))
        win = mask[t, max(0, v - radius) : v + radius + 1, max(0, u - radius) : u + radius + 1]
        out[t] = bool((win == GRIPPER).any())
    return out


def camera_labels(cam, ee_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Labels of one stored camera (``reader.CameraView``) of an episode: ``uv`` (T,2) px, ``in_view`` (T,)
    (in front and inside the image) and ``on_gripper`` (T,) (a gripper pixel of the robot mask near ``uv``;
    None where the camera stores no mask). An uncalibrated camera has no labels (``in_view`` all False).
    A frame's label is visible where ``in_view`` and, with a mask, ``on_gripper``."""
    T = len(ee_pose)
    if not cam.calibrated:
        return np.full((T, 2), np.nan), np.zeros(T, bool), None
    uv, in_view = project_ee(cam.K, cam.pose, ee_pose, cam.width, cam.height)
    mask = getattr(cam, "robot_mask", None)  # an optional array of the schema; None where not recorded
    if mask is None:
        return uv, in_view, None
    return uv, in_view, unoccluded(np.asarray(mask), uv, in_view)


@dataclass
class LabelCheck:
    """Outcome of the label check of one (store, camera). ``method``: 'mask' or 'motion'."""

    method: str
    score: float
    chance: float
    pairs: int

    @property
    def ok(self) -> bool:
        if self.method == "mask":
            return self.pairs > 0 and self.score >= MIN_MASK_SCORE
        return self.pairs > 0 and self.score >= MIN_SCORE and self.score >= self.chance + MIN_LIFT

    def describe(self) -> str:
        if self.method == "mask":
            return f"{self.score:.0%} of {self.pairs} labels in view on the gripper (robot mask)"
        return (
            f"the image changes around {self.score:.0%} of {self.pairs} labels as the end-effector moves away "
            f"({self.chance:.0%} at other steps' labels)"
        )


def _window_changed(diff: np.ndarray, uv: np.ndarray, r: int) -> bool:
    H, W = diff.shape
    u, v = int(round(uv[0])), int(round(uv[1]))
    win = diff[max(0, v - r) : min(H, v + r + 1), max(0, u - r) : min(W, u + r + 1)]
    return bool(win.size and (win > CHANGE).any())


def motion_check(pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]], window: int) -> LabelCheck:
    """``pairs``: (image_a, image_b, uv_a) with images (H,W,3) float in [0, 1] of one fixed camera and the
    label of a; the end-effector moved at least ``2 * window`` px from a to b."""
    if not pairs:
        return LabelCheck("motion", 0.0, 0.0, 0)
    diffs = [np.abs(a - b).mean(axis=2) for a, b, _ in pairs]
    hits = [_window_changed(d, uv, window) for d, (_, _, uv) in zip(diffs, pairs)]
    n = len(pairs)
    shift = max(1, n // 2)  # another pair's label: same camera, same kind of place, wrong step
    chance = [_window_changed(diffs[i], pairs[(i + shift) % n][2], window) for i in range(n)] if n > 1 else [0.0]
    return LabelCheck("motion", float(np.mean(hits)), float(np.mean(chance)), n)


def mask_check(on_gripper: np.ndarray) -> LabelCheck:
    """``on_gripper``: per label in view, whether the robot mask puts the gripper within reach of it."""
    n = int(len(on_gripper))
    return LabelCheck("mask", float(np.mean(on_gripper)) if n else 0.0, 0.0, n)
