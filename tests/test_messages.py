"""What the commands say (issue 27): empty or lopsided splits, a named split kept unless --replace, an empty
validation part, dropped idle steps, segments too young to compact, --fps checked once, a missing input said
the same way by every source before any heavy import, library chatter kept off the terminal, tables that fit,
CSV floats, help texts, the --inspect guess for xyz+rpy states."""

from __future__ import annotations

import json
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from curation_fixtures import synthetic_store
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.curation import splits

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _lines(text: str, start: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith(start)]


# ------------------------------------------------------------------------------------------------- split
def test_split_warns_on_an_empty_part_with_the_fraction_that_fills_it(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=6)
    seed = next(  # a seed that leaves both val and test empty at 5 % each, as on the 6-episode demo store
        k
        for k in range(200)
        if all(
            splits.part_of({"source": e.source, "source_id": e.source_id}, {"val": 0.05, "test": 0.05, "seed": k})
            == "train"
            for e in e2data.open_store(path)
        )
    )
    res = runner.invoke(app, ["split", "--store", str(path), "--val", "0.05", "--test", "0.05", "--seed", str(seed)])
    assert res.exit_code == 0, res.output
    (val,) = _lines(res.stderr, "warning: val is empty")
    (test,) = _lines(res.stderr, "warning: test is empty")
    assert "--val 0.05 puts none of the 6 episodes there" in val, val
    # the suggested fraction does put an episode there (the other fraction unchanged)
    suggested = float(val.split("; --val ")[1].split()[0])
    args = ["split", "--store", str(path), "--seed", str(seed), "--replace", "--json"]
    res = runner.invoke(app, [*args, "--val", str(suggested), "--test", "0.05"])
    assert json.loads(res.stdout)["episodes"]["val"] >= 1, res.output
    suggested = float(test.split("; --test ")[1].split()[0])
    res = runner.invoke(app, [*args, "--val", "0.05", "--test", str(suggested)])
    summary = json.loads(res.stdout)
    assert summary["episodes"]["test"] >= 1 and not any("test is empty" in w for w in summary["warnings"])


def test_split_by_task_warns_with_the_real_fractions(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=6)  # two tasks, pick and place
    definition = {"val": 0.0, "test": 0.3, "by": "task"}
    seed = next(  # a seed that puts one of the two tasks (half the episodes) in test
        k
        for k in range(200)
        if sorted(splits.part_of({"task": t}, {**definition, "seed": k}) for t in ("pick", "place"))
        == ["test", "train"]
    )
    res = runner.invoke(
        app, ["split", "--store", str(path), "--val", "0", "--test", "0.3", "--by", "task", "--seed", str(seed)]
    )
    assert res.exit_code == 0, res.output
    (line,) = _lines(res.stderr, "warning: lopsided split")
    assert "train 50%, val 0%, test 50% of 6 episodes in 2 tasks" in line and "each task goes to one part" in line


def test_split_keeps_a_named_split_unless_replace(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=6)
    base = ["split", "--store", str(path)]
    assert runner.invoke(app, [*base, "--val", "0.3", "--test", "0.2"]).exit_code == 0
    assert runner.invoke(app, [*base, "--val", "0.3", "--test", "0.2"]).exit_code == 0  # the same: written again
    res = runner.invoke(app, [*base, "--val", "0.5", "--test", "0"])
    assert res.exit_code == 1 and len(res.output.strip().splitlines()) == 1, res.output
    assert "already has a split of that name (--val 0.3 --test 0.2" in res.output and "--replace" in res.output
    assert splits.definition(e2data.open_store(path))[1]["val"] == 0.3  # nothing written
    assert runner.invoke(app, [*base, "--val", "0.5", "--test", "0", "--name", "other"]).exit_code == 0
    assert runner.invoke(app, [*base, "--val", "0.5", "--test", "0", "--replace"]).exit_code == 0
    assert splits.definitions(e2data.open_store(path).root)[1]["default"]["val"] == 0.5


