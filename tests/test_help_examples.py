"""Every ``--help`` example runs here: the ``Example:`` of the app, of each group and of each command.

An example's text after ``Example:`` is its commands: alternatives separated by ``|``, ``&&`` chains, and a
trailing ``(remark)`` that is not a command. Each command runs in-process through the CLI, in order, in a fresh
folder holding ``store.zarr`` and ``s.zarr`` (copies of one small real Meta-world store: conftest.py's
``docs_store``, two 30-step episodes that do not succeed, plus one successful reach-v3 episode, so that
``--where success`` and ``NOT success`` both select something), and must exit 0. What the examples assume is
declared here, once, with the reason:

* ``INPUTS``: an example's input path -> this repository's fixture of that source, in its exact format.
* ``BEFORE``: what an example expects to exist first (a split before ``--split train``, a trained run before
  ``eval``, the stores ``merge`` merges), made by running other examples or writing fixtures.
* ``BOUNDS``: arguments appended to bound the cost (an option's last value wins): fewer steps, episodes, pixels.
  The example's own flags are still parsed and checked.
* ``NOT_RUN``: the few that cannot run here, and why; their flags are still checked against the command.
"""

from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from e2data.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def examples() -> dict[str, list[list[str]]]:
    """'<command>#<i>' -> the argv lists (chained with &&) of the i-th alternative of its Example, for the app
    ('' is its name), every group and every command. An alternative that several places show is kept once."""
    out, seen = {}, set()

    def walk(cmd, path):
        for text in (cmd.help or "", getattr(cmd, "epilog", None) or ""):
            if "Example:" not in text:
                continue
            body = " ".join(text.split("Example:", 1)[1].split())
            for i, alt in enumerate(re.split(r"\s+\|\s+(?=e2data )", body)):
                alt = re.sub(r"\s+\([^()]*\)$", "", alt.strip())  # a trailing remark
                chain = [shlex.split(part) for part in alt.split(" && ")]
                if alt not in seen:
                    seen.add(alt)
                    out[f"{' '.join(path)}#{i}"] = chain
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, (*path, name))

    walk(typer.main.get_command(app), ())
    return out


EXAMPLES = examples()

# An example's input -> the fixture it runs on here (a path in the repository, or written by BEFORE).
INPUTS = {
    "~/tensorflow_datasets/bridge_dataset/1.0.0": str(ROOT / "tests/data/bridge_dataset/1.0.0"),
    "DIR": str(ROOT / "tests/data/bridge_dataset/1.0.0"),  # `convert rlds --input DIR --inspect`
    "~/.cache/huggingface/lerobot/HuggingFaceVLA/libero": str(ROOT / "tests/data/lerobot/libero_like"),
}


def _h5(folder: Path) -> None:
    import maniskill_fixtures

    path = folder / "demos/PickCube-v1/motionplanning/trajectory.rgbd.pd_ee_delta_pose.physx_cpu.h5"
    maniskill_fixtures.write_h5(path, episodes=2, T=4)


def _maniskill_rlds(folder: Path) -> None:
    import maniskill_fixtures

    maniskill_fixtures.write_rlds(folder / "tensorflow_datasets", episodes=2, T=3)


def _demo(folder: Path) -> None:
    """demo.hdf5: the first 12 steps of demo_1 of tests/data/robosuite/lift_v14_2022 (a file the installed
    robosuite loads; all 482 steps replay in minutes here)."""
    import h5py

    with (
        h5py.File(ROOT / "tests/data/robosuite/lift_v14_2022/demo.hdf5") as src,
        h5py.File(folder / "demo.hdf5", "w") as dst,
    ):
        for k, v in src["data"].attrs.items():
            dst.require_group("data").attrs[k] = v
        demo = dst.create_group("data/demo_1")
        demo.attrs["model_file"] = src["data/demo_1"].attrs["model_file"]
        for name in ("actions", "states"):
            demo[name] = src["data/demo_1"][name][:12]


def _recordings(folder: Path) -> None:
    import ur5_fixtures

    ur5_fixtures.write_ur5_recordings(folder / "recordings", episodes=1, steps=6)


def _three_stores(folder: Path) -> None:
    for name in ("droid.zarr", "maniskill.zarr", "metaworld.zarr"):
        shutil.copytree(folder / "store.zarr", folder / name)


def _calibration_version(folder: Path) -> None:
    """v001: the store's own poses written as a calibration version (what `calibrate run --write` makes)."""
    import e2data
    from e2data.store import calibrations

    ep = e2data.open_store(folder / "store.zarr").episode(0)
    cam = ep.cameras["corner"]
    calibrations.write_version(
        str(folder / "store.zarr"),
        [(ep, {"corner": {"poses": cam.pose, "K": cam.K, "record": {"method": "test"}}})],
        {"method": "test"},
    )


SPLIT = EXAMPLES["split#0"][0]  # e2data split --store s.zarr ...
TRAIN = EXAMPLES["train#0"][0] + ["--steps", "1", "--batch-size", "2", "--loader-workers", "0", "--hidden", "8"]

# What an example expects to exist: argv lists to run and functions of the folder, in order.
BEFORE = {
    "stats#0": [SPLIT],  # --split train: the store's split must exist (the split example makes it)
    "export lerobot#0": [[("store.zarr" if a == "s.zarr" else a) for a in SPLIT]],
    "eval#0": [TRAIN],  # --checkpoint runs/reach: the run of the train example
    "train#1": [TRAIN],  # --init runs/reach: the run of the first train example
    "merge#0": [_three_stores],
    "merge#1": [_three_stores],
    "convert maniskill#0": [_h5],
    "convert robosuite#0": [_demo],
    "convert maniskill#1": [_maniskill_rlds],
    "convert custom#0": [_recordings],
    "calibrate activate#0": [_calibration_version],
}

