"""Mergeable per-dimension statistics: exact count/mean/std/min/max and KLL quantile sketches.

Moments merge exactly (Chan et al.'s parallel update of mean and M2, in float64). Quantiles come from
Apache DataSketches' KLL sketch (``vector_of_kll_floats_sketches``, one sketch per dimension, k = 400):
a returned q-quantile has a true rank within ``rank_error`` (0.68 % for k = 400, DataSketches'
``get_normalized_rank_error(k, False)``, a bound that holds with 99 % confidence) of q, for one sketch or
any merge of sketches, so shards and Dask workers compute partial statistics that merge into global ones.
NaN entries are not values (masked targets, absent fields).
"""

from __future__ import annotations

import numpy as np

SKETCH_K = 400
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_NAMES = ("q01", "q10", "q50", "q90", "q99")


def _datasketches():
    try:
        import datasketches
    except ImportError:
        from ..errors import E2DataError

        raise E2DataError("statistics need Apache DataSketches: pip install 'e2data[curate]'") from None
    return datasketches


def rank_error(k: int = SKETCH_K) -> float:
    """The normalised rank error of a single-quantile query (99 % confidence)."""
    return float(_datasketches().kll_floats_sketch.get_normalized_rank_error(k, False))


class FieldStats:
    """Statistics of one field with ``dims`` dimensions, updated with (n, dims) arrays."""

    def __init__(self, dims: int, k: int = SKETCH_K):
        self.dims, self.k = int(dims), int(k)
        self.count = np.zeros(self.dims, dtype=np.int64)
        self.mean = np.zeros(self.dims)
        self.m2 = np.zeros(self.dims)
        self.min = np.full(self.dims, np.inf)
        self.max = np.full(self.dims, -np.inf)
        self.sketch = _datasketches().vector_of_kll_floats_sketches(self.k, self.dims)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.dims)
        if not len(x):
            return
        valid = np.isfinite(x)
        n = valid.sum(axis=0)
        if not n.any():
            return
        xs = np.where(valid, x, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_b = np.where(n > 0, xs.sum(axis=0) / np.maximum(n, 1), 0.0)
            m2_b = (np.where(valid, x - mean_b, 0.0) ** 2).sum(axis=0)
        self._combine(n, mean_b, m2_b)
        self.min = np.minimum(self.min, np.where(valid, x, np.inf).min(axis=0))
        self.max = np.maximum(self.max, np.where(valid, x, -np.inf).max(axis=0))
        self.sketch.update(np.ascontiguousarray(np.where(valid, x, np.nan), dtype=np.float32))

    def _combine(self, n_b, mean_b, m2_b) -> None:
        n_a = self.count
        n = n_a + n_b
        safe = np.maximum(n, 1)
        delta = mean_b - self.mean
        self.mean = np.where(n > 0, self.mean + delta * n_b / safe, 0.0)
        self.m2 = self.m2 + m2_b + delta**2 * n_a * n_b / safe
        self.count = n

    def merge(self, other: FieldStats) -> FieldStats:
        if other.dims != self.dims or other.k != self.k:
            raise ValueError(
                f"cannot merge statistics of {other.dims} dims (k={other.k}) into {self.dims} (k={self.k})"
            )
        self._combine(other.count, other.mean, other.m2)
        self.min, self.max = np.minimum(self.min, other.min), np.maximum(self.max, other.max)
        self.sketch.merge(other.sketch)
        return self

    def summary(self) -> dict:
        """count, mean, std (population), min, max and q01..q99 per dimension (None where count is 0)."""
        has = self.count > 0
        std = np.sqrt(np.where(has, self.m2 / np.maximum(self.count, 1), 0.0))
        out = {"count": self.count.tolist()}

        def col(v):
            return [float(x) if h else None for x, h in zip(v, has)]

        out.update(mean=col(self.mean), std=col(std), min=col(self.min), max=col(self.max))
        qs = np.zeros((self.dims, len(QUANTILES)))
        if has.any():  # DataSketches refuses to query an empty sketch
            nonempty = np.flatnonzero(has)
            qs[nonempty] = np.asarray(self.sketch.get_quantiles(list(QUANTILES), nonempty.tolist())).reshape(
                len(nonempty), len(QUANTILES)
            )
        for j, name in enumerate(QUANTILE_NAMES):
            out[name] = col(qs[:, j])
        return out

    # ------------------------------------------------------------------ transport (no pickle of sketches)
    def to_state(self) -> dict:
        return {
            "dims": self.dims,
            "k": self.k,
            "count": self.count,
            "mean": self.mean,
            "m2": self.m2,
            "min": self.min,
            "max": self.max,
            "sketches": list(self.sketch.serialize()),
        }

    @classmethod
    def from_state(cls, state: dict) -> FieldStats:
        f = cls(state["dims"], state["k"])
        f.count, f.mean, f.m2 = np.asarray(state["count"]), np.asarray(state["mean"]), np.asarray(state["m2"])
        f.min, f.max = np.asarray(state["min"]), np.asarray(state["max"])
        for i, b in enumerate(state["sketches"]):
            f.sketch.deserialize(bytes(b), i)
        return f


class Accumulator:
    """Named ``FieldStats``; a shard's partial result, mergeable with other shards'."""

    def __init__(self, k: int = SKETCH_K):
        self.k = k
        self.fields: dict[str, FieldStats] = {}

    def update(self, name: str, x: np.ndarray) -> None:
        x = np.asarray(x)
        dims = int(np.prod(x.shape[1:])) if x.ndim > 1 else 1
        f = self.fields.get(name)
        if f is None:
            f = self.fields[name] = FieldStats(dims, self.k)
        f.update(x.reshape(len(x), dims))

    def merge(self, other: Accumulator) -> Accumulator:
        for name, f in other.fields.items():
            if name in self.fields:
                self.fields[name].merge(f)
            else:
                self.fields[name] = FieldStats.from_state(f.to_state())
        return self

    def to_state(self) -> dict:
        return {"k": self.k, "fields": {n: f.to_state() for n, f in self.fields.items()}}

    @classmethod
    def from_state(cls, state: dict) -> Accumulator:
        a = cls(state["k"])
        a.fields = {n: FieldStats.from_state(s) for n, s in state["fields"].items()}
        return a