# ----------------------------------------------------------------------------------------------- compact
def test_compact_says_when_segments_are_too_young_and_how_to_force_it(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=6)
    assert runner.invoke(app, ["delete", "--store", str(path), "--episodes", "0:2"]).exit_code == 0
    res = runner.invoke(app, ["compact", "--store", str(path)])
    assert res.exit_code == 0 and "nothing to rewrite" in res.stdout, res.output
    assert "written in the last 600 s" in res.stdout and "--min-age 0" in res.stdout
    res = runner.invoke(app, ["compact", "--store", str(path), "--dry-run", "--min-age", "0"])
    assert "would rewrite 1 segment (2 deleted episodes dropped" in res.stdout, res.output
    assert "MiB reclaimed" not in res.stdout and len(e2data.open_store(path)) == 4
    res = runner.invoke(app, ["compact", "--store", str(path), "--min-age", "0"])
    assert "1 segment rewritten; 2 deleted episodes dropped; 1 old segment removed" in res.stdout, res.output
    res = runner.invoke(app, ["compact", "--store", str(path), "--min-age", "0", "--json"])
    assert json.loads(res.stdout)["removed"] == []  # the replaced segment is gone: nothing left to remove
    res = runner.invoke(app, ["compact", "--store", str(path), "--min-age", "0"])
    assert res.stdout.strip().endswith("nothing to compact"), res.output


# ------------------------------------------------------------------------------------------------ export
def test_export_fps_is_checked_once_up_front_with_the_rates_that_divide(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=4)  # 10 Hz
    out = tmp_path / "lr"
    res = runner.invoke(
        app, ["export", "lerobot", "--store", str(path), "--out", str(out), "--video", "none", "--fps", "3"]
    )
    assert res.exit_code == 1 and len(res.output.strip().splitlines()) == 1, res.output  # no line per episode
    assert "--fps 3: the store runs at 10 Hz" in res.output and "divides it: 10, 5, 2, 1" in res.output
    assert not out.exists() and not Path(f"{out}.partial").exists()
    res = runner.invoke(
        app, ["export", "lerobot", "--store", str(path), "--out", str(out), "--video", "none", "--fps", "5"]
    )
    assert res.exit_code == 0, res.output


def test_export_of_a_split_part_without_a_split_says_to_make_one(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=2)
    res = runner.invoke(
        app, ["export", "lerobot", "--store", str(path), "--out", str(tmp_path / "lr"), "--split", "train"]
    )
    assert res.exit_code == 1 and "has no split yet (run e2data split first)" in res.output, res.output


