"""`e2data export lerobot` and the round trip through `convert lerobot --spec e2data_export`, on a real Meta-world
store, checked with pyarrow and PyAV only (the real lerobot package reads the same exports in
tests/test_lerobot_real.py, run by `make test` and `make test-lerobot`)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
av = pytest.importorskip("av")
import pyarrow.parquet as pq  # noqa: E402

import e2data  # noqa: E402
from e2data import geometry  # noqa: E402
from e2data.converters import make_converter  # noqa: E402
from e2data.errors import E2DataError  # noqa: E402
from e2data.export.lerobot import ExportOptions, export_lerobot  # noqa: E402
from e2data.formats.video import psnr  # noqa: E402
from e2data.pipeline import run_conversion  # noqa: E402


@pytest.fixture(scope="module")
def exports(metaworld_store, tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    store = e2data.open_store(metaworld_store)
    out = {}
    for video in ("none", "av1"):
        out[video] = root / f"export_{video}"
        report = export_lerobot(store, out[video], ExportOptions(video=video, targets=True))
        assert report.episodes == len(store) and not report.skipped
    return out


def _round_trip(export, tmp_path, name):
    path = tmp_path / f"{name}.zarr"
    report = run_conversion(make_converter("lerobot", input=str(export), spec="e2data_export"), str(path))
    assert report.written and not report.failed, report.failed
    return e2data.open_store(path)


def test_layout_is_lerobot_v3(exports, metaworld_store):
    store = e2data.open_store(metaworld_store)
    root = exports["none"]
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 80  # Meta-world's 80 Hz, taken from the store
    assert info["total_episodes"] == len(store) and info["total_frames"] == sum(len(e) for e in store)
    f = info["features"]
    for c, cam in store[0].cameras.items():
        assert f[f"observation.images.{c}"]["dtype"] == "image" and f[f"observation.images.{c}"]["shape"] == [
            cam.height,
            cam.width,
            3,
        ]
        assert (
            f[f"observation.cameras.{c}.T_base_cam"]["shape"] == [16]
            and "OpenCV" in f[f"observation.cameras.{c}.T_base_cam"]["description"]
        )
        assert f[f"observation.cameras.{c}.intrinsics"]["shape"] == [9]
        assert f[f"targets.{c}"]["shape"] == [32, 10]
    assert f["observation.state"]["names"][:3] == ["x", "y", "z"] and f["observation.state"]["shape"] == [10]
    assert info["e2data"]["cameras"]["gripperPOV"]["wrist"] is True
    data = pq.read_table(root / "data" / "chunk-000" / "file-000.parquet")
    assert data.schema.field("observation.state").type == pa.list_(pa.float32(), 10)
    assert data.schema.field("observation.ee_pose").type == pa.list_(pa.float64(), 16)
    assert data.column("index").to_pylist() == list(range(data.num_rows))
    ts = np.asarray(data.column("timestamp").to_pylist())
    assert np.allclose(ts[data.column("episode_index").to_numpy() == 0][:3], [0, 1 / 80, 2 / 80], atol=1e-6)
    eps = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["length"] for e in eps] == [len(e) for e in store]
    assert eps[1]["dataset_from_index"] == eps[0]["dataset_to_index"] == len(store[0])
    tasks = pq.read_table(root / "meta" / "tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    assert tasks.column("__index_level_0__").to_pylist() == [store[0].language[0]]
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert set(stats["observation.state"]) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    assert np.array(stats["observation.images.corner"]["mean"]).shape == (3, 1, 1)
    assert stats["action"]["count"] == [info["total_frames"]]


def test_features_carry_the_store_conventions(exports, metaworld_store):
    """The exported numbers are the store's, not transposed or inverted: T_base_cam moves the camera centre to
    where the store says, rot6d = first two ROWS of R_base_ee, action 'be' = the next step's pose."""
    ep = e2data.open_store(metaworld_store)[0]
    data = pq.read_table(exports["none"] / "data" / "chunk-000" / "file-000.parquet")
    rows = data.filter(pa.compute.equal(data.column("episode_index"), 0))

    def col(name, shape):
        return np.asarray(rows.column(name).to_pylist(), dtype=np.float64).reshape((-1,) + shape)

    cam = ep.cameras["corner"]
    assert np.array_equal(col("observation.cameras.corner.T_base_cam", (4, 4)), cam.pose)
    assert np.array_equal(col("observation.cameras.corner.intrinsics", (3, 3)), cam.K)
    state = col("observation.state", (10,))
    R = ep.ee_pose[:, :3, :3]
    assert np.allclose(state[:, 3:9], R[:, :2, :].reshape(-1, 6), atol=1e-6)
    assert not np.allclose(state[:, 3:9], np.swapaxes(R, 1, 2)[:, :2, :].reshape(-1, 6), atol=1e-3)
    assert np.allclose(geometry.matrix_from_rot6d(state[:, 3:9]), R, atol=1e-5)
    action = col("action", (10,))
    assert np.allclose(action[:-1, :3], ep.ee_pose[1:, :3, 3], atol=1e-6)  # be: absolute next position
    assert np.allclose(action[-1, :3], ep.ee_pose[-1, :3, 3], atol=1e-6)  # past the end: the last step repeats
    # the exported camera looks at the end-effector: in front of it and inside the image at most steps
    p_cam = geometry.transform_points(geometry.inv(cam.pose), ep.ee_pose[:, :3, 3])
    assert np.all(p_cam[:, 2] > 0)


