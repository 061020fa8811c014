"""ManiSkill converter: ManiSkill3 h5 + json and the Open-X RLDS form, on fixtures written in the exact formats.

The fixture frames have dots drawn where the TCP (fixed camera) and a known world point (hand camera) project,
so each test checks the stored K + pose against the stored pixels. Conventions are flipped on purpose
(monkeypatching the one geometry helper they pass through) to show that the checks catch them.
"""

from __future__ import annotations

import json

import maniskill_fixtures
import numpy as np
import pytest

from e2data import geometry, open_store
from e2data.converters import make_converter
from e2data.errors import E2DataError
from e2data.pipeline import run_conversion
from e2data.validate import validate_store

PX_TOL = 1.0  # dot centroid vs projection, pixels (anti-aliased dots, JPEG at quality 95)
MISS = 3.0  # a flipped convention moves the projection by more than this


def convert(tmp_path, name="store.zarr", **options):
    conv = make_converter("maniskill", **options)
    out = tmp_path / name
    return run_conversion(conv, str(out)), open_store(str(out))


def dot_errors(ep):
    """Max pixel error per check: fixed camera TCP (white), TCP approach axis (green), hand camera cube."""
    errs = {"tcp": 0.0, "axis": 0.0, "cube": 0.0}
    for cam in ep.cameras.values():
        for t in range(len(ep)):
            img = cam.frame(t)
            if not cam.wrist:
                uv, _ = geometry.project(cam.K[t], cam.pose[t], ep.ee_pose[t, :3, 3])
                tip = geometry.transform_points(ep.ee_pose[t], np.array([0, 0, maniskill_fixtures.AXIS_LEN]))
                uv2, _ = geometry.project(cam.K[t], cam.pose[t], tip)
                errs["tcp"] = max(errs["tcp"], float(np.linalg.norm(uv - maniskill_fixtures.dot_centre(img))))
                errs["axis"] = max(
                    errs["axis"], float(np.linalg.norm(uv2 - maniskill_fixtures.dot_centre(img, "green")))
                )
            else:
                uv, _ = geometry.project(cam.K[t], cam.pose[t], maniskill_fixtures.CUBE)
                errs["cube"] = max(errs["cube"], float(np.linalg.norm(uv - maniskill_fixtures.dot_centre(img))))
    return errs


# ----------------------------------------------------------------------------------------- h5 fixtures
@pytest.fixture(scope="module")
def h5_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("ms3")
    path = root / "PickCube-v1" / "motionplanning" / "trajectory.rgbd.pd_ee_delta_pose.physx_cpu.h5"
    truths = maniskill_fixtures.write_h5(path, episodes=2, T=6, successes=[True, False])
    return root, path, truths


@pytest.fixture(scope="module")
def h5_store(h5_data, tmp_path_factory):
    root, _, truths = h5_data
    report, store = convert(tmp_path_factory.mktemp("ms3out"), input=str(root))
    assert report.written == 2, report.failed
    return store, truths


def test_h5_poses_intrinsics_and_alignment(h5_store):
    store, truths = h5_store
    for i in range(2):
        ep, tr = store.episode(i), truths[i]
        T = len(tr.actions)
        assert len(ep) == T == len(tr.tcp) - 1  # T+1 observations -> T steps
        np.testing.assert_allclose(ep.ee_pose, tr.tcp[:T], atol=1e-6)  # the last observation is the one dropped
        for name, cam in ep.cameras.items():
            np.testing.assert_allclose(cam.pose, tr.cams[name]["pose"][:T], atol=1e-5)
            np.testing.assert_allclose(cam.K, np.broadcast_to(tr.cams[name]["K"], (T, 3, 3)), atol=1e-4)
            assert (cam.width, cam.height) == tr.cams[name]["size"]
            want = [maniskill_fixtures.depth_m(tr, name, t) for t in range(T)]
            np.testing.assert_allclose(cam.depth[:, 0, 0], want, atol=1e-3)  # int16 mm -> m
            assert "agree" in cam.calibration["pose_check"] and "DISAGREE" not in cam.calibration["pose_check"]
        assert ep.cameras["hand_camera"].wrist and not ep.cameras["base_camera"].wrist
        np.testing.assert_allclose(ep.gripper, np.clip(tr.fingers[:T].sum(1) / 0.08, 0, 1), atol=1e-6)
        np.testing.assert_allclose(ep.gripper_cmd, (tr.actions[:, -1] + 1) / 2, atol=1e-6)
        np.testing.assert_allclose(ep.timestamps, np.arange(T) / 20.0)
        np.testing.assert_allclose(ep.joints, np.tile(np.linspace(-0.5, 0.5, 7), (T, 1)), atol=1e-6)