# ------------------------------------------------------------------------------------------------ curate
def test_curate_trim_idle_reports_the_dropped_steps(tmp_path):
    from synthetic import synthetic_episode

    from e2data.store import RunInfo, StoreWriter

    src = tmp_path / "s.zarr"
    w = StoreWriter(str(src), RunInfo(source="synthetic", input="idle"))
    for i, T in enumerate((40, 20)):
        ep = synthetic_episode(T=T, seed=i, source_id=f"idle-{i}")
        if i == 0:  # the arm stops: from step 27 on its velocity is unchanged, an idle run the rule removes
            ep.joints[26:] = ep.joints[25]
        w.write(ep, key=str(i), ordinal=i)
    out = tmp_path / "trimmed.zarr"
    res = runner.invoke(app, ["curate", "--store", str(src), "--out", str(out), "--trim-idle", "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    dropped = report["idle_steps_dropped"]
    assert sorted(dropped.values()) == [0, 13] and report["steps"] == 60 - 13, report
    lengths = {ep.source_id: len(ep) for ep in e2data.open_store(out)}
    assert lengths == {"idle-0": 27, "idle-1": 20}
    res = runner.invoke(app, ["curate", "--store", str(src), "--out", str(tmp_path / "t2.zarr"), "--trim-idle"])
    assert "13 idle steps dropped by --trim-idle (1 of 2 episodes trimmed)" in res.stdout, res.output
    res = runner.invoke(app, ["curate", "--store", str(out), "--out", str(tmp_path / "copy.zarr"), "--json"])
    assert json.loads(res.stdout)["idle_steps_dropped"] == {}  # a copy without --trim-idle drops nothing
    assert sorted(len(ep) for ep in e2data.open_store(tmp_path / "copy.zarr")) == [20, 27]


# ------------------------------------------------------------------------------------------------- train
def test_train_says_when_the_val_part_is_empty(tmp_path):
    pytest.importorskip("torch")
    path = synthetic_store(tmp_path / "s.zarr", n=4)
    seed = next(  # a seed that leaves the val part empty at 10 %
        k
        for k in range(200)
        if all(
            splits.part_of({"source": e.source, "source_id": e.source_id}, {"val": 0.1, "seed": k}) == "train"
            for e in e2data.open_store(path)
        )
    )
    args = ["split", "--store", str(path), "--val", "0.1", "--test", "0", "--seed", str(seed)]
    assert runner.invoke(app, args).exit_code == 0
    tiny = ["--hidden", "16", "--image-size", "16", "--horizon", "2", "--batch-size", "2", "--threads", "1"]
    res = runner.invoke(
        app,
        ["train", "--store", str(path), "--split", "train", "--steps", "1", "--out", str(tmp_path / "run"), *tiny],
    )
    assert res.exit_code == 0, res.output
    (said,) = [line for line in res.stderr.splitlines() if "no validation" in line]
    assert said.startswith("no validation: no val samples in"), said
    assert "no validation (no val samples" in res.stdout, res.stdout


# ----------------------------------------------------------------------------------------- missing input
def _missing_input_argv(source, missing: str, out: str) -> list[str]:
    """``convert <source> --input MISSING`` with a placeholder for each other required option."""
    import dataclasses

    from e2data.converters.options import flag_of

    argv = ["convert", source.name, "--input", missing, "--out", out]
    for f in dataclasses.fields(source.options):
        flag = flag_of(f)
        if f.name != "input" and flag.cli and (flag.required or f.default is dataclasses.MISSING):
            argv += [flag.name(f.name), "x"]
    return argv


def _sources_with_an_input():
    import dataclasses

    from e2data.converters import sources

    return [
        s
        for s in sources().values()
        if s.options is not None and "input" in {f.name for f in dataclasses.fields(s.options)}
    ]


@pytest.mark.parametrize("source", _sources_with_an_input(), ids=lambda s: s.name)
def test_a_missing_input_is_said_the_same_way_by_every_source(source, tmp_path):
    missing = str(tmp_path / "missing")
    res = runner.invoke(app, _missing_input_argv(source, missing, str(tmp_path / "out.zarr")))
    assert res.exit_code == 1, res.output
    (line,) = res.output.strip().splitlines()
    assert line.startswith(f"error: --input {missing}: no such file or folder (expected ") and line.endswith(")")
    assert not (tmp_path / "out.zarr").exists()


def test_convert_droid_with_a_missing_input_imports_no_tensorflow(tmp_path):
    code = (
        "import sys\n"
        "from e2data.cli import main\n"
        f"sys.argv = ['e2data', 'convert', 'droid', '--input', {str(tmp_path / 'missing')!r}, '--out', 'x.zarr']\n"
        "try:\n    main()\nexcept SystemExit as e:\n    code = e.code\n"
        "heavy = sorted(m for m in ('tensorflow', 'tensorflow_datasets', 'torch', 'zarr') if m in sys.modules)\n"
        "print(code, heavy)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=_env()
    )
    assert res.stdout.strip().splitlines()[-1] == "1 []", (res.stdout, res.stderr)
    assert "no such file or folder" in res.stderr


def _env() -> dict:
    import os

    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


# ------------------------------------------------------------------------------------------------- quiet
def _e2data(*args, cwd) -> subprocess.CompletedProcess:
    env = {k: v for k, v in _env().items() if k not in ("SVT_LOG", "TF_CPP_MIN_LOG_LEVEL")}
    return subprocess.run(
        [sys.executable, "-m", "e2data.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env=env,
    )


def test_the_av1_encoder_banner_shows_only_with_verbose(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=1)
    export = ["export", "lerobot", "--store", path, "--video", "av1", "--cameras", "front"]
    quiet = _e2data(*export, "--out", tmp_path / "a", cwd=tmp_path)
    assert quiet.returncode == 0, quiet.stderr
    assert "Svt[" not in quiet.stderr and not _lines(quiet.stderr, "warning"), quiet.stderr
    loud = _e2data("--verbose", *export, "--out", tmp_path / "b", cwd=tmp_path)
    assert loud.returncode == 0 and "Svt[info]: SVT [version]" in loud.stderr, loud.stderr


def test_rlds_inspect_prints_no_library_warnings(tmp_path):
    res = _e2data("convert", "rlds", "--input", ROOT / "tests/data/bridge_dataset/1.0.0", "--inspect", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip() == "", res.stderr  # tensorflow-datasets' deprecation lines (absl) included


# ---------------------------------------------------------------------------------------------- inspect
def test_inspect_guesses_xyz_rpy_gripper_for_bridge_state(tmp_path):
    import yaml

    bridge = ROOT / "tests/data/bridge_dataset/1.0.0"
    res = runner.invoke(app, ["convert", "rlds", "--input", str(bridge), "--inspect"])
    assert res.exit_code == 0, res.output
    skeleton = yaml.safe_load(res.stdout)
    shipped = yaml.safe_load((ROOT / "e2data/specs/rlds/bridge.yaml").read_text())
    assert skeleton["ee_pose"]["key"] == shipped["ee_pose"]["key"] == "steps/observation/state[0:6]"
    assert skeleton["ee_pose"]["format"] == shipped["ee_pose"]["format"] == "euler"
    assert skeleton["ee_pose"]["angle_unit"] == "rad" and skeleton["ee_pose"]["euler_order"] == "TODO"
    assert skeleton["gripper"]["key"] == shipped["gripper"]["key"] == "steps/observation/state[6]"


def test_pose_layout_tells_quaternions_from_rpy_and_gripper():
    import numpy as np
    from scipy.spatial.transform import Rotation

    from e2data.converters.rlds_inspect import pose_layout

    rng = np.random.default_rng(0)
    xyz = rng.uniform(-0.5, 0.5, (20, 3))
    quat = Rotation.random(20, random_state=1).as_quat()
    rpy = Rotation.random(20, random_state=2).as_euler("xyz")
    grip = rng.uniform(0, 1, (20, 1))
    assert pose_layout(np.hstack([xyz, quat]), 7) == "quat"
    assert pose_layout(np.hstack([xyz, quat, grip]), 8) == "quat"
    assert pose_layout(np.hstack([xyz, rpy, grip]), 7) == "rpy_gripper"
    assert pose_layout(np.hstack([xyz, rpy, grip + 2]), 7) is None  # the last value is not a gripper in [0, 1]
    assert pose_layout(np.hstack([xyz, 5 * rpy, grip]), 7) is None  # 3:6 are not angles


# ------------------------------------------------------------------------------------------------ tables
def test_csv_floats_print_in_their_shortest_form(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=2)  # 6 and 8 steps at 0.1 s: the float64 step sums
    res = runner.invoke(app, ["episodes", "--store", str(path), "--columns", "index,duration,fps", "--csv"])
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines() == ["index,duration,fps", "0,0.5,10.0", "1,0.7,10.0"], res.stdout
    exact = json.loads(runner.invoke(app, ["episodes", "--store", str(path), "--json"]).stdout)
    assert exact[1]["duration"] == 0.7000000000000001  # --json keeps the value exactly


def test_episode_tables_fit_the_terminal_and_go_whole_to_a_pipe(tmp_path, monkeypatch):
    import io

    from rich.console import Console

    from e2data.commands import episodes

    path = synthetic_store(tmp_path / "s.zarr", n=3)
    res = runner.invoke(app, ["episodes", "--store", str(path)])  # stdout is not a terminal here
    assert res.exit_code == 0 and "…" not in res.stdout, res.stdout
    header = next(line for line in res.stdout.splitlines() if "index" in line)
    assert all(c in header for c in episodes.LIST_COLUMNS) and len(header) > 80

    screen, notes = io.StringIO(), io.StringIO()  # an 80-column terminal
    monkeypatch.setattr(episodes, "out", Console(file=screen, width=80, force_terminal=True, color_system=None))
    monkeypatch.setattr(episodes, "console", Console(file=notes, width=200, color_system=None))
    assert runner.invoke(app, ["episodes", "--store", str(path)]).exit_code == 0
    table = screen.getvalue().splitlines()
    assert max(map(len, table)) <= 80 and "…" not in screen.getvalue(), screen.getvalue()
    assert "source_id" in screen.getvalue() and "synthetic-0" in screen.getvalue()
    assert notes.getvalue().startswith("left out to fit 80 columns: cameras") and "--columns" in notes.getvalue()
    screen.truncate(0)
    assert runner.invoke(app, ["episodes", "--store", str(path), "--columns", "index,robot"]).exit_code == 0
    assert "robot" in screen.getvalue() and "synthetic-arm" in screen.getvalue()


# -------------------------------------------------------------------------------------------------- help
def _commands():
    import typer.main

    def walk(cmd, path):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                yield from walk(sub, [*path, name])
        else:
            yield path, cmd

    return list(walk(typer.main.get_command(app), []))


def test_help_texts_have_no_text_lost_to_markup():
    """A ``[word ...]`` in a help text is rich markup unless escaped (``\\[``): the text would vanish."""
    import re

    tag = re.compile(r"(?<!\\)\[[a-z#/@][^\[]*?\]")
    lost = [
        (" ".join(path), where, m)
        for path, cmd in _commands()
        for where, text in [("help", cmd.help), ("epilog", cmd.epilog)] + [(p.name, p.help) for p in cmd.params]
        for m in tag.findall(text or "")
    ]
    assert lost == []


def test_help_paragraphs_wrap_at_the_terminal_width_not_mid_sentence():
    width = 80
    broken = []
    for path, _ in _commands():
        res = runner.invoke(app, [*path, "--help"], env={"COLUMNS": str(width), "TERMINAL_WIDTH": str(width)})
        assert res.exit_code == 0, (path, res.output)
        lines = res.stdout.splitlines()
        usage = next(i for i, line in enumerate(lines) if line.strip().startswith("Usage:"))
        end = next(i for i, line in enumerate(lines) if line.startswith("╭"))
        text = [line.strip() for line in lines[usage + 1 : end]]
        for a, b in zip(text, text[1:]):
            if a and b and not b.startswith(("- ", "* ")):  # b continues a's paragraph
                if len(a) + 1 + len(b.split()[0]) <= width - 3:  # b's first word would have fitted on a
                    broken.append((" ".join(path), a))
    assert broken == []


# ----------------------------------------------------------------------------------------------- screenshots
def _best_match(image: np.ndarray, frame: np.ndarray, sizes) -> float:
    """The best normalised correlation of ``frame`` (RGB), resized to each of ``sizes`` (square), in ``image``."""
    import cv2

    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    template = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY)
    return max(
        float(cv2.matchTemplate(gray, cv2.resize(template, (s, s)).astype(np.float32), cv2.TM_CCOEFF_NORMED).max())
        for s in sizes
        if s <= min(gray.shape)
    )


def test_the_docs_screenshots_show_the_cameras_as_stored(tmp_path):
    """docs/img/view.png and view_snapshot.png (docs/img/make_view.py) show the Meta-world corner cameras the
    way the converter stores them now (upright): each fixed camera's stored frame at the screenshots' step is
    found in both images as it is, and not turned by 180 degrees."""
    pytest.importorskip("metaworld")
    import cv2
    from conftest import make_metaworld_store

    spec = runpy.run_path(str(ROOT / "docs/img/make_view.py"))
    frame = spec["FRAME"]
    path = tmp_path / "s.zarr"
    report = make_metaworld_store(
        path, tasks=("pick-place-v3",), episodes=1, size=64, max_steps=frame + 1, cameras=spec["CAMERAS"]
    )
    assert report.written == 1, report.failed
    ep = e2data.open_store(path).episode(0)
    fixed = [c for c in ep.cameras if not ep.cameras[c].wrist]
    assert {"corner", "corner2"} <= set(fixed) and ep.metadata["upright"] == ["corner", "corner2"]
    for name in ("view_snapshot.png", "view.png"):
        image = cv2.imread(str(ROOT / "docs/img" / name))
        if image.shape[1] > 1000:  # the viewer's window: matched at half size
            image = cv2.resize(image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        for camera in fixed:
            stored = ep.cameras[camera].frame(frame)
            upright = _best_match(image, stored, range(100, 260, 4))
            turned = _best_match(image, stored[::-1, ::-1], range(100, 260, 4))
            assert upright > 0.8 and upright > turned + 0.3, (name, camera, upright, turned)
