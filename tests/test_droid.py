"""DROID converter on real RLDS datasets written by tensorflow-datasets in DROID's feature spec.

The fixtures (tests/droid_fixtures.py) come from known scenes: flange trajectories, camera poses and
intrinsics, with the end-effector drawn into the exterior images and a fixed point drawn into the wrist
images at their true projections (rendered at 1280x720, resized to 320x180 like DROID). The converter is
checked against those numbers and pixels, and end to end through the CLI (validate, kill + resume, shards
from two processes).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("tensorflow_datasets")

sys.path.insert(0, str(Path(__file__).parent))
import droid_fixtures  # noqa: E402

from e2data import (
    geometry,  # noqa: E402
    open_store,  # noqa: E402
)
from e2data.converters import make_converter  # noqa: E402
from e2data.pipeline import run_conversion  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FLOAT32 = 2e-6  # RLDS stores float64 tensors as float32 in tf.Example


def _convert(data, out, **kw):
    sel = kw.pop("episodes", slice(None))
    shard = kw.pop("shard", (0, 1))
    success_only = kw.pop("success_only", False)
    errors = []
    conv = make_converter("droid", input=str(data), **kw)
    report = run_conversion(
        conv, str(out), episodes=sel, shard=shard, success_only=success_only, on_error=lambda k, m: errors.append(m)
    )
    return report, errors


def _by_source(store_path):
    s = open_store(store_path)
    return {s.episode(i).source_id: s.episode(i) for i in range(len(s))}


@pytest.fixture(scope="module")
def droid101(tmp_path_factory):
    root = tmp_path_factory.mktemp("droid101")
    eps = [e.build() for e in droid_fixtures.standard_episodes()]
    data = droid_fixtures.write_droid_rlds(root / "tfds", eps, version="1.0.1", name="droid", num_shards=2)
    release = droid_fixtures.standard_release(root / "release", eps)
    store = root / "store.zarr"
    report, errors = _convert(data, store, calibration_dir=str(release))
    assert report.written == len(eps) and not errors, errors
    return SimpleNamespace(
        root=root,
        data=data,
        release=release,
        eps={e.name: e for e in eps},
        order=eps,
        store=store,
        views=_by_source(store),
    )


def _view(d, name):
    return d.views[d.eps[name].rel_path]


def _kept(ep: droid_fixtures.FixtureEpisode) -> np.ndarray:
    return np.array([t for t in range(ep.T) if not (ep.name == "idle" and 5 <= t < 9)])


# --------------------------------------------------------------------------- robot state
def test_poses_gripper_commands_and_timing(droid101):
    for name, ep in droid101.eps.items():
        v = _view(droid101, name)
        idx = _kept(ep)
        truth = ep.T_base_ee()
        assert len(v) == len(idx)
        np.testing.assert_allclose(v.ee_pose, truth[idx], atol=FLOAT32)
        nxt = np.minimum(np.arange(ep.T) + 1, ep.T - 1)
        np.testing.assert_allclose(v.ee_pose_cmd, truth[nxt][idx], atol=FLOAT32)
        # DROID gripper_position is closure (1 = closed); the store keeps openness.
        np.testing.assert_allclose(v.gripper, 1.0 - ep.grip[idx, 0], atol=1e-6)
        np.testing.assert_allclose(v.gripper_cmd, 1.0 - ep.grip[nxt][idx, 0], atol=1e-6)
        np.testing.assert_allclose(v.joints, ep.joints[idx], atol=1e-6)
        np.testing.assert_allclose(v.timestamps, idx / 15.0)
        assert v.robot == "franka" and v.source == "droid"
        assert v.metadata["file_path"] == ep.file_path and v.metadata["episode_id"] == ep.episode_id
        assert v.metadata["tcp_offset_m"] == 0.0


def test_euler_convention_is_extrinsic_xyz(droid101):
    """A rotation about two axes tells 'xyz' (extrinsic) from 'XYZ' (intrinsic): the stored pose must be the
    extrinsic one, R = Rz(c) Ry(b) Rx(a)."""
    ep = droid101.eps["plain"]
    v = _view(droid101, "plain")
    a, b, c = ep.cart[-1, 3:]
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    np.testing.assert_allclose(v.ee_pose[-1, :3, :3], Rz @ Ry @ Rx, atol=1e-5)
    assert np.abs(v.ee_pose[-1, :3, :3] - Rx @ Ry @ Rz).max() > 1e-2


def test_success_from_path_and_language(droid101):
    assert _view(droid101, "plain").success is True
    fail = _view(droid101, "failure")
    assert fail.success is False
    assert fail.language == ["wipe the table"]  # the two empty instructions are dropped
    assert _view(droid101, "plain").language == list(droid101.eps["plain"].language)


# --------------------------------------------------------------------------- cameras
def _centroid_errors(v, ep, cam_name, colour):
    cam = v.cameras[cam_name]
    errs = []
    for t in range(len(v)):
        target = v.ee_pose[t, :3, 3] if colour == "red" else ep.wrist_target
        uv, z = geometry.project(cam.K[t], cam.pose[t], target)
        if z <= 0 or not (8 < uv[0] < droid_fixtures.W - 8 and 8 < uv[1] < droid_fixtures.H - 8):
            continue
        m = droid_fixtures.marker_centroid(cam.frame(t), colour)
        assert m is not None, f"{ep.name}/{cam_name} step {t}: no marker where the end-effector projects"
        errs.append(float(np.hypot(m[0] - uv[0], m[1] - uv[1])))
    return np.array(errs)


def test_end_effector_projects_onto_its_marker_in_exterior_images(droid101):
    """Extrinsics (camera->base, OpenCV, Euler xyz) and K (scaled pixel-centre exactly from 1280x720) put the
    end-effector on the disc drawn at its true position. A naive K scale (c * 0.25) would be 0.375 px off,
    the noisy metadata of the 'improved' episode several pixels."""
    checked = 0
    for name in ("plain", "improved", "failure", "idle"):
        v, ep = _view(droid101, name), droid101.eps[name]
        for cam_name in ("exterior_image_1_left", "exterior_image_2_left"):
            errs = _centroid_errors(v, ep, cam_name, "red")
            assert len(errs) >= 0.8 * len(v), (name, cam_name, len(errs))
            assert errs.max() < 0.15, (name, cam_name, errs.max())
            checked += len(errs)
    assert checked > 80


def test_improved_calibration_wins_and_serials_sorted(droid101):
    v, ep = _view(droid101, "improved"), droid101.eps["improved"]
    c1, c2 = v.cameras["exterior_image_1_left"], v.cameras["exterior_image_2_left"]
    np.testing.assert_allclose(c1.pose[0], ep.ext_true["ext1"], atol=1e-9)
    np.testing.assert_allclose(c2.pose[0], ep.ext_true["ext2"], atol=1e-9)
    assert c1.calibration["pose"].startswith("cam2base_extrinsics.json")
    assert c2.calibration["pose"].startswith("cam2base_extrinsic_superset.json")
    assert c1.calibration["quality"]["quality_metric"] == 0.93
    # camera_serials.json lists this episode's exterior cameras unsorted; RLDS image 1 is the lower serial.
    assert (
        c1.calibration["serial"] == droid_fixtures.SERIAL_EXT_A
        and c2.calibration["serial"] == droid_fixtures.SERIAL_EXT_B
    )
    # The noisy metadata pose would not project onto the marker.
    noisy = droid_fixtures.from6(ep.ext_meta["ext1"])
    uv, _ = geometry.project(c1.K[0], noisy, v.ee_pose[0, :3, 3])
    m = droid_fixtures.marker_centroid(c1.frame(0))
    assert np.hypot(*(np.array(m) - uv)) > 3.0
    plain = _view(droid101, "plain").cameras["exterior_image_1_left"]
    assert plain.calibration["pose"].startswith("rlds episode_metadata/extrinsics_exterior_cam_1")


def test_wrist_camera_follows_the_hand(droid101):
    for name in ("plain", "improved", "idle"):
        v, ep = _view(droid101, name), droid101.eps[name]
        cam = v.cameras["wrist_image_left"]
        assert cam.wrist and cam.calibrated
        truth = ep.T_base_ee()[_kept(ep)] @ droid_fixtures.T_EE_WRIST
        np.testing.assert_allclose(cam.pose, truth, atol=1e-5)
        np.testing.assert_allclose(np.array(cam.calibration["T_flange_cam"]), droid_fixtures.T_EE_WRIST, atol=1e-5)
        errs = _centroid_errors(v, ep, "wrist_image_left", "green")
        assert len(errs) >= 0.8 * len(v) and errs.max() < 0.15, (name, errs)


def test_intrinsics_in_both_shapes_scaled_pixel_centre_exact(droid101):
    for name in ("plain", "improved"):  # list shape, dict shape with cameraMatrix/width/height
        v = _view(droid101, name)
        for cam_name, (fx, cx, fy, cy) in (
            ("exterior_image_1_left", droid_fixtures.K_EXT_A),
            ("exterior_image_2_left", droid_fixtures.K_EXT_B),
            ("wrist_image_left", droid_fixtures.K_WRIST),
        ):
            cam = v.cameras[cam_name]
            want = np.array([[fx / 4, 0, (cx + 0.5) / 4 - 0.5], [0, fy / 4, (cy + 0.5) / 4 - 0.5], [0, 0, 1]])
            np.testing.assert_allclose(cam.K[0], want, atol=1e-12)
            assert cam.calibration["K"] == "intrinsics.json" and (cam.width, cam.height) == (320, 180)


def test_zero_intrinsics_are_rejected_with_a_warning(droid101):
    from e2data.converters.droid_calibration import DEFAULT_INTRINSICS

    v = _view(droid101, "zero_k")
    cam = v.cameras["exterior_image_2_left"]
    np.testing.assert_allclose(cam.K[0], DEFAULT_INTRINSICS["ZED 2"].K_at(320, 180))
    assert cam.calibration["K_default"] is True and "zero" in cam.calibration["K_rejected"]
    assert any("exterior_image_2_left" in w and "rejected" in w for w in v.metadata["warnings"])
    good = v.cameras["exterior_image_1_left"]  # only the bad camera falls back
    assert good.calibration["K"] == "intrinsics.json"


def test_missing_calibration_is_flagged_not_dropped(droid101):
    v = _view(droid101, "missing")
    c2 = v.cameras["exterior_image_2_left"]
    assert c2.calibrated is False and c2.calibration["pose"].startswith("none")
    np.testing.assert_allclose(c2.pose, np.broadcast_to(np.eye(4), c2.pose.shape))
    assert v.cameras["exterior_image_1_left"].calibrated is True
    for cam in v.cameras.values():  # no intrinsics entry for this episode: documented defaults, marked
        assert cam.calibration["K_default"] is True and "not in intrinsics.json" in cam.calibration["K"]


def test_idle_ranges_are_cut_and_recorded(droid101):
    v, ep = _view(droid101, "idle"), droid101.eps["idle"]
    assert len(v) == ep.T - 4
    assert v.metadata["idle_steps_removed"] == 4 and v.metadata["idle_ranges_removed"] == [[5, 9]]
    assert v.metadata["keep_ranges"] == [[0, 5], [9, 16]] and v.metadata["steps_in_source"] == ep.T
    # The frames are the source frames of the kept steps, byte-for-byte.
    for t, src in ((4, 4), (5, 9)):
        assert v.cameras["exterior_image_1_left"].encoded(t) == ep.frames["ext1"][src]
    assert _view(droid101, "plain").metadata["keep_ranges"].startswith("episode not listed")


def test_source_jpeg_bytes_are_kept(droid101):
    v, ep = _view(droid101, "plain"), droid101.eps["plain"]
    for cam_name, key in (("exterior_image_1_left", "ext1"), ("wrist_image_left", "wrist")):
        assert [v.cameras[cam_name].encoded(t) for t in range(len(v))] == ep.frames[key]


def test_validate_passes_and_cli(droid101, tmp_path):
    from typer.testing import CliRunner

    from e2data.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["validate", "--store", str(droid101.store)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "cli.zarr"
    r = runner.invoke(
        app,
        [
            "convert",
            "droid",
            "--input",
            str(droid101.data),
            "--calibration-dir",
            str(droid101.release),
            "--items",
            "2:4",
            "--success-only",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    assert r.output.count("rejected") == 1  # the zero-intrinsics warning of episode 2: one line, printed once
    s = open_store(out)
    assert [s.episode(i).source_id for i in range(len(s))] == [droid101.order[2].rel_path]  # 3 is a failure
    r = runner.invoke(app, ["convert", "droid", "--input", str(tmp_path / "nowhere"), "--out", str(out)])
    assert (
        r.exit_code == 1
        and "no such file or folder (expected DROID RLDS directory" in r.output
        and "Traceback" not in r.output
    )
    r = runner.invoke(
        app,
        [
            "convert",
            "droid",
            "--input",
            str(droid101.data),
            "--out",
            str(out),
            "--intrinsics-file",
            str(droid101.release / "intrinsics.json"),
        ],
    )
    assert r.exit_code == 1 and "episode_id_to_path.json" in r.output
    r = runner.invoke(app, ["convert", "droid", "--input", str(droid101.data), "--out", str(out), "--workers", "0"])
    assert r.exit_code != 0 and "--workers" in r.output and "Traceback" not in r.output
    r = runner.invoke(
        app,
        [
            "convert",
            "droid",
            "--input",
            str(droid101.data),
            "--out",
            str(tmp_path / "big.zarr"),
            "--items",
            "100000000",
        ],
    )  # more than there are: all of them, no huge allocation
    assert r.exit_code == 0, r.output
    assert len(open_store(tmp_path / "big.zarr")) == len(droid101.order)


def test_tcp_offset_moves_the_end_effector_along_flange_z(droid101, tmp_path):
    out = tmp_path / "tcp.zarr"
    report, errors = _convert(
        droid101.data, out, calibration_dir=str(droid101.release), tcp_offset=0.15, episodes=slice(0, 1)
    )
    assert report.written == 1, errors
    v = open_store(out).episode(0)
    flange = droid101.eps["plain"].T_base_ee()
    np.testing.assert_allclose(v.ee_pose[:, :3, 3], flange[:, :3, 3] + 0.15 * flange[:, :3, 2], atol=FLOAT32)
    assert v.metadata["tcp_offset_m"] == 0.15
    # The cameras do not move with the tool-centre choice.
    ref = _view(droid101, "plain")
    for n in ref.cameras:
        np.testing.assert_allclose(v.cameras[n].pose, ref.cameras[n].pose, atol=1e-9)


# --------------------------------------------------------------------------- 1.0.0 / droid_100 metadata
def test_droid_100_metadata_without_extrinsics(tmp_path):
    eps = [
        droid_fixtures.FixtureEpisode("a", T=10, seed=11, timestamp_dir="Mon_Jan__1_10:00:01_2024").build(),
        droid_fixtures.FixtureEpisode(
            "b", T=10, seed=12, language=("", "", ""), timestamp_dir="Mon_Jan__1_10:00:02_2024"
        ).build(),
        droid_fixtures.FixtureEpisode("c", T=10, seed=13, timestamp_dir="Mon_Jan__1_10:00:03_2024").build(),
    ]
    data = droid_fixtures.write_droid_rlds(tmp_path / "tfds", eps, version="1.0.0", name="droid_100", num_shards=1)
    rel = droid_fixtures.write_release(
        tmp_path / "release", eps, improved={"c": "ext1"}, language={"b": ("put the cup away", "", "stow the cup")}
    )
    out = tmp_path / "s.zarr"
    report, errors = _convert(data, out, calibration_dir=str(rel))
    assert report.written == 3 and not errors, errors
    views = _by_source(out)
    for e in eps:
        v = views[e.rel_path]
        assert v.metadata["rlds"]["version"] == "1.0.0" and "building" not in v.metadata
        cams = v.cameras
        assert cams["wrist_image_left"].calibrated is False and cams["exterior_image_2_left"].calibrated is False
        assert cams["exterior_image_1_left"].calibrated is (e.name == "c")
    assert views[eps[1].rel_path].language == ["put the cup away", "stow the cup"]
    errs = _centroid_errors(views[eps[2].rel_path], eps[2], "exterior_image_1_left", "red")
    assert len(errs) >= 8 and errs.max() < 0.15
    from typer.testing import CliRunner

    from e2data.cli import app

    r = CliRunner().invoke(app, ["validate", "--store", str(out)])
    assert r.exit_code == 0, r.output


# --------------------------------------------------------------------------- reading only what is selected
@pytest.mark.parametrize("threads", ["", "1"], ids=["threaded", "one-thread"])
def test_unselected_records_are_never_parsed_and_bad_records_are_reported(droid101, tmp_path, monkeypatch, threads):
    """Replace the middle record of the second file (episodes 3..5) by bytes that are not an Example: a
    selection without it converts (so it is never parsed), a full run reports exactly that episode; the same
    with the reader on one thread (``E2DATA_THREADS=1``, as in a Dask worker: no parallel map, no prefetch)."""
    import shutil

    monkeypatch.setenv("E2DATA_THREADS", threads)

    import tensorflow as tf

    data = tmp_path / "droid" / "1.0.1"
    shutil.copytree(droid101.data, data)
    f1 = sorted(data.glob("droid-train.tfrecord-*"))[1]
    recs = [r.numpy() for r in tf.data.TFRecordDataset(str(f1))]
    assert len(recs) == 3
    with tf.io.TFRecordWriter(str(f1)) as w:
        for r in (recs[0], b"this is not a tf.train.Example", recs[2]):
            w.write(r)
    # The first file is also unreadable: episodes 3 and 5 must not need it.
    f0 = sorted(data.glob("droid-train.tfrecord-*"))[0]
    f0.write_bytes(b"garbage")
    rel = str(droid101.release)
    report, errors = _convert(data, tmp_path / "a.zarr", calibration_dir=rel, episodes=slice(5, 6))
    assert (report.written, errors) == (1, [])  # record 5 follows record 4 in the file: 4 is read, never parsed
    report, errors = _convert(data, tmp_path / "b.zarr", calibration_dir=rel, episodes=slice(3, 6))
    assert report.written == 2 and len(errors) == 1 and "train[4]" in errors[0] and "tfrecord" in errors[0], errors


# --------------------------------------------------------------------------- processes: kill + resume, shards
KILLER = """
import os, signal, sys
from e2data.store import writer
KILL_AT = int(os.environ["E2DATA_TEST_KILL_AT"])
_orig = writer._Segment.commit
def _commit(self, record):
    if len(self.records) + 1 == KILL_AT:  # rows of this episode written, commit not yet made
        os.kill(os.getpid(), signal.SIGKILL)
    return _orig(self, record)
