"""`e2data stats`: exact moments, KLL quantiles within their stated bound (merged shards included),
storage keyed to the episode set, and stale statistics never reused."""

from __future__ import annotations

import json

import numpy as np
import pytest
from curation_fixtures import synthetic_store
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.curation import sketch, stats
from e2data.curation.select import select_episodes

runner = CliRunner()


def _rank(values: np.ndarray, v: float) -> tuple[float, float]:
    """The range of normalised ranks that the value v has in ``values`` (ties span a range)."""
    s = np.sort(values)
    return np.searchsorted(s, v, side="left") / len(s), np.searchsorted(s, v, side="right") / len(s)


def _within_bound(values: np.ndarray, summary: dict, dim: int, eps: float) -> None:
    for q, name in zip(sketch.QUANTILES, sketch.QUANTILE_NAMES):
        lo, hi = _rank(values, np.float32(summary[name][dim]))
        assert lo - eps <= q <= hi + eps, (name, q, lo, hi, eps)


def test_merged_shards_equal_the_single_pass_within_the_sketch_bound():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 1, (60_000, 3)), rng.exponential(2.0, (60_000, 3))]) * [1, 10, 0.01]
    x[rng.random(x.shape) < 0.05] = np.nan  # masked entries are not values
    single = sketch.FieldStats(3)
    single.update(x)
    shards = [sketch.FieldStats(3) for _ in range(4)]
    for i, part in enumerate(np.array_split(x, 7)):
        shards[i % 4].update(part)
    # ship partial results the way workers do (state dicts, sketches as bytes), then merge
    merged = sketch.FieldStats.from_state(shards[0].to_state())
    for s in shards[1:]:
        merged.merge(sketch.FieldStats.from_state(s.to_state()))
    eps = sketch.rank_error()
    assert 0.005 < eps < 0.008  # k = 400: 0.68 %
    a, b = single.summary(), merged.summary()
    assert a["count"] == b["count"] == [int(np.isfinite(x[:, d]).sum()) for d in range(3)]
    for d in range(3):
        v = x[:, d][np.isfinite(x[:, d])]
        for s in (a, b):  # moments are exact, whatever the sharding
            assert s["mean"][d] == pytest.approx(v.mean(), rel=1e-9, abs=1e-12)
            assert s["std"][d] == pytest.approx(v.std(), rel=1e-9)
            assert s["min"][d] == v.min() and s["max"][d] == v.max()
        _within_bound(v, a, d, eps)
        _within_bound(v, b, d, eps)
        for name in sketch.QUANTILE_NAMES:  # single pass and merge agree within twice the bound
            ra, rb = _rank(v, np.float32(a[name][d])), _rank(v, np.float32(b[name][d]))
            assert abs(ra[0] - rb[0]) <= 2 * eps


def test_store_statistics_match_the_targets(tmp_path):
    s = e2data.open_store(synthetic_store(tmp_path / "s.zarr", n=6))
    idx = list(range(len(s)))
    whole = stats.accumulate([s.episode(i) for i in idx], "ours", 4, image_frames=1)
    halves = stats.accumulate([s.episode(i) for i in idx[:3]], "ours", 4, image_frames=1)
    halves.merge(stats.accumulate([s.episode(i) for i in idx[3:]], "ours", 4, image_frames=1))
    ys, ees = [], []
    for i in idx:
        ep = s.episode(i)
        for c in ep.cameras:
            y, m = stats.target_chunks(ep, c, "ours", 4)
            np.testing.assert_array_equal(y, ep.cameras[c].targets[:, :4])  # stored targets are the 'ours' chunk
            ys.append(np.where(m[..., None], y, np.nan))
        ees.append(ep.ee_pose[:, :3, 3])
    y = np.concatenate(ys)
    for acc in (whole, halves):
        f = acc.fields["targets/step"].summary()
        np.testing.assert_allclose(
            np.array(f["mean"]), np.nanmean(y.reshape(len(y), 40).astype(np.float64), axis=0), rtol=1e-6, atol=1e-9
        )
        pooled = acc.fields["targets/pooled"].summary()
        assert pooled["count"] == [int(np.isfinite(y[..., j]).sum()) for j in range(10)]
        e = acc.fields["ee_translation"].summary()
        np.testing.assert_allclose(e["mean"], np.concatenate(ees).mean(0), rtol=1e-9)
        assert acc.fields["joints/7"].dims == 7 and acc.fields["image"].dims == 3
    # another action space is computed from the poses, not read from the stored targets
    be = stats.accumulate([s.episode(0)], "be", 4, image_frames=0).fields["targets/pooled"].summary()
    ee = s.episode(0).ee_pose[:, :3, 3]
    future = [ee[t + k] for t in range(len(ee)) for k in range(1, 5) if t + k < len(ee)]
    assert be["mean"][:3] == pytest.approx(list(np.mean(future, axis=0)), rel=1e-5)


