"""`e2data convert rlds`: real BridgeData V2 episodes with the shipped spec, tfds-written fixtures in the exact
feature layout of the other shipped specs, a property per convention that fails when the spec flips it,
uncalibrated cameras, sharding by file, --inspect and bad-input one-liners."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("tensorflow_datasets")

sys.path.insert(0, str(Path(__file__).parent))
import rlds_fixtures  # noqa: E402

from e2data import geometry, open_store  # noqa: E402
from e2data.converters import make_converter  # noqa: E402
from e2data.converters.rlds_spec import SPECS_DIR  # noqa: E402
from e2data.converters.spec_vocabulary import SpecError  # noqa: E402
from e2data.pipeline import run_conversion  # noqa: E402
from e2data.validate import validate_store  # noqa: E402

BRIDGE = Path(__file__).parent / "data" / "bridge_dataset" / "1.0.0"
POS_TOL, ROT_TOL = 1e-5, 1e-5  # float32 features


def convert(tmp_path, input, spec, name="s.zarr", **kw):
    out = tmp_path / name
    report = run_conversion(make_converter("rlds", input=str(input), spec=str(spec)), str(out), **kw)
    return report, (open_store(str(out)) if (out / "zarr.json").exists() else None)


def edited_spec(tmp_path, shipped: str, edit) -> Path:
    spec = yaml.safe_load((SPECS_DIR / f"{shipped}.yaml").read_text())
    edit(spec)
    path = tmp_path / f"{shipped}_edited.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def read_source(path: Path) -> list[dict]:
    """The dataset read independently, with plain tfds (JPEG bytes undecoded)."""
    import tensorflow_datasets as tfds

    b = tfds.builder_from_directory(str(path))
    obs = b.info.features["steps"]["observation"]
    skip = {k: tfds.decode.SkipDecoding() for k in obs.keys() if type(obs[k]).__name__ == "Image"}
    return [
        {"steps": list(ex["steps"])}
        for ex in tfds.as_numpy(b.as_dataset(split="train", decoders={"steps": {"observation": skip}}))
    ]


# ----------------------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bridge")
    report, store = convert(tmp, BRIDGE, "bridge")
    return report, store, read_source(BRIDGE)


def test_real_bridge_episodes_convert_with_the_shipped_spec(bridge):
    report, store, source = bridge
    assert report.written == len(source) == 25 and not report.failed, report.failed
    for ep in store:
        steps = source[ep.metadata["rlds"]["index"]]["steps"]
        state = np.stack([s["observation"]["state"] for s in steps]).astype(np.float64)
        # the spec's conventions: xyz metres + extrinsic 'xyz' Euler radians; gripper 1 open .. 0 closed
        np.testing.assert_allclose(ep.ee_pose[:, :3, 3], state[:, :3], atol=POS_TOL)
        R = geometry.pose_from_pos_euler(state[:, :3], state[:, 3:6], seq="xyz")[:, :3, :3]
        assert geometry.rotation_angle(ep.ee_pose[:, :3, :3], R).max() < ROT_TOL
        np.testing.assert_allclose(ep.gripper, np.clip(state[:, 6], 0, 1), atol=1e-6)
        np.testing.assert_allclose(ep.timestamps, np.arange(len(steps)) / 5.0)
        assert ep.language == [steps[0]["language_instruction"].decode()]
        assert ep.success is None and ep.metadata["success_source"].startswith("unknown")
        assert "Euler order" in ep.metadata["spec_notes"]
        for name, cam in ep.cameras.items():
            assert cam.calibrated is False and cam.calibration["pose"].startswith("none: unknown extrinsics")
            assert cam.calibration["K_default"] is True
            np.testing.assert_allclose(cam.pose, np.tile(np.eye(4), (len(cam), 1, 1)))
            assert [cam.encoded(t) for t in range(len(cam))] == [bytes(s["observation"][name]) for s in steps]


def test_real_bridge_store_validates_with_uncalibrated_cameras(bridge):
    _, store, _ = bridge
    assert validate_store(store, decode_frames="all") == []


# ----------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def fractal(tmp_path_factory):
    truths = [rlds_fixtures.truth(seed) for seed in range(3)]
    path = rlds_fixtures.write_rlds(
        tmp_path_factory.mktemp("fractal"),
        "fractal20220817_data",
        "0.1.0",
        rlds_fixtures.fractal_features(),
        [rlds_fixtures.fractal_example(t) for t in truths],
        num_shards=2,
    )
    return path, truths


@pytest.fixture(scope="module")
def autolab(tmp_path_factory):
    truths = [rlds_fixtures.truth(seed, T=4) for seed in (10, 11)]
    joints = np.linspace(-1, 1, 24).reshape(4, 6)
    path = rlds_fixtures.write_rlds(
        tmp_path_factory.mktemp("autolab"),
        "berkeley_autolab_ur5",
        "0.1.0",
        rlds_fixtures.autolab_features(),
        [rlds_fixtures.autolab_example(t, joints) for t in truths],
    )
    return path, truths, joints


@pytest.fixture(scope="module")
def bridge_layout(tmp_path_factory):
    truths = [rlds_fixtures.truth(seed) for seed in (20, 21)]
    path = rlds_fixtures.write_rlds(
        tmp_path_factory.mktemp("bridge_layout"),
        "bridge_dataset",
        "1.0.0",
        rlds_fixtures.bridge_features(),
        [rlds_fixtures.bridge_example(t) for t in truths],
    )
    return path, truths


def _errors(store, truths) -> dict:
    out = {"pos": 0.0, "rot": 0.0, "gripper": 0.0}
    for ep in store:
        tr = truths[ep.metadata["rlds"]["index"]]
        out["pos"] = max(out["pos"], float(np.abs(ep.ee_pose[:, :3, 3] - tr.position).max()))
        out["rot"] = max(
            out["rot"], float(geometry.rotation_angle(ep.ee_pose[:, :3, :3], tr.rotation.as_matrix()).max())
        )
        out["gripper"] = max(out["gripper"], float(np.abs(ep.gripper - tr.openness).max()))
    return out


def test_fixtures_have_the_real_feature_layout(bridge_layout):
    import tensorflow_datasets as tfds

    real = tfds.builder_from_directory(str(BRIDGE)).info.features
    fixture = tfds.builder_from_directory(str(bridge_layout[0])).info.features
    assert fixture.to_json() == real.to_json()


def test_fractal_spec_recovers_the_truth_and_its_flips_fail(fractal, tmp_path):
    path, truths = fractal
    _, store = convert(tmp_path, path, "fractal")
    e = _errors(store, truths)
    assert e["pos"] < POS_TOL and e["rot"] < ROT_TOL and e["gripper"] < 1e-6, e
    wxyz = edited_spec(tmp_path, "fractal", lambda s: s["ee_pose"].update(format="quat_wxyz"))
    assert _errors(convert(tmp_path, path, wxyz, "wxyz.zarr")[1], truths)["rot"] > 0.1
    polarity = edited_spec(tmp_path, "fractal", lambda s: s["gripper"].update(open=1, closed=0))
    assert _errors(convert(tmp_path, path, polarity, "polarity.zarr")[1], truths)["gripper"] > 0.5


def test_autolab_spec_recovers_the_truth_and_its_flips_fail(autolab, tmp_path):
    path, truths, joints = autolab
    report, store = convert(tmp_path, path, "berkeley_autolab_ur5")
    e = _errors(store, truths)
    assert e["pos"] < POS_TOL and e["rot"] < ROT_TOL, e
    ep = store.episode(0)
    np.testing.assert_allclose(ep.joints, joints, atol=1e-6)
    assert ep.cameras["hand_image"].wrist and not ep.cameras["image"].wrist
    assert not any(c.calibrated for c in ep.cameras.values())
    shifted = edited_spec(
        tmp_path, "berkeley_autolab_ur5", lambda s: s["ee_pose"].update(key="steps/observation/robot_state[5:12]")
    )
    report, _ = convert(tmp_path, path, shifted, "shifted.zarr")
    assert report.written == 0 and "unit quaternions" in report.failed[0][1]  # joint 5 + xyz + 3 of 4 is no quaternion


def test_euler_sequence_flip_fails(bridge_layout, tmp_path):
    path, truths = bridge_layout
    e = _errors(convert(tmp_path, path, "bridge")[1], truths)
    assert e["pos"] < POS_TOL and e["rot"] < ROT_TOL and e["gripper"] < 1e-6, e
    intrinsic = edited_spec(tmp_path, "bridge", lambda s: s["ee_pose"].update(euler_order="XYZ"))
    assert _errors(convert(tmp_path, path, intrinsic, "XYZ.zarr")[1], truths)["rot"] > 0.05


def test_colour_order_flip_fails(bridge_layout, tmp_path):
    path, _ = bridge_layout
    _, store = convert(tmp_path, path, "bridge")
    img = store.episode(0).cameras["image_0"].frame(0)
    assert img[4, 4, 0] > 200 and img[4, 4, 2] < 60  # the red square is red: RGB kept
    bgr = edited_spec(tmp_path, "bridge", lambda s: s["cameras"]["image_0"].update(color="bgr"))
    img = convert(tmp_path, path, bgr, "bgr.zarr")[1].episode(0).cameras["image_0"].frame(0)
    assert img[4, 4, 2] > 200 and img[4, 4, 0] < 60


def test_known_camera_geometry_is_stored_calibrated(bridge_layout, tmp_path):
    path, truths = bridge_layout
    T_base_cam = geometry.pose_from_pos_rotvec(np.array([0.8, 0.0, 0.5]), np.array([2.2, 0.0, 0.0]))
    spec = edited_spec(
        tmp_path,
        "bridge",
        lambda s: s["cameras"]["image_0"].update(
            intrinsics={"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 31.5}, extrinsics={"T_base_cam": T_base_cam.tolist()}
        ),
    )
    store = convert(tmp_path, path, spec)[1]
    cam = store.episode(0).cameras["image_0"]
    assert cam.calibrated and not store.episode(0).cameras["image_1"].calibrated
    np.testing.assert_allclose(cam.pose[0], T_base_cam, atol=1e-12)
    np.testing.assert_allclose(cam.K[0], [[60, 0, 31.5], [0, 60, 31.5], [0, 0, 1]])


def test_shards_deal_out_whole_files(fractal, tmp_path):
    path, _ = fractal
    conv = make_converter("rlds", input=str(path), spec="fractal")
    groups = {it.key: it.group for it in conv.items()}
    assert len(set(groups.values())) == 2
    parts = [convert(tmp_path, path, "fractal", f"p{i}.zarr", shard=(i, 2))[1] for i in range(2)]
    keys = [{groups[f"train/{ep.metadata['rlds']['index']:06d}"] for ep in p} for p in parts]
    assert keys == [{0}, {1}]


# ----------------------------------------------------------------------------------------- bad input
def test_missing_feature_and_bad_slice_stop_with_one_line(fractal, tmp_path):
    path, _ = fractal
    spec = edited_spec(tmp_path, "fractal", lambda s: s["gripper"].update(key="steps/observation/gripper_state"))
    with pytest.raises(SpecError) as exc:
        make_converter("rlds", input=str(path), spec=str(spec))
    msg = str(exc.value)
    assert msg.startswith(
        "fractal20220817_data: spec fractal_edited: steps/observation/gripper_state: expected a feature"
    ), msg
    spec = edited_spec(
        tmp_path, "fractal", lambda s: s["ee_pose"].update(key="steps/observation/base_pose_tool_reached[7:14]")
    )
    with pytest.raises(SpecError, match=r"\[7:14\]: expected a slice inside the feature's last axis of 7"):
        make_converter("rlds", input=str(path), spec=str(spec))
    with pytest.raises(SpecError, match="dataset: written for bridge_dataset, the input is fractal20220817_data"):
        make_converter("rlds", input=str(path), spec="bridge")


def test_bad_episodes_are_skipped_with_dataset_episode_key_and_expectation(tmp_path):
    truths = [rlds_fixtures.truth(seed, T=4) for seed in (30, 31, 32)]
    examples = [
        rlds_fixtures.fractal_example(truths[0]),
        rlds_fixtures.fractal_example(truths[1], zero_quaternion_at=2),
        rlds_fixtures.fractal_example(truths[2]),
    ]
    examples[2]["steps"][1]["observation"]["gripper_closed"][:] = 3.0  # outside the declared 0 .. 1
    path = rlds_fixtures.write_rlds(
        tmp_path / "bad", "fractal20220817_data", "0.1.0", rlds_fixtures.fractal_features(), examples
    )
    report, store = convert(tmp_path, path, "fractal")
    assert report.written == 1 and len(store) == 1
    failed = dict(report.failed)
    assert failed["train/000001"].startswith(
        "episode fractal20220817_data:train[1]: steps/observation/base_pose_tool_reached: unit quaternions"
    ), failed
    assert "steps/observation/gripper_closed: values between open=0 and closed=1" in failed["train/000002"], failed


def test_cli_inspect_convert_and_one_line_errors(tmp_path):
    from typer.testing import CliRunner

    from e2data.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["convert", "rlds", "--input", str(BRIDGE), "--inspect"])
    assert r.exit_code == 0, r.output
    skeleton = yaml.safe_load(r.output)
    assert skeleton["dataset"] == "bridge_dataset" and set(skeleton["cameras"]) == {f"image_{k}" for k in range(4)}
    assert skeleton["language"]["keys"] == ["steps/language_instruction"] and "steps/observation/state" in r.output
    out = tmp_path / "cli.zarr"
    r = runner.invoke(
        app, ["convert", "rlds", "--input", str(BRIDGE), "--spec", "bridge", "--items", "0:3", "--out", str(out)]
    )
    assert r.exit_code == 0 and len(open_store(str(out))) == 3, r.output
    r = runner.invoke(app, ["convert", "rlds", "--input", str(BRIDGE), "--out", str(out)])
    assert r.exit_code == 1 and "--spec" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["convert", "rlds", "--input", str(BRIDGE), "--spec", "nosuch", "--out", str(out)])
    assert r.exit_code == 1 and "shipped RLDS spec (berkeley_autolab_ur5, bridge, fractal)" in r.output
    r = runner.invoke(app, ["convert", "rlds", "--help"])
    assert r.exit_code == 0 and "Example:" in r.output


def test_the_reader_imports_tensorflow_without_keras_and_keras_still_loads():
    """TensorFlow's eager Keras import (1.5-2 s per process) is skipped; ``tf.keras`` and ``import keras`` work."""
    import subprocess

    code = (
        "import sys; import e2data.converters.rlds_reader as r; assert 'keras' not in sys.modules; "
        "assert 'keras.src.optimizers' not in sys.modules; import tensorflow as tf; "
        "assert r.tf is tf and tf.keras.layers.Dense(2)(tf.zeros((1, 3))).shape == (1, 2); "
        "import keras.src.optimizers; print('ok')"
    )
    res = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr
