"""Focal length of the wrist camera when it is unknown (``--intrinsics estimate``).

COLMAP's self-calibration from a generic prior (1.2 x image size) fails on wrist trajectories over a table:
the model converges with sub-pixel reprojection error to a wrong focal length. The robot's poses decide
instead: the hand-eye residual has a sharp minimum at the true focal length. So:

1. a coarse sweep, horizontal field of view 45-115 degrees in steps of 25% in focal length, mapping
   about 15 of the wrist frames (no fixed camera) with the focal held fixed and scoring each model by
   its hand-eye residual;
2. a golden-section search of the hand-eye score on all wrist frames (focal held fixed) within +-8% of the
   minimum of a parabola (in log focal) through the best sweep point and its neighbours;
3. on every image (fixed cameras too), a polish by bundle adjustment with the focal length free, kept
   only when it lowers the hand-eye score (else the searched focal length is used): on a textured scene it
   lands within 0.1% of the truth, but on weak or repetitive texture (Meta-world's wood) BA drifts by several
   percent while the hand-eye minimum stays put.

The principal point stays at the image centre (or where the store's K puts it); pixels are square.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

HFOV_RANGE_DEG = (45.0, 115.0)
STEP_RATIO = 1.25


def focal_grid(width: int, hfov_range=HFOV_RANGE_DEG, step: float = STEP_RATIO) -> np.ndarray:
    """Candidate focal lengths (px), geometric steps of ``step`` covering the horizontal FOV range."""
    f_lo = (width / 2.0) / np.tan(np.radians(hfov_range[1]) / 2.0)
    f_hi = (width / 2.0) / np.tan(np.radians(hfov_range[0]) / 2.0)
    n = int(np.ceil(np.log(f_hi / f_lo) / np.log(step))) + 1
    return f_lo * step ** np.arange(n)


@dataclass
class FocalEstimate:
    focal: float | None
    model: object | None
    handeye: object | None
    sweep: list[tuple[float, float]] = field(default_factory=list)  # (focal px, score), inf = failed


def v_fit(sweep: list[tuple[float, float]]) -> float | None:
    """Minimum of a parabola in log(focal) through the best finite sweep point and its two neighbours."""
    f = np.array([x for x, _ in sweep])
    y = np.array([v for _, v in sweep])
    i = int(np.argmin(y))
    if not np.isfinite(y[i]) or i == 0 or i == len(y) - 1 or not np.isfinite(y[i - 1 : i + 2]).all():
        return None
    x = np.log(f[i - 1 : i + 2])
    a, b, _ = np.polyfit(x, y[i - 1 : i + 2], 2)
    if a <= 0:
        return None
    return float(np.exp(np.clip(-b / (2 * a), x[0], x[2])))


def estimate(
    db,
    camera: str,
    width: int,
    evaluate: Callable,
    seed: int = 0,
    refine_others: tuple[str, ...] = (),
    progress: Callable[[str], None] | None = None,
    sweep_images: int = 15,
    bracket: float = 1.08,
    evaluations: int = 5,
) -> FocalEstimate:
    """Sweep, search, polish. ``evaluate(model) -> HandEye | None`` scores a model (None = unusable)."""
    sweep = []
    names = [v.name for v in db.views if v.camera == camera]
    subset = names[:: max(1, int(np.ceil(len(names) / sweep_images)))]
    for f in focal_grid(width):
        db.set_focal(camera, f)
        model = db.map(seed=seed, images=subset)
        he = evaluate(model) if model is not None else None
        score = he.score() if he is not None else float("inf")
        sweep.append((float(f), float(score)))
        if progress:
            progress(f"focal sweep {f:.1f} px: score {score:.3g}")
    finite = [f for f, sc in sweep if np.isfinite(sc)]
    if not finite:
        return FocalEstimate(None, None, None, sweep)
    f1 = v_fit(sweep) or min(sweep, key=lambda x: x[1])[0]
    runs: dict[float, tuple] = {}

    def run(f: float, refine: bool = False, images=names):
        db.set_focal(camera, f)
        model = db.map(
            seed=seed,
            images=images,
            refine=((camera,) if refine else ()) + (tuple(refine_others) if images is None else ()),
        )
        he = evaluate(model) if model is not None else None
        score = he.score() if he is not None else float("inf")
        if model is not None and camera in model.K:
            runs[float(model.K[camera][0, 0]) if refine else float(f)] = (score, model, he, images is None)
        if progress:
            progress(f"focal {f:.1f} px{' (refined)' if refine else ''}: score {score:.3g}")
        return score

    # golden-section search of the hand-eye score on all wrist frames, focal held fixed, in [f1/b, f1*b] (log)
    g = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = np.log(f1 / bracket), np.log(f1 * bracket)
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = run(float(np.exp(c))), run(float(np.exp(d)))
    for _ in range(max(evaluations - 2, 0)):
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = run(float(np.exp(c)))
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = run(float(np.exp(d)))
    # polish on every image (fixed cameras too): bundle adjustment with the focal length free, kept only if
    # the robot agrees better; otherwise every image at the searched focal length
    f_best = min(runs, key=lambda k: runs[k][0])
    best_search = runs[f_best][0]
    if run(f_best, refine=True, images=None) > best_search:
        run(f_best, images=None)
    finals = {k: v for k, v in runs.items() if v[3]}
    if not finals:
        return FocalEstimate(None, None, None, sweep)
    f_best = min(finals, key=lambda k: finals[k][0])
    score, model, he, _ = finals[f_best]
    if not np.isfinite(score):
        return FocalEstimate(None, None, None, sweep)
    return FocalEstimate(float(model.K[camera][0, 0]), model, he, sweep + sorted((k, v[0]) for k, v in runs.items()))