def test_h5_end_effector_projects_onto_the_drawn_dots(h5_store):
    store, _ = h5_store
    for i in range(2):
        errs = dot_errors(store.episode(i))
        assert max(errs.values()) < PX_TOL, errs


def test_h5_alignment_off_by_one_would_miss(h5_store):
    """Frame t shows the TCP of observation t: pairing it with t+1 (no drop / wrong drop) misses."""
    store, truths = h5_store
    ep, tr = store.episode(0), truths[0]
    cam = ep.cameras["base_camera"]
    shifted = [
        np.linalg.norm(
            geometry.project(cam.K[t], cam.pose[t], tr.tcp[t + 1, :3, 3])[0]
            - maniskill_fixtures.dot_centre(cam.frame(t))
        )
        for t in range(len(ep))
    ]
    assert max(shifted) > MISS


def test_h5_episode_metadata_from_json(h5_store):
    store, _ = h5_store
    e0, e1 = store.episode(0), store.episode(1)
    assert e0.success is True and e1.success is False  # from the JSON's episodes list
    assert e0.language == ["pick up the red cube and move it to the goal position"]
    assert e0.task == "PickCube-v1"
    m = e1.metadata
    assert m["episode_seed"] == 101 and m["control_mode"] == "pd_ee_delta_pose" and m["env_id"] == "PickCube-v1"
    assert m["trajectory"] == "traj_1" and m["source_type"] == "motionplanning" and m["warnings"] == []


def test_h5_validates(h5_store):
    store, _ = h5_store
    assert validate_store(store, decode_frames="all") == []


def test_extrinsic_4x4_accepted(tmp_path):
    truths = maniskill_fixtures.write_h5(tmp_path / "in" / "t.h5", episodes=1, T=4, cv_as_4x4=True)
    report, store = convert(tmp_path, input=str(tmp_path / "in" / "t.h5"))
    assert report.written == 1
    np.testing.assert_allclose(
        store.episode(0).cameras["base_camera"].pose, truths[0].cams["base_camera"]["pose"][:4], atol=1e-5
    )


def test_maniskill2_layout_with_metre_depth(tmp_path):
    src = tmp_path / "in" / "t.h5"
    truths = maniskill_fixtures.write_h5(src, episodes=1, T=4, maniskill2=True)
    report, store = convert(tmp_path, input=str(src))
    assert report.written == 1, report.failed
    ep = store.episode(0)
    cam = ep.cameras["base_camera"]
    np.testing.assert_allclose(
        cam.depth[:, 0, 0], [maniskill_fixtures.depth_m(truths[0], "base_camera", t) for t in range(4)], atol=1e-3
    )
    assert cam.calibration["depth"].startswith("float metres")
    assert max(dot_errors(ep).values()) < PX_TOL


