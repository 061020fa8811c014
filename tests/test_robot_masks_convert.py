"""`convert robosuite|libero|metaworld --robot-mask`: the converters store each camera's robot mask, through the
real CLI, the real simulators on EGL and a real store, tiny (a few steps, 48-64 px).

Per source, read back from the store: (a) the stored end-effector projected through the stored K and T_base_cam
lands on or beside gripper pixels (label 2) at every step where the gripper is in view, and the same check fails
on the mask flipped upside down and on the mask transposed; (b) labels only {0, 1, 2} and `e2data validate`
passes; (c) `info --json` counts the masks and `episodes --where has_robot_mask` selects the episodes; (d) a run
without `--robot-mask` stores no mask array and the same frame bytes. Ground truth is the stored geometry, never
the mask code.

robosuite replays real demonstration files (tests/data/robosuite, PROVENANCE.md there), cut to a few states:
the 1.4 file through the installed task environment, the 1.0 file from its own model (``replay: model``).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_robot_masks import RADIUS, ee_distances

from e2data.sim.masks import ARM, GRIPPER, SCENE

DATA = Path(__file__).parent / "data" / "robosuite"
SIZE = 48
METAWORLD_SIZE = 64  # Meta-world's gripper covers a few pixels of the corner view at 48 px
STEPS = 10


def installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


needs_robosuite = [
    pytest.mark.robosuite,
    pytest.mark.skipif(not installed("robosuite"), reason="needs the robosuite extra"),
]
needs_metaworld = pytest.mark.skipif(not installed("metaworld"), reason="needs the metaworld extra")


def robosuite_test(fn):
    for mark in needs_robosuite:
        fn = mark(fn)
    return fn


def libero_available() -> bool:
    from e2data.converters.libero_setup import available

    return installed("robosuite") and available()


needs_libero = [
    pytest.mark.libero,
    pytest.mark.skipif(not libero_available(), reason="needs the LIBERO extra"),
]


def libero_test(fn):
    for mark in needs_libero:
        fn = mark(fn)
    return fn


def cli(*args):
    from typer.testing import CliRunner

    from e2data.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def convert(source: str, out: Path, *args, mask: bool = True) -> Path:
    res = cli("convert", source, *args, *(["--robot-mask"] if mask else []), "--out", out)
    assert res.exit_code == 0, res.output
    return out


def episodes(path: Path) -> dict:
    import e2data

    store = e2data.open_store(path)
    return {store.episode(i).source_id: store.episode(i) for i in range(len(store))}


# --------------------------------------------------------------------------- the checks
def ee_on_gripper(ep, camera: str, turn=lambda m: m) -> bool:
    """Whether the stored end-effector projects within RADIUS px of the gripper pixels of ``turn(masks)`` at
    every step where the gripper is seen (at least half of them)."""
    cam = ep.cameras[camera]
    d = ee_distances_all(turn(cam.robot_mask), cam.K, cam.pose, ep.ee_pose)
    return len(d) >= len(ep) / 2 and max(d) <= RADIUS


def check_ee_on_gripper(ep, cameras) -> None:
    """(a): the check passes on every camera, and fails on some camera when the masks are flipped upside down or
    transposed (rows for columns). A wrist camera alone may not tell: its gripper can be symmetric about the
    image centre, where the end-effector projects (Meta-world's gripperPOV)."""
    for c in cameras:
        assert ee_on_gripper(ep, c), f"{ep.source_id} {c}: the gripper label is not where the end-effector projects"
    for name, turn in (("flipped", lambda m: m[:, ::-1]), ("transposed", lambda m: m.transpose(0, 2, 1))):
        assert not all(ee_on_gripper(ep, c, turn) for c in cameras), f"{ep.source_id}: the {name} masks pass too"


def ee_distances_all(masks, K, pose, ee) -> list[float]:
    """Per step where the end-effector projects into the image and the mask shows the gripper (K per step)."""
    out = []
    for t in range(len(masks)):
        if (masks[t] == GRIPPER).any():
            out += ee_distances(masks[t : t + 1], K[t], pose[t : t + 1], ee[t : t + 1])
    return out


def check_store(path: Path, cameras) -> dict:
    """(a), (b) and (c) on every episode and camera of a store converted with --robot-mask; its episodes."""
    eps = episodes(path)
    assert eps
    for ep in eps.values():
        assert set(ep.cameras) == set(cameras)
        for c in cameras:
            masks = ep.cameras[c].robot_mask
            frame = ep.cameras[c].frame(0)
            assert masks is not None and masks.dtype == np.uint8
            assert masks.shape == (len(ep), *frame.shape[:2]), (ep.source_id, c, masks.shape)
            assert set(np.unique(masks).tolist()) <= {SCENE, ARM, GRIPPER}
        check_ee_on_gripper(ep, cameras)
    res = cli("validate", "--store", path)
    assert res.exit_code == 0, res.output
    res = cli("info", "--store", path, "--json")
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["robot_mask"] == {"episodes": len(eps), "cameras": {c: len(eps) for c in cameras}}
    res = cli("episodes", "--store", path, "--where", "has_robot_mask", "--json")
    assert res.exit_code == 0, res.output
    assert sorted(row["source_id"] for row in json.loads(res.stdout)) == sorted(eps)
    return eps


def check_plain(plain: Path, masked: dict) -> None:
    """(d): the run without --robot-mask has no mask array, and the same frames byte for byte."""
    eps = episodes(plain)
    assert sorted(eps) == sorted(masked)
    for key, ep in eps.items():
        for c, cam in ep.cameras.items():
            assert cam.robot_mask is None
            other = masked[key].cameras[c]
            assert [cam.encoded(t) for t in range(len(ep))] == [other.encoded(t) for t in range(len(ep))], (key, c)
    res = cli("info", "--store", plain, "--json")
    assert json.loads(res.stdout)["robot_mask"]["episodes"] == 0, res.output
    res = cli("episodes", "--store", plain, "--where", "has_robot_mask", "--json")
    assert res.exit_code == 0 and json.loads(res.stdout) == [], res.output
    assert not list(Path(plain).glob("segments/*/cameras/*/robot_mask"))


# --------------------------------------------------------------------------- robosuite replay
def cut_demo(src: Path, dst: Path, start: int, steps: int) -> Path:
    """``dst``/demo.hdf5: ``src``'s first demo with states and actions ``start:start+steps`` (its attributes
    and a 1.0 file's models/ folder as they are); a replay sets every state, so any window replays."""
    import h5py

    dst.mkdir(parents=True)
    with h5py.File(src, "r") as f, h5py.File(dst / "demo.hdf5", "w") as g:
        data = g.create_group("data")
        data.attrs.update(dict(f["data"].attrs))
        demo = f["data/demo_1"]
        out = data.create_group("demo_1")
        out.attrs.update(dict(demo.attrs))
        for name, ds in demo.items():
            out.create_dataset(name, data=ds[start : start + steps])
    if (src.parent / "models").is_dir():
        shutil.copytree(src.parent / "models", dst / "models")
    return dst / "demo.hdf5"


ROBOSUITE_CAMERAS = ("agentview", "robot0_eye_in_hand")


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    root = tmp_path_factory.mktemp("robosuite_replay")
    for name in ("lift_v14_2022", "lift_panda"):
        cut_demo(DATA / name / "demo.hdf5", root / "in" / name, start=150, steps=STEPS)
    args = ("--input", root / "in", "--cameras", ",".join(ROBOSUITE_CAMERAS), "--size", SIZE)
    masked = convert("robosuite", root / "masked.zarr", *args)
    plain = convert("robosuite", root / "plain.zarr", *args, mask=False)
    return masked, plain


@robosuite_test
def test_robosuite_replay_stores_masks(replayed):
    masked, plain = replayed
    eps = check_store(masked, ROBOSUITE_CAMERAS)
    assert {e.metadata["replay"] for e in eps.values()} == {"env", "model"}  # both replay paths
    assert all(len(e) == STEPS for e in eps.values())
    check_plain(plain, eps)


# --------------------------------------------------------------------------- robosuite --generate
@robosuite_test
def test_robosuite_generate_stores_masks_for_another_arm(tmp_path):
    args = ("--generate", "--robot", "UR5e", "--task", "Lift", "--count", 1, "--max-steps", STEPS)
    args += ("--cameras", ",".join(ROBOSUITE_CAMERAS), "--size", SIZE)
    eps = check_store(convert("robosuite", tmp_path / "masked.zarr", *args), ROBOSUITE_CAMERAS)
    assert [e.robot for e in eps.values()] == ["ur5e"]
    check_plain(convert("robosuite", tmp_path / "plain.zarr", *args, mask=False), eps)


@robosuite_test
def test_a_model_without_robot_prefixes_cannot_be_masked():
    """robosuite 0.x models name their robot bodies without robot/mount/gripper prefixes: asking for their masks
    is one line, not an empty mask."""
    from e2data.errors import E2DataError
    from e2data.sim.mujoco_replay import mask_bodies

    with pytest.raises(E2DataError, match="robosuite 0.x model: its robot bodies are not named"):
        mask_bodies("robosuite 0.x", [])


@robosuite_test
def test_a_model_without_robot_bodies_has_no_mask():
    """The recorder's lookup refuses a model none of whose geoms is on a robot body (here a body named as
    Meta-world's), instead of rendering masks of scene only."""
    import mujoco

    from e2data.errors import E2DataError
    from e2data.sim.masks import robosuite_bodies
    from e2data.sim.robosuite import robot_lookup

    xml = "<mujoco><worldbody><body name='base'><geom size='0.1'/></body></worldbody></mujoco>"
    with pytest.raises(
        E2DataError,
        match=r"no geom of the model belongs to a robot body \(bodies named gripper0_\*, robot0_\*, mount0_\*\)",
    ):
        robot_lookup(mujoco.MjModel.from_xml_string(xml), robosuite_bodies())
    renamed = xml.replace("'base'", "'robot0_base'")
    assert robot_lookup(mujoco.MjModel.from_xml_string(renamed), robosuite_bodies()).geom.tolist() == [ARM]


# --------------------------------------------------------------------------- LIBERO
@pytest.fixture(scope="module")
def libero_demo(tmp_path_factory):
    """The LIBERO demo file of tests/test_libero.py (libero_fixtures: demo_0 succeeds on replay)."""
    if not libero_available():
        pytest.skip("needs the LIBERO extra")
    import libero_fixtures

    folder = tmp_path_factory.mktemp("libero_raw")
    return libero_fixtures.make_fixture(folder, size=SIZE)


@libero_test
def test_libero_stores_masks(libero_demo, tmp_path):
    args = ("--input", libero_demo["path"], "--suite", "libero_spatial", "--items", "0:1", "--size", SIZE)
    args += ("--cameras", ",".join(ROBOSUITE_CAMERAS))
    eps = check_store(convert("libero", tmp_path / "masked.zarr", *args), ROBOSUITE_CAMERAS)
    assert len(eps) == 1
    check_plain(convert("libero", tmp_path / "plain.zarr", *args, mask=False), eps)


@libero_test
def test_libero_direct_mode_cannot_have_masks(libero_demo, tmp_path):
    res = cli("convert", "libero", "--input", libero_demo["path"], "--no-sim", "--robot-mask", "--out", tmp_path / "s")
    assert res.exit_code == 1, res.output
    text = " ".join(res.output.split())
    assert "--robot-mask needs the simulator (--mode sim)" in text and "Traceback" not in res.output


# --------------------------------------------------------------------------- Meta-world
METAWORLD_CAMERAS = ("corner", "gripperPOV")


@needs_metaworld
def test_metaworld_stores_masks_and_resumes(tmp_path):
    """The turned corner camera and the wrist camera; a run stopped after its first episode resumes with the
    second only."""
    args = ("--tasks", "pick-place-v3", "--count", 2, "--max-steps", 30, "--size", METAWORLD_SIZE)
    args += ("--cameras", ",".join(METAWORLD_CAMERAS))
    out = tmp_path / "masked.zarr"
    convert("metaworld", out, *args, "--items", "0:1")  # as a run killed after its first commit leaves it
    res = cli("convert", "metaworld", *args, "--robot-mask", "--out", out, "--json")
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert (report["written"], report["already_done"]) == (1, 1), report
    eps = check_store(out, METAWORLD_CAMERAS)
    assert len(eps) == 2
    assert all(e.cameras["corner"].calibration.get("upright") for e in eps.values())  # turned like its frame
    check_plain(convert("metaworld", tmp_path / "plain.zarr", *args, mask=False), eps)