def test_round_trip_exact_with_image_features(exports, metaworld_store, tmp_path):
    a, b = e2data.open_store(metaworld_store), _round_trip(exports["none"], tmp_path, "rt_none")
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert np.array_equal(x.ee_pose, y.ee_pose) and np.array_equal(x.gripper, y.gripper)
        assert np.array_equal(x.gripper_cmd, y.gripper_cmd)
        assert (x.language, x.task, x.success) == (y.language, y.task, y.success)
        assert np.allclose(x.timestamps, y.timestamps, atol=1e-6)
        for c, cx in x.cameras.items():
            cy = y.cameras[c]
            assert np.array_equal(cx.K, cy.K) and np.array_equal(cx.pose, cy.pose) and cx.wrist == cy.wrist
            assert all(cx.encoded(t) == cy.encoded(t) for t in range(len(cx)))  # the JPEG bytes themselves
            assert np.array_equal(cx.targets, cy.targets)


def test_round_trip_av1_within_codec_loss(exports, metaworld_store, tmp_path):
    a, b = e2data.open_store(metaworld_store), _round_trip(exports["av1"], tmp_path, "rt_av1")
    mp4 = next((exports["av1"] / "videos" / "observation.images.corner").rglob("*.mp4"))
    with av.open(str(mp4)) as c:
        s = c.streams.video[0]
        assert s.codec_context.name in ("libdav1d", "av1", "libaom-av1")
        keys = [p.is_keyframe for p in c.demux(s) if p.size]
    assert all(keys[::2]) and sum(keys) >= len(keys) // 2  # keyframe every 2 frames (g=2): random access
    for x, y in zip(a, b):
        assert np.array_equal(x.ee_pose, y.ee_pose)
        for c, cx in x.cameras.items():
            assert np.array_equal(cx.pose, y.cameras[c].pose) and np.array_equal(cx.K, y.cameras[c].K)
            assert psnr(cx.rgb, y.cameras[c].rgb) > 30.0


def test_fps_subsamples_and_rejects_fractions(metaworld_store, tmp_path):
    store = e2data.open_store(metaworld_store)
    r = export_lerobot(store, tmp_path / "x40", ExportOptions(video="h264", fps=40))
    assert r.frames == sum((len(e) + 1) // 2 for e in store)
    mp4 = next((tmp_path / "x40" / "videos").rglob("*.mp4"))
    with av.open(str(mp4)) as c:
        assert c.streams.video[0].codec_context.name == "h264"
    with pytest.raises(
        E2DataError, match="--fps 30: the store runs at 80 Hz .* divides it: 80, 40, 20, 16, 10, 8, 5, 4, 2, 1"
    ):
        export_lerobot(store, tmp_path / "x30", ExportOptions(video="none", fps=30))
    assert not (tmp_path / "x30").exists() and not (tmp_path / "x30.partial").exists()
    with pytest.raises(E2DataError, match="already exists"):
        export_lerobot(store, tmp_path / "x40", ExportOptions(video="none"))


def test_bad_dataset_is_one_line(exports, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(exports["none"], broken)
    info = json.loads((broken / "meta" / "info.json").read_text())
    info["codebase_version"] = "v1.6"
    (broken / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(E2DataError, match="codebase_version: expected one of v3.0"):
        make_converter("lerobot", input=str(broken), spec="e2data_export")
    with pytest.raises(E2DataError, match="not a file, nor a shipped LeRobot spec"):
        make_converter("lerobot", input=str(exports["none"]), spec="nope")


def test_camera_relative_action_decodes_to_the_future_poses(metaworld_store, tmp_path):
    """``--action-space ours``: each frame's k-th action, decoded with the exported camera and end-effector pose
    (the paper's D_r), is the pose k steps later (clamped to the last step), and equals the store's target cache."""
    from e2data import targets

    store = e2data.open_store(metaworld_store)
    ep, horizon = store[0], 3
    report = export_lerobot(
        store,
        tmp_path / "ours",
        ExportOptions(video="none", action_space="ours", action_camera="corner", action_horizon=horizon),
        episodes=[0],
    )
    assert report.episodes == 1 and not report.skipped
    rows = pq.read_table(tmp_path / "ours" / "data" / "chunk-000" / "file-000.parquet")
    action = np.asarray(rows.column("action").to_pylist(), dtype=np.float64).reshape(len(ep), horizon, 10)
    cam = ep.cameras["corner"]
    future, _ = targets.decode(action, cam.pose, ep.ee_pose)
    later = np.minimum(np.arange(len(ep))[:, None] + np.arange(1, horizon + 1), len(ep) - 1)
    np.testing.assert_allclose(future[..., :3, 3], ep.ee_pose[later][..., :3, 3], atol=2e-6)
    assert geometry.rotation_angle(future[..., :3, :3], ep.ee_pose[later][..., :3, :3]).max() < 1e-4
    np.testing.assert_allclose(action, cam.targets[:, :horizon], atol=1e-6)