# Arguments appended to bound an example's cost on a 2-core test machine (click keeps an option's last value).
SMALL_RENDER = ["--size", "32", "--max-steps", "5"]
BOUNDS = {
    "#0": ["--count", "2", *SMALL_RENDER],  # the app's example: 5 episodes of 224 px
    "convert metaworld#0": ["--count", "1", *SMALL_RENDER],
    "convert robosuite#0": ["--size", "16"],
    "convert robosuite#1": ["--count", "1", "--size", "16", "--max-steps", "3"],
    "convert maniskill#1": ["--items", "0:1"],
    "train#0": TRAIN[len(EXAMPLES["train#0"][0]) :],  # 3000 steps of batch 32
    "train#1": ["--steps", "1", "--batch-size", "2", "--loader-workers", "0"],  # 500 steps of batch 32
    "eval#0": ["--count", "1", "--max-steps", "2", "--videos", "0"],
    "export lerobot#0": ["--video", "none"],  # the AV1 encoder, run by tests/test_lerobot.py, is slow here
    "curate#0": ["--resize", "32"],
}

NOT_RUN = {
    "convert droid#0": "needs the DROID dataset and its calibration release (tests/test_droid.py converts fixtures "
    "in their format with these flags)",
    "convert libero#0": "needs the LIBERO simulator (the libero extra, not in `all`; tests/test_libero.py runs it)",
    "eval robosuite#0": "needs a policy trained on robosuite's cameras (tests/test_robosuite.py trains and "
    "evaluates one)",
    "calibrate#0": "needs a scene whose wrist camera rotates and shares a view with fixed cameras (wrist_cam, front, "
    "side); Meta-world's experts never rotate the hand. tests/test_calibrate.py calibrates such a scene",
    "view episode#2": "--serve waits until Ctrl-C (tests/test_view.py serves and stops)",
    "calibrate detector#0": "trains a network for 1500 steps on calibrated stores (tests/test_calibrate_fixed.py "
    "trains one on a generated store and calibrates with it)",
    "calibrate detector train#0": "trains for 1500 steps, then calibrates a store of fixed cameras "
    "(tests/test_calibrate_fixed.py runs both on a generated store)",
}


def _command(argv: list[str]):
    """The click command an argv (without 'e2data') runs, and the words that named it."""
    cmd, n = typer.main.get_command(app), 0
    while hasattr(cmd, "commands") and n < len(argv) and argv[n] in cmd.commands:
        cmd, n = cmd.commands[argv[n]], n + 1
    return cmd, n


def _check_flags(argv: list[str]) -> None:
    """Every option an example names is one of its command's (a retired spelling is not)."""
    cmd, _ = _command(argv)
    known = {
        o
        for p in cmd.params
        if not getattr(p, "hidden", False)
        for o in (*getattr(p, "opts", []), *getattr(p, "secondary_opts", []))
    }
    options = [a.split("=")[0] for a in argv if re.match(r"--?[a-zA-Z]", a)]
    unknown = [a for a in options if a not in known]
    assert not unknown, f"`{shlex.join(argv)}`: {unknown} are not options of this command"


def test_the_tables_name_real_examples():
    for table in (BEFORE, BOUNDS, NOT_RUN):
        assert set(table) <= set(EXAMPLES), set(table) - set(EXAMPLES)
    assert not set(NOT_RUN) & set(BOUNDS)
    assert len(EXAMPLES) >= 30  # every command has one


@pytest.fixture(scope="module")
def help_store(docs_store, tmp_path_factory) -> Path:
    """docs_store's store plus one successful reach-v3 episode (59 steps)."""
    from conftest import make_metaworld_store

    path = tmp_path_factory.mktemp("help") / "store.zarr"
    shutil.copytree(docs_store / "store.zarr", path)
    report = make_metaworld_store(path, tasks=("reach-v3",), episodes=1, max_steps=60)
    assert report.written == 1, report.failed
    return path


@pytest.fixture
def folder(help_store, tmp_path, monkeypatch) -> Path:
    shutil.copytree(help_store, tmp_path / "store.zarr")
    shutil.copytree(help_store, tmp_path / "s.zarr")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("E2DATA_STORE", raising=False)
    return tmp_path


def _run(argv: list[str], where: str) -> None:
    assert argv[0] == "e2data", f"{where}: an example runs e2data"
    res = runner.invoke(app, [INPUTS.get(a, a) for a in argv[1:]])
    assert res.exit_code == 0, f"{where}: `{shlex.join(argv)}` exited {res.exit_code}:\n{res.output}\n{res.exception!r}"


@pytest.mark.parametrize("name", sorted(EXAMPLES), ids=str)
def test_help_example_runs(name, folder):
    chain = EXAMPLES[name]
    for argv in chain:
        _check_flags(argv[1:])
    if name in NOT_RUN:
        pytest.skip(NOT_RUN[name])
    for step in BEFORE.get(name, []):
        step(folder) if callable(step) else _run(step, f"{name} (before)")
    for i, argv in enumerate(chain):
        _run(argv + (BOUNDS.get(name, []) if i == 0 else []), name)


def test_a_renamed_flag_fails_the_check():
    with pytest.raises(AssertionError, match=r"\['--episodes'\] are not options"):
        _check_flags(["convert", "metaworld", "--episodes", "3"])
    _check_flags(["convert", "metaworld", "--count", "3", "--no-upright"])
