"""Focal length of the wrist camera when it is unknown (``--intrinsics estimate``).

COLMAP's self-calibration from a generic prior (1.2 x image size) fails on wrist trajectories over a table:
the model converges with sub-pixel reprojection error to a wrong focal length. The robot's poses decide
instead: the hand-eye residual has a sharp minimum at the true focal length. So:

1. a coarse sweep, horizontal field of view 45-115 degrees in steps of 25% in focal length, mapping
   about 15 of the wrist frames (no fixed camera) with the focal held fixed and scoring each model by
   its hand-eye residual;
2. from the minimum of a parabola (in log focal) through the best point and its neighbours, and if that
   does not clearly win, from the best grid point, a full mapping run with the focal length refined by
   bundle adjustment; it converges to the true focal from within about 10%;
3. the run with the lowest hand-eye residual wins.

The principal point stays at the image centre (or where the store's K puts it); pixels are square.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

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
    if not np.isfinite(y[i]) or i == 0 or i == len(y) - 1 or not np.isfinite(y[i - 1:i + 2]).all():
        return None
    x = np.log(f[i - 1:i + 2])
    a, b, _ = np.polyfit(x, y[i - 1:i + 2], 2)
    if a <= 0:
        return None
    return float(np.exp(np.clip(-b / (2 * a), x[0], x[2])))


def estimate(db, camera: str, width: int, evaluate: Callable, seed: int = 0, refine_others: tuple[str, ...] = (),
             progress: Callable[[str], None] | None = None, sweep_images: int = 15) -> FocalEstimate:
    """Sweep, then refine. ``evaluate(model) -> HandEye | None`` scores a model (None = unusable)."""
    sweep = []
    names = [v.name for v in db.views if v.camera == camera]
    subset = names[::max(1, int(np.ceil(len(names) / sweep_images)))]
    for f in focal_grid(width):
        db.set_focal(camera, f)
        model = db.map(seed=seed, images=subset)
        he = evaluate(model) if model is not None else None
        score = he.score() if he is not None else float("inf")
        sweep.append((float(f), float(score)))
        if progress:
            progress(f"focal {f:.1f} px: score {score:.3g}")
    starts = [f for f in (v_fit(sweep),) if f is not None]
    starts += [sweep[i][0] for i in np.argsort([s for _, s in sweep]) if np.isfinite(sweep[i][1])][:1]
    best = FocalEstimate(None, None, None, sweep)
    best_score = float("inf")
    for f0 in starts:
        db.set_focal(camera, f0)
        model = db.map(seed=seed, refine=(camera,) + tuple(refine_others))
        he = evaluate(model) if model is not None else None
        if he is not None and he.score() < best_score and camera in model.K:
            best = FocalEstimate(float(model.K[camera][0, 0]), model, he, sweep)
            best_score = he.score()
        if progress:
            progress(f"refined from {f0:.1f} px: "
                     + (f"{model.K[camera][0, 0]:.1f} px, score {he.score():.3g}" if he is not None else "failed"))
        if best.handeye is not None and best_score < 0.5 * min(s for _, s in sweep):
            break  # the refinement clearly improved on the sweep: no need for another start
    return best
