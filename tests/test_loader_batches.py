"""The training loader's batches (learning/collate.py, sampling.make_loader) on the real Meta-world fixture
store: exactly torch's default_collate of the same samples, in one shared-memory segment per worker batch."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from torch.utils.data import default_collate  # noqa: E402

from e2data.learning.collate import collate  # noqa: E402
from e2data.learning.dataset import DataConfig, StoreDataset  # noqa: E402
from e2data.learning.sampling import MixtureSampler, make_loader  # noqa: E402

torch.set_num_threads(1)


def _dataset(store, **kw):
    config = dict(stores=[str(store)], image_size=32, horizon=8, val_fraction=0.0)
    config.update(kw)
    return StoreDataset(DataConfig(**config), "all")


def _assert_same_batch(a: dict, b: dict):
    assert list(a) == list(b)
    for key, value in a.items():
        if isinstance(value, torch.Tensor):
            assert value.dtype == b[key].dtype and value.shape == b[key].shape, key
            assert torch.equal(value, b[key]), key
        else:
            assert value == b[key], key


@pytest.mark.parametrize(
    "config",
    [
        dict(cameras=["corner", "corner2", "gripperPOV"]),
        dict(cameras=None, max_cameras=4, image_size=24, action_space="ee", horizon=40),
    ],
)
def test_collate_is_default_collate_in_one_buffer(metaworld_store, config):
    """Same keys, order, dtypes, shapes and values as default_collate, with padded cameras and computed
    (not cached) targets too; every tensor of the batch is a view of one storage."""
    ds = _dataset(metaworld_store, **config)
    samples = ds.__getitems__(list(MixtureSampler(ds, seed=4, num_samples=10)))
    batch = collate(samples)
    _assert_same_batch(default_collate(samples), batch)
    tensors = [v for v in batch.values() if isinstance(v, torch.Tensor)]
    assert len(tensors) == 15 and len({t.untyped_storage().data_ptr() for t in tensors}) == 1
    assert not batch["camera_mask"].all() if config.get("max_cameras") == 4 else batch["camera_mask"].all()


def test_worker_batches_are_one_shared_segment_and_match_single_process(metaworld_store):
    ds = _dataset(metaworld_store, cameras=["corner", "gripperPOV"])
    single = list(make_loader(ds, 6, workers=0, seed=2, num_samples=24))
    multi = list(make_loader(ds, 6, workers=2, seed=2, num_samples=24))
    assert len(single) == len(multi) == 4
    for a, b in zip(single, multi):
        _assert_same_batch(a, b)
        storages = {v.untyped_storage().data_ptr() for v in b.values() if isinstance(v, torch.Tensor)}
        assert len(storages) == 1 and b["images"].is_shared()


def test_fixed_indices_give_those_evaluation_samples_in_order(metaworld_store):
    ds = _dataset(metaworld_store, cameras=["corner2", "corner"])
    indices = [40, 3, 17, 3, 60]
    (batch,) = list(make_loader(ds, 5, indices=indices))
    _assert_same_batch(default_collate([ds[i] for i in indices]), batch)
    assert batch["index"].tolist() == indices and set(batch["ref_camera"]) == {"corner2"}


def test_steps_per_episode_groups_draws_and_keeps_every_step_equally_likely(metaworld_store):
    """Groups of k consecutive draws share an episode; every step of the store stays equally likely (the
    episode is drawn in proportion to its samples); the stream is deterministic and resumes at any draw;
    k = 1 is the independent stream."""
    import numpy as np

    ds = _dataset(metaworld_store, cameras=["corner"], steps_per_episode=4)
    n = len(ds)
    assert len(ds.index) == 2
    draws = list(MixtureSampler(ds, seed=3, num_samples=40000))
    episodes = np.searchsorted(ds.index.offsets, [i for i, _ in draws], side="right") - 1
    assert all(len(set(episodes[g : g + 4].tolist())) == 1 for g in range(0, 40000, 4))
    counts = np.bincount([i for i, _ in draws], minlength=n)
    expected = 40000 / n
    assert counts.min() > 0 and np.abs(counts - expected).max() < 5 * np.sqrt(expected)  # ~uniform over steps
    frac_first = np.mean(episodes == 0)
    assert abs(frac_first - (ds.index.offsets[1] / n)) < 0.02  # episodes in proportion to their samples
    assert draws[4094:4200] == list(MixtureSampler(ds, seed=3, start=4094, num_samples=106))
    assert [s for _, s in draws[:8]] == list(range(8))
    independent = _dataset(metaworld_store, cameras=["corner"])
    singles = (
        np.searchsorted(
            ds.index.offsets, [i for i, _ in MixtureSampler(independent, seed=3, num_samples=400)], side="right"
        )
        - 1
    )
    assert not all(len(set(singles[g : g + 4].tolist())) == 1 for g in range(0, 400, 4))