writer._Segment.commit = _commit
from e2data.cli import app
app(sys.argv[1:], prog_name="e2data")
"""


def _cli(args, env_extra=None, script=None):
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2", "COLUMNS": "250", **(env_extra or {})}
    cmd = [sys.executable, "-c", script, *args] if script else [sys.executable, "-m", "e2data.cli", *args]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _assert_same_episodes(a_path, b_path):
    a, b = _by_source(a_path), _by_source(b_path)
    assert sorted(a) == sorted(b)
    for sid, va in a.items():
        vb = b[sid]
        np.testing.assert_array_equal(va.ee_pose, vb.ee_pose)
        np.testing.assert_array_equal(va.gripper, vb.gripper)
        for n, ca in va.cameras.items():
            cb = vb.cameras[n]
            np.testing.assert_array_equal(ca.pose, cb.pose)
            np.testing.assert_array_equal(ca.K, cb.K)
            np.testing.assert_array_equal(ca.targets, cb.targets)
            assert ca.encoded(len(va) - 1) == cb.encoded(len(vb) - 1)
            assert ca.calibration == cb.calibration


def test_resume_after_sigkill_converts_every_episode_exactly_once(droid101, tmp_path):
    from typer.testing import CliRunner

    from e2data.cli import app

    out = tmp_path / "resume.zarr"
    args = [
        "convert",
        "droid",
        "--input",
        str(droid101.data),
        "--calibration-dir",
        str(droid101.release),
        "--out",
        str(out),
    ]
    p = _cli(args, {"E2DATA_TEST_KILL_AT": "3"}, script=textwrap.dedent(KILLER))
    log = p.communicate(timeout=120)[0]
    assert p.returncode == -signal.SIGKILL, log
    assert len(open_store(out)) == 2  # two committed; the third was written but never committed
    p = _cli(args)
    log = p.communicate(timeout=120)[0]
    assert p.returncode == 0, log
    assert "4 episodes written" in log and "2 already in the store" in log, log
    s = open_store(out)
    ids = [s.episode(i).source_id for i in range(len(s))]
    assert len(ids) == len(droid101.eps) and len(set(ids)) == len(ids)
    _assert_same_episodes(out, droid101.store)
    r = CliRunner().invoke(app, ["validate", "--store", str(out), "--decode-frames", "all"])
    assert r.exit_code == 0, r.output


def test_two_shard_processes_into_one_store_equal_one_run(droid101, tmp_path):
    out = tmp_path / "sharded.zarr"
    base = [
        "convert",
        "droid",
        "--input",
        str(droid101.data),
        "--calibration-dir",
        str(droid101.release),
        "--out",
        str(out),
    ]
    from e2data.parallel import ONE_CORE

    # shard 0 with a Dask worker's settings (every thread pool of one thread), shard 1 with the local defaults
    procs = [_cli(base + ["--shard", f"{i}/2"], ONE_CORE if i == 0 else None) for i in range(2)]
    logs = [p.communicate(timeout=180)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], logs
    assert all("3 episodes written" in log for log in logs), logs
    _assert_same_episodes(out, droid101.store)