def test_stored_keyed_and_stale(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=5)
    res = runner.invoke(app, ["stats", "--store", str(path), "--horizon", "4", "--json"])
    assert res.exit_code == 0, res.output
    entry = json.loads(res.stdout)
    assert entry["note"].startswith("computed") and entry["descriptor"]["count"] == 5
    assert entry["sketch"]["rank_error"] == pytest.approx(sketch.rank_error())
    assert len(entry["fields"]["targets/step"]["q50"]) == 40 and entry["descriptor"]["calibration"] == "source"
    from e2data.targets import COMPONENTS  # the dimensions are named by the target layout's one owner

    assert entry["dims"]["targets/pooled"] == list(COMPONENTS)
    assert entry["dims"]["targets/step"] == [f"k{k}.{c}" for k in range(1, 5) for c in COMPONENTS]
    res = runner.invoke(app, ["stats", "--store", str(path), "--horizon", "4", "--json"])
    assert json.loads(res.stdout)["note"].startswith("stored statistics are up to date")
    got = stats.for_training(str(path), "ours", 4, split=None)
    assert got is not None and got[0].shape == (4, 10)
    np.testing.assert_allclose(got[0].ravel(), entry["fields"]["targets/step"]["mean"], rtol=1e-6)
    assert stats.for_training(str(path), "ours", 8, split=None) is None  # another horizon: nothing stored
    assert stats.for_training(str(path), "be", 4, split=None) is None
    # the store grows: the stored entry is stale, never used, and recomputed by the next `stats`
    synthetic_store(path, n=2, run_input="more", seed0=10)
    s = e2data.open_store(path)
    assert stats.lookup(s, select_episodes(s), "ours", 4)[1] == "stale"
    assert stats.for_training(str(path), "ours", 4, split=None) is None
    res = runner.invoke(app, ["stats", "--store", str(path), "--horizon", "4", "--json"])
    e2 = json.loads(res.stdout)
    assert "stale" in e2["note"] and e2["descriptor"]["count"] == 7
    assert [e["id"] for e in stats.stored(e2data.open_store(path))] == [e2["id"]]  # the stale entry is replaced
    res = runner.invoke(app, ["stats", "--store", str(path), "--horizon", "4", "--where", "success"])
    assert res.exit_code == 0 and "confidence" in res.output
    assert len(stats.stored(e2data.open_store(path))) == 2
    res = runner.invoke(app, ["stats", "--store", str(path), "--action-space", "nope"])
    assert res.exit_code == 1 and "--action-space 'nope'" in res.output


def test_dask_workers_merge_to_the_same_statistics(tmp_path):
    pytest.importorskip("dask.distributed")
    s = e2data.open_store(synthetic_store(tmp_path / "s.zarr", n=6))
    idx = list(range(len(s)))
    local = stats.compute(s, idx, "ours", 4, image_frames=1)
    sharded = stats.compute(s, idx, "ours", 4, image_frames=1, workers=2, shards=3)
    for name in ("targets/step", "ee_translation", "image"):
        a, b = local.fields[name].summary(), sharded.fields[name].summary()
        assert a["count"] == b["count"]
        np.testing.assert_allclose(a["mean"], b["mean"], rtol=1e-9)
        np.testing.assert_allclose(a["std"], b["std"], rtol=1e-9)