def test_disagreeing_camera_parameters(tmp_path):
    """cam2world_gl written without the OpenGL axis change: an error by default, a recorded warning when the
    user chooses extrinsic_cv, and a pose that misses the dots when cam2world_gl is chosen."""
    src = tmp_path / "in" / "t.h5"
    maniskill_fixtures.write_h5(src, episodes=2, T=4, corrupt_gl={1})
    report, _ = convert(tmp_path, "a.zarr", input=str(src))
    assert report.written == 1 and len(report.failed) == 1
    key, msg = report.failed[0]
    assert key.endswith("traj_1") and "cam2world_gl" in msg and "--pose-source" in msg
    report, store = convert(tmp_path, "b.zarr", input=str(src), pose_source="extrinsic_cv")
    assert any("disagree" in msg for _, msg in report.warnings)  # one channel: the report
    assert report.written == 2
    ep = store.episode(1)
    assert any("disagree" in w for w in ep.metadata["warnings"])
    assert "DISAGREE" in ep.cameras["base_camera"].calibration["pose_check"]
    assert max(dot_errors(ep).values()) < PX_TOL
    report, store = convert(tmp_path, "c.zarr", input=str(src), pose_source="cam2world_gl")
    assert any("disagree" in msg for _, msg in report.warnings)  # one channel: the report
    assert max(dot_errors(store.episode(1)).values()) > MISS
    assert max(dot_errors(store.episode(0)).values()) < PX_TOL  # the correct episode still projects


@pytest.mark.parametrize("flip", ["no_extrinsic_inverse", "no_opengl_axes", "quat_xyzw"])
def test_flipped_conventions_fail_the_checks(tmp_path, monkeypatch, flip):
    src = tmp_path / "in" / "t.h5"
    maniskill_fixtures.write_h5(src, episodes=1, T=5)
    if flip == "no_extrinsic_inverse":
        monkeypatch.setattr(geometry, "world_to_cam_to_cam_to_world", geometry.as_4x4)
        report, _ = convert(tmp_path, "a.zarr", input=str(src))  # the cross-check catches it
        assert report.written == 0 and "cam2world_gl" in report.failed[0][1]
        report, store = convert(tmp_path, "b.zarr", input=str(src), pose_source="extrinsic_cv")
        assert any("disagree" in msg for _, msg in report.warnings)  # one channel: the report
        errs = dot_errors(store.episode(0))
        assert errs["tcp"] > MISS and errs["cube"] > MISS
    elif flip == "no_opengl_axes":
        monkeypatch.setattr(geometry, "opengl_to_opencv", geometry.as_4x4)
        report, _ = convert(tmp_path, "a.zarr", input=str(src))
        assert report.written == 0 and "cam2world_gl" in report.failed[0][1]
        report, store = convert(tmp_path, "b.zarr", input=str(src), pose_source="cam2world_gl")
        assert any("disagree" in msg for _, msg in report.warnings)  # one channel: the report
        errs = dot_errors(store.episode(0))
        assert errs["tcp"] > MISS and errs["cube"] > MISS
    else:
        monkeypatch.setattr(geometry, "pose_from_pos_quat_wxyz", geometry.pose_from_pos_quat_xyzw)
        _, store = convert(tmp_path, "a.zarr", input=str(src))
        errs = dot_errors(store.episode(0))
        assert errs["tcp"] < PX_TOL and errs["axis"] > MISS  # position is right, the orientation is not


def test_wrong_quaternion_order_in_the_file_is_visible(tmp_path):
    """A file written xyzw (not ManiSkill's wxyz) converts to orientations that miss the drawn approach axis."""
    src = tmp_path / "in" / "t.h5"
    truths = maniskill_fixtures.write_h5(src, episodes=1, T=5, xyzw_quat=True)
    _, store = convert(tmp_path, input=str(src))
    ep = store.episode(0)
    assert geometry.rotation_angle(ep.ee_pose[:, :3, :3], truths[0].tcp[:5, :3, :3]).min() > 0.1
    assert dot_errors(ep)["axis"] > MISS


