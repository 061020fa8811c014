"""`e2data convert lerobot` on datasets written by lerobot's own writer (tests/data/lerobot, see its README), with
the shipped specs. Each fixture frame has a white dot where the end-effector projects through the camera of
geometry.json, so the stored K, pose and pixels must agree; every convention flipped once must break that."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("pyarrow")
pytest.importorskip("av")

import e2data  # noqa: E402
from e2data import geometry  # noqa: E402
from e2data.converters import make_converter  # noqa: E402
from e2data.converters.lerobot_spec import resolve_spec  # noqa: E402
from e2data.errors import E2DataError  # noqa: E402
from e2data.pipeline import run_conversion  # noqa: E402

DATA = Path(__file__).parent / "data" / "lerobot"


def _convert(tmp_path, name, spec, out_name=None, **kw):
    out = tmp_path / f"{out_name or name}.zarr"
    report = run_conversion(make_converter("lerobot", input=str(DATA / name), spec=str(spec), **kw), str(out))
    assert not report.failed, report.failed
    return e2data.open_store(out)


def _dot(img):
    """Centre of the white dot (pixels above 200 in every channel)."""
    ys, xs = np.nonzero((img > 200).all(axis=-1))
    return np.array([xs.mean(), ys.mean()]) if len(xs) else np.array([np.nan, np.nan])


def _reprojection_px(cam, ee):
    uv, _ = geometry.project(cam.K, cam.pose, ee[:, :3, 3])
    return max(float(np.linalg.norm(uv[t] - _dot(cam.frame(t)))) for t in range(len(cam)))


def _spec_variant(tmp_path, name, change):
    spec = yaml.safe_load(resolve_spec(name).read_text())
    change(spec)
    path = tmp_path / f"{name}_variant.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.fixture()
def libero_calibration(tmp_path):
    g = json.loads((DATA / "libero_like" / "geometry.json").read_text())["image"]
    d = tmp_path / "calib"
    d.mkdir()
    (d / "agentview.yaml").write_text(
        yaml.safe_dump(
            {
                "image_width": 64,
                "image_height": 64,
                "camera_matrix": {"rows": 3, "cols": 3, "data": np.ravel(g["K"]).tolist()},
                "distortion_model": "none",
                "T_base_cam": g["T_base_cam"],
            }
        )
    )
    return d


def test_libero_copy(tmp_path, libero_calibration):
    store = _convert(tmp_path, "libero_like", resolve_spec("libero_lerobot"), calibration=str(libero_calibration))
    assert len(store) == 2
    ep = store[0]
    assert ep.language == ["put the bowl on plate 0"] and ep.robot == "panda" and len(ep) == 8
    assert np.allclose(ep.timestamps, np.arange(8) / 10)
    assert ep.gripper[0] > 0.95 and ep.gripper[-1] < 0.1  # finger joint 0.039 -> 0.002 m: open -> closed
    cam = ep.cameras["agentview"]
    assert cam.calibrated and not ep.cameras["eye_in_hand"].calibrated and ep.cameras["eye_in_hand"].wrist
    assert np.allclose(cam.K[0], geometry.K_from_fovy(45, 64, 64))
    assert _reprojection_px(cam, ep.ee_pose) < 1.5
    # the frames were re-encoded once as JPEG at the store's quality
    assert cam.encoding == "jpeg" and cam.quality == 95


def test_libero_flips_and_rotations_are_caught(tmp_path, libero_calibration):
    def no_flip(s):
        s["cameras"]["agentview"]["transform"] = "none"

    def quat_order(s):
        s["ee_pose"]["format"] = "euler"
        s["ee_pose"]["euler_order"] = "xyz"

    bad = _convert(
        tmp_path, "libero_like", _spec_variant(tmp_path, "libero_lerobot", no_flip), calibration=str(libero_calibration)
    )
    assert _reprojection_px(bad[0].cameras["agentview"], bad[0].ee_pose) > 5
    good = _convert(
        tmp_path, "libero_like", resolve_spec("libero_lerobot"), "good", calibration=str(libero_calibration)
    )
    euler = _convert(
        tmp_path,
        "libero_like",
        _spec_variant(tmp_path, "libero_lerobot", quat_order),
        "euler",
        calibration=str(libero_calibration),
    )
    angle = geometry.rotation_angle(good[0].ee_pose[:, :3, :3], euler[0].ee_pose[:, :3, :3])
    assert angle.max() > 0.1  # the orientation convention matters


def test_droid_port(tmp_path):
    g = json.loads((DATA / "droid_like" / "geometry.json").read_text())
    store = _convert(tmp_path, "droid_like", resolve_spec("droid_lerobot"))
    assert len(store) == 2 and [e.success for e in store] == [True, False]
    ep = store[0]
    assert ep.language == ["pick up the marker 0"] and ep.joints.shape == (6, 7)
    assert np.allclose(ep.gripper, 1 - np.linspace(0, 0.8, 6), atol=1e-6)  # closure -> openness
    assert np.allclose(ep.gripper_cmd, 1 - np.minimum(np.linspace(0, 0.8, 6) + 0.1, 1), atol=1e-6)
    for c in ("exterior_image_1_left", "exterior_image_2_left"):
        cam = ep.cameras[c]
        assert cam.calibrated and (cam.width, cam.height) == (320, 180)
        assert np.allclose(cam.K[0], g["K_320x180"], atol=1e-9)
        assert _reprojection_px(cam, ep.ee_pose) < 1.5
    wrist = ep.cameras["wrist_image_left"]
    assert wrist.wrist and np.allclose(wrist.pose, ep.ee_pose @ geometry.inv(ep.ee_pose[0]) @ wrist.pose[0], atol=1e-9)
    assert not np.allclose(wrist.pose[-1], wrist.pose[0])  # it moves with the hand


def test_droid_conventions_flipped_fail(tmp_path):
    def intrinsic_euler(s):
        for c in s["cameras"].values():
            c["extrinsics"]["euler_order"] = "XYZ"

    def gripper_polarity(s):
        s["gripper"]["open"], s["gripper"]["closed"] = 1.0, 0.0

    bad = _convert(tmp_path, "droid_like", _spec_variant(tmp_path, "droid_lerobot", intrinsic_euler))
    assert _reprojection_px(bad[0].cameras["exterior_image_1_left"], bad[0].ee_pose) > 5
    flipped = _convert(tmp_path, "droid_like", _spec_variant(tmp_path, "droid_lerobot", gripper_polarity), "polarity")
    assert flipped[0].gripper[0] < 0.05  # the open gripper would read as closed


def test_bad_spec_is_one_line(tmp_path):
    def wrong_feature(s):
        s["ee_pose"]["key"] = "observation.state.nope"

    def bad_columns(s):
        s["gripper"]["columns"] = [3, 1]

    with pytest.raises(E2DataError, match="columns: expected \\[start, stop\\]"):
        make_converter(
            "lerobot", input=str(DATA / "libero_like"), spec=str(_spec_variant(tmp_path, "libero_lerobot", bad_columns))
        )
    conv = make_converter(
        "lerobot", input=str(DATA / "droid_like"), spec=str(_spec_variant(tmp_path, "droid_lerobot", wrong_feature))
    )
    item = conv.items()[0]
    with pytest.raises(E2DataError, match="expected a feature 'observation.state.nope'"):
        conv.convert(item)


def test_shipped_specs_are_offered_to_their_own_command():
    """convert lerobot offers (and parses) exactly the *_lerobot.yaml specs; convert custom offers the others,
    and asking it for a LeRobot spec says which command it belongs to."""
    from e2data.converters import custom, custom_spec, lerobot_spec

    lerobot_names = lerobot_spec.shipped_specs()
    assert {"libero", "droid", "e2data_export"} <= set(lerobot_names)
    for name in lerobot_names:
        lerobot_spec.load_spec(lerobot_spec.resolve_spec(name))
    assert custom.shipped_specs() and not [n for n in custom.shipped_specs() if n.endswith("_lerobot")]
    for name in custom.shipped_specs():
        custom_spec.load_spec(custom.resolve_spec(name))
    with pytest.raises(E2DataError, match="use e2data convert lerobot"):
        custom.resolve_spec("libero_lerobot")


def test_v2_layout(tmp_path):
    """A v2.1 dataset (one parquet and one MP4 per episode, jsonl tables), laid out from the v3 fixture."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    src, dst = DATA / "droid_like", tmp_path / "droid_v21"
    info = json.loads((src / "meta" / "info.json").read_text())
    info.update(
        codebase_version="v2.1",
        data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
    )
    (dst / "meta").mkdir(parents=True)
    (dst / "meta" / "info.json").write_text(json.dumps(info))
    eps = pq.read_table(src / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    tasks = pq.read_table(src / "meta" / "tasks.parquet").to_pylist()
    (dst / "meta" / "tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": t["task_index"], "task": t["__index_level_0__"]}) + "\n" for t in tasks)
    )
    (dst / "meta" / "episodes.jsonl").write_text(
        "".join(
            json.dumps({"episode_index": e["episode_index"], "tasks": e["tasks"], "length": e["length"]}) + "\n"
            for e in eps
        )
    )
    data = pq.read_table(src / "data" / "chunk-000" / "file-000.parquet")
    from e2data.formats.video import VideoWriter, decode_range

    for e in eps:
        i = e["episode_index"]
        (dst / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(
            data.filter(pc.equal(data.column("episode_index"), i)),
            dst / "data" / "chunk-000" / f"episode_{i:06d}.parquet",
        )
        for key in (k for k, f in info["features"].items() if f["dtype"] == "video"):
            frames = decode_range(
                src / "videos" / key / "chunk-000" / "file-000.mp4",
                e[f"videos/{key}/from_timestamp"],
                np.arange(e["length"]) / 15,
                1e-3,
            )
            w = VideoWriter(dst / "videos" / "chunk-000" / key / f"episode_{i:06d}.mp4", "h264", 15, 320, 180, crf=10)
            w.append(frames)
            w.close()
    out = tmp_path / "v21.zarr"
    report = run_conversion(make_converter("lerobot", input=str(dst), spec="droid_lerobot"), str(out))
    assert report.written == 2 and not report.failed, report.failed
    store = e2data.open_store(out)
    cam = store[1].cameras["exterior_image_2_left"]
    assert _reprojection_px(cam, store[1].ee_pose) < 1.5
    shutil.rmtree(dst)
