"""Unknown camera geometry is first-class: the real BridgeData V2 copy (tests/data, no camera calibration
published) converted with the shipped `bridge` spec. Its cameras' targets are masked, `info` and `validate`
count them (not as failures), `view` draws none of their targets, `train` skips them (and says so) unless
--include-uncalibrated, and a calibration version in force makes exactly the cameras it covers valid. The
SfM path (uncalibrated -> `e2data calibrate run` -> valid targets that match the true geometry -> a training
step) runs on the rendered scene in test_calibrate.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("tensorflow_datasets")

import e2data  # noqa: E402
from e2data import geometry, targets  # noqa: E402
from e2data.cli import app  # noqa: E402
from e2data.curation import stats  # noqa: E402
from e2data.errors import E2DataError  # noqa: E402
from e2data.learning.dataset import DataConfig, StoreDataset  # noqa: E402
from e2data.store import calibrations  # noqa: E402
from e2data.viewer import overlay  # noqa: E402

BRIDGE = Path(__file__).parent / "data" / "bridge_dataset" / "1.0.0"
CAMERAS = ("image_0", "image_1", "image_2")
N = 4  # episodes converted
runner = CliRunner()


@pytest.fixture(scope="module")
def bridge_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("uncalibrated") / "bridge.zarr"
    res = runner.invoke(
        app, ["convert", "rlds", "--input", str(BRIDGE), "--spec", "bridge", "--items", f"0:{N}", "--out", str(path)]
    )
    assert res.exit_code == 0, res.output
    return path


def test_camera_mask_follows_calibration():
    horizon = targets.future_indices(5, targets.TargetSpec(horizon=3))[1]
    assert horizon.any() and not horizon.all()
    assert np.array_equal(targets.camera_mask(horizon, True), horizon)
    assert not targets.camera_mask(horizon, False).any()


def test_uncalibrated_targets_are_masked_counted_and_not_failures(bridge_store):
    s = e2data.open_store(bridge_store)
    assert len(s) == N
    for ep in s:
        assert ep.horizon_mask.any()  # the horizon mask itself is the usual one
        for c in CAMERAS:
            cam = ep.cameras[c]
            assert not cam.calibrated and cam.targets_mask.shape == ep.horizon_mask.shape and not cam.targets_mask.any()
            assert not ep.targets_mask[c].any()  # the episode's mask is the cameras' (the README's Python example)
            assert (
                not stats.target_chunks(ep, c, "ours", 8)[1].any() and not stats.target_chunks(ep, c, "be", 8)[1].any()
            )
            assert not overlay.camera_overlay(ep, cam).tgt_valid.any()  # `view` draws no targets for it
    info = runner.invoke(app, ["info", "--store", str(bridge_store), "--json"])
    assert info.exit_code == 0 and json.loads(info.stdout)["uncalibrated"] == {c: N for c in CAMERAS}
    text = runner.invoke(app, ["info", "--store", str(bridge_store)])
    assert f"image_0 ({N} of {N} episodes)" in text.stdout and "targets masked" in text.stdout
    val = runner.invoke(app, ["validate", "--store", str(bridge_store), "--json"])
    assert val.exit_code == 0, val.output
    summary = json.loads(val.stdout)
    assert summary["failures"] == [] and summary["uncalibrated"] == {c: N for c in CAMERAS}
    val = runner.invoke(app, ["validate", "--store", str(bridge_store)])
    text = " ".join(val.stdout.split())
    assert val.exit_code == 0 and f"image_0 in {N} episodes" in text and f"{N} episodes valid" in text, val.stdout


def test_training_refuses_a_store_with_nothing_calibrated_unless_asked(bridge_store, tmp_path):
    res = runner.invoke(app, ["train", "--store", str(bridge_store), "--out", str(tmp_path / "run"), "--steps", "1"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    line = res.output.strip().splitlines()[-1]
    assert "no calibrated camera" in line and "e2data calibrate run" in line and "--include-uncalibrated" in line
    config = dict(stores=[str(bridge_store)], horizon=4, image_size=32, val_fraction=0.0)
    with pytest.raises(E2DataError, match="no calibrated camera"):
        StoreDataset(DataConfig(**config))
    ds = StoreDataset(DataConfig(**config, include_uncalibrated=True))
    assert len(ds) == N * 9 and ds.uncalibrated == {"cameras": {}, "episodes": 0, "samples": 0}
    sample = ds[3]
    ep = e2data.open_store(bridge_store).episode(sample["episode"])
    # as stored: with the identity placeholder pose the camera frame is the base frame, so the translation
    # target is the end-effector's displacement in the base frame, p(t+k) - p(t)
    assert np.array_equal(sample["target_mask"], ep.horizon_mask[sample["t"], :4])
    t, future = sample["t"], targets.future_indices(len(ep), targets.TargetSpec(horizon=4), [sample["t"]])[0][0]
    np.testing.assert_allclose(
        sample["target"][:, targets.TRANSLATION], ep.ee_pose[future, :3, 3] - ep.ee_pose[t, :3, 3], atol=1e-5
    )


def test_a_calibration_version_in_force_makes_exactly_its_cameras_valid(bridge_store, tmp_path):
    """A version covering image_0 of episode 0 (here a fixed pose 1 m in front of the base, through the same
    store.calibrations.write_version that `e2data calibrate run --write` calls): that camera's targets become
    valid and equal the targets of the new pose; everything else stays masked and counted; `activate source`
    masks it again."""
    import shutil

    path = tmp_path / "b.zarr"
    shutil.copytree(bridge_store, path)
    ep = e2data.open_store(path).episode(0)
    T_base_cam = geometry.make_pose(
        np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]]).T, [-1.0, 0.0, 0.3]
    )  # looks along +x
    poses = np.repeat(T_base_cam[None], len(ep), axis=0)
    K = np.repeat(ep.cameras["image_0"].K[:1], len(ep), axis=0)
    assert (
        calibrations.write_version(
            str(path), [(ep, {"image_0": {"poses": poses, "K": K, "record": {"method": "test"}}})], {"method": "test"}
        )
        == "v001"
    )
    s = e2data.open_store(path)
    cam = s.episode(0).cameras["image_0"]
    assert cam.calibrated and np.array_equal(cam.targets_mask, s.episode(0).horizon_mask)
    ep0 = s.episode(0)
    want = targets.compute_targets(
        poses,
        ep0.ee_pose,
        targets.gripper_for_targets(ep0.gripper, ep0.gripper_cmd),
        targets.TargetSpec.from_attrs(ep0.target_spec),
    )
    np.testing.assert_allclose(cam.targets, want, atol=1e-5)
    # the placeholder's targets are different numbers: masking them was not cosmetic
    assert (
        np.abs(s.root[f"segments/{ep0.segment}/cameras/image_0/targets"][ep0.entry.start : ep0.entry.stop] - want).max()
        > 0.1
    )
    assert (
        not s.episode(0).cameras["image_1"].targets_mask.any()
        and not s.episode(1).cameras["image_0"].targets_mask.any()
    )
    assert calibrations.camera_counts(s) == {
        "image_0": {"calibrated": 1, "uncalibrated": N - 1},
        **{c: {"calibrated": 0, "uncalibrated": N} for c in CAMERAS[1:]},
    }
    val = json.loads(runner.invoke(app, ["validate", "--store", str(path), "--json"]).stdout)
    assert val["failures"] == [] and val["uncalibrated"] == {"image_0": N - 1, "image_1": N, "image_2": N}
    ds = StoreDataset(DataConfig(stores=[str(path)], horizon=4, image_size=32, val_fraction=0.0))
    assert len(ds) == 9 and ds.locate(0)[0].cameras == ["image_0"]  # episode 0, its calibrated camera only
    assert ds.uncalibrated == {
        "cameras": {"image_0": N - 1, "image_1": N, "image_2": N},
        "episodes": N - 1,
        "samples": (N - 1) * 9,
    }
    assert all(ds[i]["target_mask"].any() for i in range(8))
    assert runner.invoke(app, ["calibrate", "activate", "source", "--store", str(path)]).exit_code == 0
    assert not e2data.open_store(path).episode(0).cameras["image_0"].targets_mask.any()


def test_lerobot_export_never_passes_placeholder_targets_as_numbers(bridge_store, tmp_path):
    """`export lerobot --targets` writes NaN targets for an uncalibrated camera (finite ones only for calibrated
    cameras), keeps them out of meta/stats.json, and refuses an action relative to an uncalibrated camera."""
    pq = pytest.importorskip("pyarrow.parquet")
    out = tmp_path / "bridge_lerobot"
    res = runner.invoke(
        app,
        [
            "export",
            "lerobot",
            "--store",
            str(bridge_store),
            "--out",
            str(out),
            "--video",
            "none",
            "--targets",
            "--action-space",
            "be",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    data = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    for c in CAMERAS:
        values = np.array(data.column(f"targets.{c}").to_pylist(), dtype=np.float64)
        assert values.size and np.isnan(values).all()
    action = np.array(data.column("action").to_pylist(), dtype=np.float64)
    assert np.isfinite(action).all()  # 'be' needs no camera
    meta = json.loads((out / "meta" / "stats.json").read_text())
    assert not any(k.startswith("targets.") for k in meta) and "action" in meta
    ours = runner.invoke(
        app,
        [
            "export",
            "lerobot",
            "--store",
            str(bridge_store),
            "--out",
            str(tmp_path / "ours"),
            "--video",
            "none",
        ],
    )  # the default action space is train's, ours: relative to a camera
    text = " ".join(ours.output.split())
    assert ours.exit_code != 0 and "camera image_0: uncalibrated" in text and "Traceback" not in ours.output
    assert not (tmp_path / "ours").exists()
