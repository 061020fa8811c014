"""Curation on stores from real sources: Meta-world (MuJoCo renders) and DROID (RLDS written by
tensorflow-datasets in DROID's feature spec, converted by the DROID converter with its calibration release).

The README's worked example end to end: merge, drop uncalibrated and failed episodes, split, stats, the
loader; then a curated copy with upright, resized cameras whose geometry still projects correctly."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import make_metaworld_store
from curation_fixtures import droid_store
from typer.testing import CliRunner

import e2data
from e2data import geometry as geom
from e2data.cli import app
from e2data.curation import sql, stats
from e2data.curation.select import select_episodes
from e2data.validate import validate_store

runner = CliRunner()


@pytest.fixture(scope="module")
def droid(tmp_path_factory):
    pytest.importorskip(
        "tensorflow_datasets", reason="the DROID fixture is written by tensorflow-datasets (the droid extra)"
    )
    return droid_store(tmp_path_factory.mktemp("droid"))


def test_table_on_meta_world(metaworld_store):
    mw = e2data.open_store(metaworld_store)
    cols, rows = sql.query(
        mw, "SELECT source, robot, count(*), bool_and(calibrated), min(length) FROM episodes GROUP BY ALL"
    )
    assert rows == [("metaworld", mw.episode(0).robot, len(mw), True, min(len(e) for e in mw))]
    assert select_episodes(mw, where="task = 'reach-v3' AND meta_seed IS NOT NULL") == list(range(len(mw)))
    cols, rows = sql.query(
        mw,
        "SELECT camera, min(ee_visible) FROM geometry WHERE camera IN ('corner', 'corner2') "
        "GROUP BY ALL ORDER BY camera",
    )
    assert [r[0] for r in rows] == ["corner", "corner2"] and all(r[1] > 0.9 for r in rows)


@pytest.fixture(scope="module")
def maniskill(tmp_path_factory):
    """The ManiSkill converter's store of a ManiSkill3 RecordEpisode .h5 fixture (3 episodes, one failed)."""
    import maniskill_fixtures

    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    root = tmp_path_factory.mktemp("maniskill")
    maniskill_fixtures.write_h5(
        root / "in" / "PickCube-v1" / "motionplanning" / "trajectory.rgbd.pd_ee_delta_pose.physx_cpu.h5",
        episodes=3,
        T=12,
        successes=[True, False, True],
    )
    report = run_conversion(make_converter("maniskill", input=str(root / "in")), str(root / "maniskill.zarr"))
    assert report.written == 3, report.failed
    return root / "maniskill.zarr"