def test_language_table_and_overrides(tmp_path, h5_data):
    from e2data.converters.maniskill_conventions import instruction_for

    root, path, _ = h5_data
    assert instruction_for("StackCube-v1") == "stack the red cube on top of the green cube"
    assert instruction_for("OpenMicrowaveDoor-v2") == "open microwave door"
    _, store = convert(tmp_path, "a.zarr", input=str(path), instruction="grab it")
    assert store.episode(0).language == ["grab it"]
    table = tmp_path / "table.json"
    table.write_text(json.dumps({"PickCube-v1": "lift the cube please"}))
    _, store = convert(tmp_path, "b.zarr", input=str(path), instructions=str(table))
    assert store.episode(1).language == ["lift the cube please"]
    assert store.episode(1).metadata["language_source"] == "option --instructions"


def test_bad_inputs_name_the_field(tmp_path):
    import h5py

    src = tmp_path / "in" / "t.h5"
    maniskill_fixtures.write_h5(src, episodes=2, T=4)
    with h5py.File(src, "a") as f:  # episode 1: observations without the extra (T+1-th) entry
        d = f["traj_1/obs/extra/tcp_pose"][:-1]
        del f["traj_1/obs/extra/tcp_pose"]
        f["traj_1/obs/extra/tcp_pose"] = d
        f["traj_0/actions"][:, -1] = 3.0  # episode 0: not a normalised gripper action
    report, _ = convert(tmp_path, "a.zarr", input=str(src))
    msgs = dict(report.failed)
    assert len(msgs) == 2
    m1 = next(v for k, v in msgs.items() if k.endswith("traj_1"))
    assert "obs/extra/tcp_pose" in m1 and "T+1" in m1
    m0 = next(v for k, v in msgs.items() if k.endswith("traj_0"))
    assert "actions[:, -1]" in m0 and "--no-gripper-cmd" in m0
    report, _ = convert(tmp_path, "b.zarr", input=str(src), gripper_cmd=False)
    assert report.written == 1
    src.with_suffix(".json").unlink()
    with pytest.raises(E2DataError, match=r"t\.json beside it"):
        make_converter("maniskill", input=str(src)).items()
    with pytest.raises(E2DataError, match="--pose-source"):
        make_converter("maniskill", input=str(src), pose_source="gl")


def test_cli_convert_and_validate(tmp_path, h5_data):
    from typer.testing import CliRunner

    from e2data.cli import app

    root, _, _ = h5_data
    out = tmp_path / "cli.zarr"
    r = CliRunner().invoke(
        app, ["convert", "maniskill", "--input", str(root), "--out", str(out), "--cameras", "base_camera"]
    )
    assert r.exit_code == 0, r.output
    assert list(open_store(str(out)).episode(0).cameras) == ["base_camera"]
    r = CliRunner().invoke(app, ["validate", "--store", str(out)])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["convert", "maniskill", "--input", str(tmp_path / "missing"), "--out", str(out)])
    assert (
        r.exit_code == 1
        and "no such file or folder (expected a ManiSkill3 trajectory" in r.output
        and "Traceback" not in r.output
    )
    r = CliRunner().invoke(app, ["convert", "maniskill", "--help"])
    assert r.exit_code == 0 and "Example:" in r.output


# ----------------------------------------------------------------------------------------- RLDS
PUBLISHED_OBS_KEYS = {  # steps/observation of maniskill_dataset_converted_externally_to_rlds 0.1.0 (TFDS catalogue)
    "base_pose",
    "depth",
    "image",
    "main_camera_cam2world_gl",
    "main_camera_extrinsic_cv",
    "main_camera_intrinsic_cv",
    "state",
    "target_object_or_part_final_pose",
    "target_object_or_part_final_pose_valid",
    "target_object_or_part_initial_pose",
    "target_object_or_part_initial_pose_valid",
    "tcp_pose",
    "wrist_camera_cam2world_gl",
    "wrist_camera_extrinsic_cv",
    "wrist_camera_intrinsic_cv",
    "wrist_depth",
    "wrist_image",
}


@pytest.fixture(scope="module")
def rlds_png(tmp_path_factory):
    return maniskill_fixtures.write_rlds(tmp_path_factory.mktemp("rlds_png"), episodes=2, T=4, encoding="png")


