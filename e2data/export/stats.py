"""Per-feature statistics in the form of LeRobot's ``meta/stats.json``: min, max, mean, std, count and the
quantiles q01, q10, q50, q90, q99.

Min, max, mean and std are exact over every exported row (sums in float64). Quantiles are exact over a
uniform reservoir sample of at most ``sample_rows`` rows per feature (all rows when there are fewer; seeded,
so the same export gives the same file); LeRobot itself estimates them from 5000-bin histograms. Image
features follow LeRobot's convention: per channel, pixel values scaled to [0, 1], shaped (3, 1, 1), from
frames sampled across episodes and downsampled to at most ~150 px on the long side.
"""

from __future__ import annotations

import numpy as np

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


class RunningStats:
    """Statistics of rows of one feature (each row flattened to a vector), accumulated episode by episode."""

    def __init__(self, sample_rows: int = 100_000, seed: int = 0):
        self.n = 0
        self.sum = self.sumsq = self.min = self.max = None
        self.cap, self.rng = int(sample_rows), np.random.default_rng(seed)
        self.sample: np.ndarray | None = None
        self.filled = 0

    def add(self, rows: np.ndarray) -> None:
        x = np.asarray(rows, dtype=np.float64).reshape(len(rows), -1)
        if not len(x):
            return
        if self.sum is None:
            d = x.shape[1]
            self.sum, self.sumsq = np.zeros(d), np.zeros(d)
            self.min, self.max = np.full(d, np.inf), np.full(d, -np.inf)
            self.sample = np.empty((self.cap, d))
        self.sum += x.sum(0)
        self.sumsq += (x * x).sum(0)
        self.min, self.max = np.minimum(self.min, x.min(0)), np.maximum(self.max, x.max(0))
        take = min(self.cap - self.filled, len(x))  # reservoir sampling (Algorithm R), vectorised per batch
        if take > 0:
            self.sample[self.filled:self.filled + take] = x[:take]
            self.filled += take
        rest = x[take:]
        if len(rest):
            j = self.rng.integers(0, self.n + take + 1 + np.arange(len(rest)))
            keep = j < self.cap
            self.sample[j[keep]] = rest[keep]
        self.n += len(x)

    def result(self, shape: tuple[int, ...] | None = None) -> dict:
        """{min, max, mean, std, count, q01..q99}, each value list-shaped like ``shape`` (count is [n])."""
        if self.n == 0:
            return {}
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sumsq / self.n - mean * mean, 0.0))
        q = np.quantile(self.sample[:self.filled], list(QUANTILES.values()), axis=0)
        shape = shape or (len(mean),)

        def fmt(v):
            return np.asarray(v).reshape(shape).tolist()

        out = {"min": fmt(self.min), "max": fmt(self.max), "mean": fmt(mean), "std": fmt(std), "count": [int(self.n)]}
        out.update({name: fmt(q[i]) for i, name in enumerate(QUANTILES)})
        return out


class ImageStats:
    """Per-channel statistics of sampled RGB frames, in [0, 1], LeRobot's (3, 1, 1) layout."""

    def __init__(self, max_side: int = 150, sample_rows: int = 100_000):
        self.max_side = max_side
        self.stats = RunningStats(sample_rows=sample_rows)

    def add(self, rgb: np.ndarray) -> None:
        import cv2

        h, w = rgb.shape[:2]
        s = max(1, int(np.ceil(max(h, w) / self.max_side)))
        small = rgb if s == 1 else cv2.resize(rgb, (w // s, h // s), interpolation=cv2.INTER_AREA)
        self.stats.add(small.reshape(-1, 3).astype(np.float64) / 255.0)

    def result(self) -> dict:
        r = self.stats.result((3, 1, 1))
        if r:
            r["count"] = [int(self.stats.n)]
        return r
