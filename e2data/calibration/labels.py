"""Training labels of the end-effector detector, taken from calibrated stores, and the check that they are right.

The label of a frame is the end-effector point (the origin of ``T_base_ee``, metres, base frame) projected
through the frame's stored K (px, e2data's pixel-centre convention) and ``T_base_cam`` (camera -> base,
OpenCV axes): ``uv = project(K, T_base_cam, p)``. It is *visible* where the point is in front of the camera,
inside the image (``geometry.visible``) and, where the camera stores a ``robot_mask`` (per-pixel labels,
``GRIPPER`` = the gripper), not occluded: some gripper pixel lies within ``MASK_RADIUS`` px of it, or the
point is seen between the fingers (its pixel is no robot part, and gripper pixels lie on both sides of it,
left and right or above and below, within ``BETWEEN_FRACTION`` of the image's larger side: an open gripper
seen from close by, robosuite's Robotiq at 96 px, holds its grip site 4-9 px from the nearest finger pixel).
Frames where it is not visible are negatives.

A store whose calibration is wrong (a K with its principal point or rows flipped, a pose transposed or
inverted) teaches the detector the wrong place, so every (store, camera) is checked before training:

* with a robot mask: the fraction of labels in view that fall on the gripper (``>= MIN_MASK_SCORE``);
* without one: the camera is fixed and the end-effector moves, so the patch at the label (``window`` px
  around it) should follow it: for two frames a, b with labels at least ``2 * window`` apart, the patch at
  a's label in a looks more like the patch at b's label in b than like what replaced either (the same place
  in the other frame). ``score`` is the fraction of such moves where it does; ``chance`` the same fraction
  with every pair given the labels of another pair of the same camera (the median over ``SHUFFLES`` such
  reassignments): labels spread over the image as the end-effector's are, but not where it is at that time.
  Right labels score well above chance; a flipped K or a transposed pose puts the labels on unrelated
  places, which score like chance (or have no label in view). (Labels moved a few windows aside would not
  do as chance: the arm and a large gripper beside the end-effector point follow it too, and the point
  itself, between the fingers, often shows the background through them.)

``ok`` needs ``MIN_PAIRS`` moves and a score above chance by ``MIN_LIFT`` and by ``MIN_Z`` binomial standard
errors at the chance level (``required_lift``): the lift is measured against chance, because the score of right
labels depends on how large the hand looks (Meta-world's small hand in a view drawn far away: 23 % against 6 %
by chance over 422 moves), while wrong ones score at chance or below (0-2 % for the flipped and misplaced K of
the tests; a transposed or inverted pose puts no label in view). The mask check needs ``score >=
MIN_MASK_SCORE``. It catches gross errors, not pixels. Cost: a few resized frames per episode, no network.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import geometry

GRIPPER = 2  # robot_mask label of the gripper (schemas/v3.json: 0 scene, 1 arm, 2 gripper)
UNLABELLED = 255  # robot_mask's fill value: no label
MASK_RADIUS = 2  # px at the stored resolution
BETWEEN_FRACTION = 0.1  # reach of the "between the fingers" rule, a share of the image's larger side
MIN_LIFT = 0.1  # score - chance, at least
MIN_Z = 3.0  # ... and at least this many standard errors of a binomial at the chance level over the moves
MIN_PAIRS = 10
SHUFFLES = 8  # reassignments of the labels to other pairs at which the chance level of the motion check is measured
MIN_MASK_SCORE = 0.5  # the gripper may be occluded in some frames


def project_ee(K: np.ndarray, T_base_cam: np.ndarray, ee_pose: np.ndarray, width: int, height: int):
    """Per step: ``uv`` (T,2) px of the end-effector point and ``visible`` (T,) bool (in front, inside)."""
    p = np.asarray(ee_pose, dtype=np.float64)[:, :3, 3]
    uv, _ = geometry.project(np.asarray(K, dtype=np.float64), np.asarray(T_base_cam, dtype=np.float64), p)
    vis = geometry.visible(np.asarray(K, dtype=np.float64), np.asarray(T_base_cam, dtype=np.float64), p, width, height)
    return uv, vis


def unoccluded(mask: np.ndarray, uv: np.ndarray, visible: np.ndarray, radius: int = MASK_RADIUS) -> np.ndarray:
    """(T,) True where a ``GRIPPER`` pixel of ``mask`` (T,H,W) lies within ``radius`` px of ``uv`` (T,2), where
    the label is seen between the fingers (``between``), or where the window holds no label at all
    (``UNLABELLED``, a frame without a mask: nothing says occluded)."""
    T, H, W = mask.shape
    reach = max(radius, int(round(BETWEEN_FRACTION * max(H, W))))
    out = np.zeros(T, bool)
    for t in np.flatnonzero(visible):
        u, v = int(round(uv[t, 0])), int(round(uv[t, 1]))
        win = mask[t, max(0, v - radius) : v + radius + 1, max(0, u - radius) : u + radius + 1]
        out[t] = bool((win == GRIPPER).any() or (win == UNLABELLED).all() or between(mask[t], u, v, radius, reach))
    return out


def between(mask: np.ndarray, u: int, v: int, band: int, reach: int) -> bool:
    """Whether pixel (u, v) of one mask (H,W) is no robot part and has ``GRIPPER`` pixels on both sides of it
    within ``reach`` px, left and right (rows v +- ``band``) or above and below (columns u +- ``band``)."""
    H, W = mask.shape
    if not (0 <= u < W and 0 <= v < H) or mask[v, u] != 0:
        return False
    rows = mask[max(0, v - band) : v + band + 1] == GRIPPER
    cols = mask[:, max(0, u - band) : u + band + 1] == GRIPPER
    return bool(
        (rows[:, max(0, u - reach) : u].any() and rows[:, u + 1 : u + reach + 1].any())
        or (cols[max(0, v - reach) : v].any() and cols[v + 1 : v + reach + 1].any())
    )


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
        return self.pairs >= MIN_PAIRS and self.score - self.chance >= required_lift(self.chance, self.pairs)

    def describe(self) -> str:
        if self.method == "mask":
            return f"{self.score:.0%} of {self.pairs} labels in view on the gripper (robot mask)"
        return (
            f"the image at the label follows the end-effector in {self.score:.0%} of {self.pairs} moves "
            f"({self.chance:.0%} with the labels of other moves)"
        )


def required_lift(chance: float, pairs: int) -> float:
    """How far above ``chance`` the motion check's score must lie over ``pairs`` moves: ``MIN_LIFT``, or
    ``MIN_Z`` standard errors of a binomial at the chance level (never below that of one move in ``pairs``)."""
    p = min(max(chance, 1.0 / max(pairs, 1)), 1.0)
    return max(MIN_LIFT, MIN_Z * float(np.sqrt(p * (1.0 - p) / max(pairs, 1))))


def _patch(img: np.ndarray, uv: np.ndarray, r: int) -> np.ndarray:
    H, W = img.shape[:2]
    u = min(max(int(round(uv[0])), 0), W - 1)
    v = min(max(int(round(uv[1])), 0), H - 1)
    return np.pad(img, ((r, r), (r, r), (0, 0)), mode="edge")[v : v + 2 * r + 1, u : u + 2 * r + 1]


def follows(pairs, r: int, labels_of=None) -> float:
    """Fraction of ``pairs`` (image a, image b, label a, label b) where the patch at label a in a is closer to
    the patch at label b in b than to what replaced it (label a in b, label b in a); with ``labels_of`` (a list
    of (label a, label b)), pair k is given the labels ``labels_of[k]`` instead of its own."""
    hits = []
    for k, (fa, fb, ua, ub) in enumerate(pairs):
        if labels_of is not None:
            ua, ub = labels_of[k]
        pa, pb = _patch(fa, ua, r), _patch(fb, ub, r)
        replaced = min(np.abs(pa - _patch(fb, ua, r)).mean(), np.abs(pb - _patch(fa, ub, r)).mean())
        hits.append(np.abs(pa - pb).mean() < replaced)
    return float(np.mean(hits)) if hits else 0.0


def motion_check(pairs, window: int) -> LabelCheck:
    """``pairs``: (image a, image b, label a, label b): images (H,W,3) float in [0, 1] of one fixed camera,
    labels in px, at least ``2 * window`` px apart. ``chance``: the median of ``follows`` with the labels of
    pair k + s given to pair k, for ``SHUFFLES`` shifts s spread over the pairs."""
    if not pairs:
        return LabelCheck("motion", 0.0, 0.0, 0)
    n = len(pairs)
    shifts = sorted({max(1, round(j * n / (SHUFFLES + 1))) % n for j in range(1, SHUFFLES + 1)} - {0})
    own = [(p[2], p[3]) for p in pairs]
    chance = float(np.median([follows(pairs, window, own[s:] + own[:s]) for s in shifts])) if shifts else 1.0
    return LabelCheck("motion", follows(pairs, window), chance, n)


def mask_check(on_gripper: np.ndarray) -> LabelCheck:
    """``on_gripper``: per label in view, whether the robot mask puts the gripper within reach of it."""
    n = int(len(on_gripper))
    return LabelCheck("mask", float(np.mean(on_gripper)) if n else 0.0, 0.0, n)