@pytest.fixture(scope="module")
def rlds_jpeg(tmp_path_factory):
    return maniskill_fixtures.write_rlds(tmp_path_factory.mktemp("rlds_jpeg"), episodes=1, T=3, encoding="jpeg")


def _truth_of(ep, truths):
    return truths[int(ep.source_id.rsplit("_", 1)[1])]


def test_rlds_fixture_has_the_published_features(rlds_png):
    import tensorflow_datasets as tfds

    d, _ = rlds_png
    b = tfds.builder_from_directory(str(d))
    assert b.name == "maniskill_dataset_converted_externally_to_rlds" and str(b.version) == "0.1.0"
    steps = b.info.features["steps"]
    assert set(steps["observation"].keys()) == PUBLISHED_OBS_KEYS
    assert set(steps.keys()) == {
        "action",
        "discount",
        "is_first",
        "is_last",
        "is_terminal",
        "language_embedding",
        "language_instruction",
        "observation",
        "reward",
    }
    assert steps["observation"]["image"].shape == (256, 256, 3) and steps["observation"]["depth"].dtype == np.uint16


def test_rlds_conversion(tmp_path, rlds_png):
    d, truths = rlds_png
    report, store = convert(tmp_path, input=str(d.parent.parent))  # a TFDS data_dir: finds <name>/0.1.0
    assert report.written == 2, report.failed
    for i in range(2):
        ep = store.episode(i)
        tr = _truth_of(ep, truths)
        n = len(tr.tcp)
        assert len(ep) == n  # RLDS keeps all T+1 observations (the last step has a zero action)
        np.testing.assert_allclose(ep.ee_pose, tr.tcp, atol=1e-6)
        for name, src in (("main_camera", "base_camera"), ("wrist_camera", "hand_camera")):
            cam = ep.cameras[name]
            np.testing.assert_allclose(cam.pose, tr.cams[src]["pose"], atol=1e-5)
            np.testing.assert_allclose(cam.K[0], tr.cams[src]["K"], atol=1e-4)
            np.testing.assert_allclose(
                cam.depth[:, 5, 7], [maniskill_fixtures.depth_m(tr, src, t) for t in range(n)], atol=1e-3
            )
            assert cam.calibration["frames"] == "source PNG decoded"
        assert ep.cameras["wrist_camera"].wrist and not ep.cameras["main_camera"].wrist
        np.testing.assert_allclose(ep.gripper, np.clip(tr.fingers.sum(1) / 0.08, 0, 1), atol=1e-6)
        want_cmd = np.concatenate([(tr.actions[:, -1] + 1) / 2, [(tr.actions[-1, -1] + 1) / 2]])
        np.testing.assert_allclose(ep.gripper_cmd, want_cmd, atol=1e-6)
        assert ep.language == ["Pick up the red cube and move it to a goal position."]
        assert ep.task == "PickCube-v0" and ep.success is True
        assert max(dot_errors(ep).values()) < PX_TOL
    assert validate_store(store, decode_frames="all") == []


def test_rlds_jpeg_bytes_kept(tmp_path, rlds_jpeg):
    import tensorflow_datasets as tfds

    d, _ = rlds_jpeg
    report, store = convert(tmp_path, input=str(d), instruction="pick the cube")
    assert report.written == 1
    ep = store.episode(0)
    b = tfds.builder_from_directory(str(d))
    ds = b.as_dataset(split="train", decoders={"steps": {"observation": {"image": tfds.decode.SkipDecoding()}}})
    raw = [bytes(s["observation"]["image"]) for s in next(iter(tfds.as_numpy(ds)))["steps"]]
    cam = ep.cameras["main_camera"]
    assert [cam.encoded(t) for t in range(len(ep))] == raw  # byte for byte, not re-encoded
    assert cam.calibration["frames"] == "source JPEG bytes kept"
    assert ep.language == ["pick the cube"]
    assert max(dot_errors(ep).values()) < PX_TOL
