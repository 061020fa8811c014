"""``meta/stats.json`` in LeRobot's layout (per feature: min, max, mean, std, count, q01, q10, q50, q90, q99),
computed with the statistics of ``e2data stats`` (``e2data.curation.sketch.FieldStats``: exact moments,
KLL quantile sketches with a stated rank error; LeRobot itself estimates quantiles from 5000-bin
histograms). Image features follow LeRobot's convention: per channel, pixel values scaled to [0, 1],
shaped (3, 1, 1), from frames sampled across episodes and downsampled to at most ~150 px on the long side.
"""

from __future__ import annotations

import numpy as np

from ..curation.sketch import FieldStats

STAT_NAMES = ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99")


class FeatureStats:
    """Statistics of one feature's rows (each row flattened), reported in the feature's shape."""

    def __init__(self, shape: tuple[int, ...]):
        self.shape = tuple(shape)
        self.stats = FieldStats(int(np.prod(self.shape)))
        self.count = 0  # rows added

    def add(self, rows: np.ndarray) -> None:
        self.count += len(rows)
        self.stats.update(np.asarray(rows, dtype=np.float64).reshape(len(rows), -1))

    def result(self) -> dict:
        s = self.stats.summary()
        out = {k: np.asarray(s[k], dtype=np.float64).reshape(self.shape).tolist() for k in STAT_NAMES if k != "count"}
        out["count"] = [int(max(s["count"]))]
        return out


class ImageStats(FeatureStats):
    """Per-channel statistics of sampled RGB frames, in [0, 1], LeRobot's (3, 1, 1) layout."""

    def __init__(self, max_side: int = 150):
        super().__init__((3, 1, 1))
        self.max_side = max_side

    def add(self, rgb: np.ndarray) -> None:
        import cv2

        h, w = rgb.shape[:2]
        s = max(1, int(np.ceil(max(h, w) / self.max_side)))
        small = rgb if s == 1 else cv2.resize(rgb, (w // s, h // s), interpolation=cv2.INTER_AREA)
        self.stats.update(small.reshape(-1, 3).astype(np.float64) / 255.0)