def test_mixture_worked_example(metaworld_store, droid, maniskill, tmp_path):
    """The README's worked example, command for command (a shorter horizon and a tiny training run)."""
    mix = tmp_path / "mix.zarr"
    res = runner.invoke(app, ["merge", "--out", str(mix), str(droid), str(maniskill), str(metaworld_store), "--json"])
    assert res.exit_code == 0, res.output
    m = e2data.open_store(mix)
    inputs = [e2data.open_store(p) for p in (droid, maniskill, metaworld_store)]
    assert len(m) == sum(len(s) for s in inputs)
    assert len(validate_store(m)) == sum(len(validate_store(s)) for s in inputs)
    res = runner.invoke(
        app,
        [
            "query",
            "--store",
            str(mix),
            "--json",
            "SELECT source, count(*) AS n, avg(length) AS steps, bool_and(calibrated) AS calibrated "
            "FROM episodes GROUP BY ALL ORDER BY source",
        ],
    )
    assert res.exit_code == 0, res.output
    assert [(r["source"], r["n"], r["calibrated"]) for r in json.loads(res.stdout)] == [
        ("droid", len(inputs[0]), False),
        ("maniskill", 3, True),
        ("metaworld", len(inputs[2]), True),
    ]
    # the DROID fixture has a failed episode and one whose second exterior camera has no extrinsics
    bad = select_episodes(m, where="NOT calibrated OR success IS NOT TRUE")
    assert {m.episode(i).source_id for i in bad} >= {e.source_id for s in inputs[:2] for e in s if e.success is False}
    assert any(not c.calibrated for i in bad for c in m.episode(i).cameras.values())
    res = runner.invoke(
        app, ["delete", "--store", str(mix), "--where", "NOT calibrated OR success IS NOT TRUE", "--json"]
    )
    assert res.exit_code == 0 and json.loads(res.stdout)["deleted"] == len(bad)
    m = e2data.open_store(mix)
    assert all(ep.success and all(c.calibrated for c in ep.cameras.values()) for ep in m)
    assert {ep.source for ep in m} == {"droid", "maniskill", "metaworld"}
    res = runner.invoke(
        app, ["split", "--store", str(mix), "--val", "0.05", "--test", "0.05", "--by", "task", "--json"]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["stats", "--store", str(mix), "--split", "train", "--horizon", "4", "--json"])
    assert res.exit_code == 0, res.output
    entry = json.loads(res.stdout)
    n_train = len(select_episodes(e2data.open_store(mix), split="train"))
    assert entry["descriptor"]["count"] == n_train and entry["fields"]["targets/pooled"]["count"][0] > 0
    got = stats.for_training(str(mix), "ours", 4, split="train")
    assert got is not None and np.isfinite(got[0]).all()
    pytest.importorskip("torch")
    res = runner.invoke(
        app,
        [
            "train",
            "--store",
            str(mix),
            "--split",
            "train",
            "--out",
            str(tmp_path / "run"),
            "--horizon",
            "4",
            "--steps",
            "2",
            "--batch-size",
            "2",
            "--image-size",
            "16",
            "--hidden",
            "16",
            "--threads",
            "1",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout[res.stdout.index("{") :])
    assert summary["step"] == 2 and summary["normalisation"].startswith(f"stored statistics {entry['id']}")


def test_meta_world_corner_cameras_upright_and_resized(metaworld_store, tmp_path):
    """curate --upright turns a --no-upright Meta-world store's corner cameras like the converter's default does."""
    raw = tmp_path / "raw.zarr"
    make_metaworld_store(raw, episodes=1, cameras=("corner", "corner2", "gripperPOV"), max_steps=8, upright=False)
    ep = e2data.open_store(raw).episode(0)
    assert geom.upside_down(ep.cameras["corner"].pose) and geom.upside_down(ep.cameras["corner2"].pose)
    assert not geom.upside_down(ep.cameras["gripperPOV"].pose)
    out = tmp_path / "upright.zarr"
    res = runner.invoke(
        app, ["curate", "--store", str(raw), "--out", str(out), "--upright", "--resize", "48", "--where", "index = 0"]
    )
    assert res.exit_code == 0, res.output
    new = e2data.open_store(out).episode(0)
    assert new.metadata["upright"] == ["corner", "corner2"] and validate_store(e2data.open_store(out)) == []
    for name in ("corner", "corner2"):
        a, b = ep.cameras[name], new.cameras[name]
        assert (
            (b.width, b.height) == (48, 48)
            and "upright" in b.calibration
            and b.calibration["resized"]["from"] == [64, 64]
        )
        assert not geom.upside_down(b.pose) and np.linalg.det(b.pose[:, :3, :3]).min() > 0.999
        uv_a, _ = geom.project(a.K, a.pose, ep.ee_pose[:, :3, 3])
        uv_b, _ = geom.project(b.K, b.pose, ep.ee_pose[:, :3, 3])
        s = 48 / 64  # rotated then scaled, pixel-centre exact
        np.testing.assert_allclose(uv_b, ((63 - uv_a) + 0.5) * s - 0.5, atol=1e-9)
        import cv2

        ref = cv2.resize(a.frame(5)[::-1, ::-1], (48, 48), interpolation=cv2.INTER_AREA).astype(float)
        assert np.abs(b.frame(5).astype(float) - ref).mean() < 4.0  # the same image, turned (JPEG noise only)
    np.testing.assert_array_equal(new.cameras["gripperPOV"].pose, ep.cameras["gripperPOV"].pose)
    # the converter's default already stores them upright: --upright finds nothing to turn there
    default = e2data.open_store(metaworld_store).episode(0)
    np.testing.assert_allclose(new.cameras["corner"].pose, default.cameras["corner"].pose[:8], atol=1e-12)
    assert not any(geom.upside_down(c.pose) for c in default.cameras.values())


def test_trim_idle_on_droid(droid, tmp_path):
    d = e2data.open_store(droid)
    out = tmp_path / "trimmed.zarr"
    res = runner.invoke(app, ["curate", "--store", str(droid), "--out", str(out), "--trim-idle"])
    assert res.exit_code in (0, 3), res.output  # short fixture episodes without 16 moving steps are reported, skipped
    t = e2data.open_store(out)
    for ep in t:
        src = next(e for e in d if e.source_id == ep.source_id)
        rule = ep.metadata["trim_idle"]["rule"]
        if isinstance(src.metadata.get("keep_ranges"), list):
            assert rule.startswith("source keep_ranges") and len(ep) == len(src)  # DROID's own ranges win
        else:
            assert len(ep) == len(src) - ep.metadata["trim_idle"]["removed"]
    assert validate_store(t) == []
