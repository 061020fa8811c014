"""Drawing training samples: the mixture stream of ``(index, sample_seed)`` pairs and the DataLoader.

``MixtureSampler`` chooses the store with the mixture weights and the step uniformly within it; the
sample seed drives camera shuffling (the reference camera is random per sample) and prompt choice in
``StoreDataset.__getitem__``. ``make_loader`` batches with ``collate.collate``: ``default_collate``'s
result (arrays -> stacked tensors, strings -> lists) with all of a batch's tensors in one buffer, so that a
worker sends one shared-memory segment per batch.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from ..errors import E2DataError
from .collate import collate
from .dataset import StoreDataset


class MixtureSampler:
    """Infinite (or ``num_samples``-long) deterministic stream of ``(index, sample_seed)`` pairs.

    Each draw picks store d with probability w_d / sum(w) (the paper's DROID : ManiSkill : Meta-world =
    10 : 1 : 1 mixing), then a step uniformly among that store's samples. Draw n depends only on
    (seed, n), so ``start=n`` resumes the stream exactly.

    With ``steps_per_episode`` k > 1 (``DataConfig.steps_per_episode``) the draws come in groups of k
    consecutive ones from one episode: a group picks the store as above and an episode with probability
    proportional to its samples (the episode of a uniformly drawn sample of that store), then k steps
    uniformly within it, so every step of a store is still equally likely; a worker then loads one episode
    per k samples, not one per sample, when the store is much larger than its episode cache (an episode
    load costs several samples' CPU).
    """

    BLOCK = 4096

    def __init__(
        self,
        dataset: StoreDataset,
        seed: int = 0,
        start: int = 0,
        num_samples: int | None = None,
        weights: Sequence[float] | None = None,
    ):
        self.ranges = [r for r in dataset.store_ranges]
        w = np.array(
            weights if weights is not None else (dataset.config.weights or [1.0] * len(self.ranges)), dtype=np.float64
        )
        w = np.where(np.array([b > a for a, b in self.ranges]), w, 0.0)
        if w.sum() <= 0:
            raise E2DataError("the mixture has no samples: every store with a positive weight is empty in this split")
        self.p = w / w.sum()
        self.seed, self.start, self.num_samples = int(seed), int(start), num_samples
        self.steps_per_episode = k = int(dataset.config.steps_per_episode)
        self.block_size = self.BLOCK if k == 1 else max(1, self.BLOCK // k) * k
        self.offsets = dataset.index.offsets

    def _draw(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` draws: a store by the mixture weights, then a sample uniformly among its samples -> (the
        samples' indices, their stores)."""
        d = rng.choice(len(self.p), size=n, p=self.p)
        lo = np.array([self.ranges[j][0] for j in d])
        hi = np.array([self.ranges[j][1] for j in d])
        idx = lo + (rng.random(n) * (hi - lo)).astype(np.int64)
        return np.minimum(idx, hi - 1), d

    def _block(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        k = self.steps_per_episode
        if k == 1:
            return self._draw(np.random.default_rng([self.seed, 7, b]), self.BLOCK)
        # a block of whole groups of k draws from one episode each (block_size draws: BLOCK rounded to k)
        rng = np.random.default_rng([self.seed, 11, k, b])
        groups = self.block_size // k
        sample, d = self._draw(rng, groups)
        episode = np.searchsorted(self.offsets, sample, side="right") - 1
        first, end = self.offsets[episode][:, None], self.offsets[episode + 1][:, None]
        steps = np.minimum(first + (rng.random((groups, k)) * (end - first)).astype(np.int64), end - 1)
        return steps.reshape(-1), np.repeat(d, k)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        n = self.start
        stop = None if self.num_samples is None else self.start + self.num_samples
        while stop is None or n < stop:
            b, off = divmod(n, self.block_size)
            idx, _ = self._block(b)
            for j in range(off, self.block_size):
                if stop is not None and n >= stop:
                    return
                yield int(idx[j]), n
                n += 1

    def __len__(self) -> int:
        if self.num_samples is None:
            raise TypeError("infinite sampler")
        return self.num_samples


def make_loader(
    dataset: StoreDataset,
    batch_size: int,
    workers: int = 0,
    seed: int = 0,
    start: int = 0,
    num_samples: int | None = None,
    shuffle: bool = True,
    indices: Sequence[int] | None = None,
):
    """A DataLoader over ``dataset``: mixture sampling with camera shuffling (``shuffle``) or the
    deterministic evaluation samples: ``indices`` in that order, else 0, 1, 2, ... of ``num_samples``.
    Workers persist across passes (each opens the stores and fills its episode cache once)."""
    import torch
    from torch.utils.data import DataLoader

    if indices is not None:
        sampler = [int(i) for i in indices]
    elif shuffle:
        sampler = MixtureSampler(dataset, seed=seed, start=start, num_samples=num_samples)
    else:
        n = len(dataset) if num_samples is None else min(num_samples, len(dataset))
        sampler = range(n)
    kw = {}
    if workers > 0:
        kw = dict(persistent_workers=True, prefetch_factor=4)
        dataset.before_fork()
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        collate_fn=collate,
        pin_memory=torch.cuda.is_available(),
        **kw,
    )
