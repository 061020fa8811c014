"""The command line: help with examples, kebab-case flags, defaults, one-line errors, exit codes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import typer.main
from typer.testing import CliRunner

import e2data
from e2data.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def all_commands():
    root = typer.main.get_command(app)

    def walk(cmd, path):
        yield path, cmd
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                yield from walk(sub, path + [name])

    return list(walk(root, []))


def test_every_command_has_help_with_an_example_and_kebab_flags():
    cmds = all_commands()
    names = {" ".join(p) for p, _ in cmds}
    assert {"convert metaworld", "info", "validate"} <= names
    for path, cmd in cmds:
        res = runner.invoke(app, path + ["--help"])
        assert res.exit_code == 0, (path, res.output)
        if not hasattr(cmd, "commands") or not path:
            assert "Example" in (cmd.epilog or "") + (cmd.help or ""), f"`e2data {' '.join(path)}` has no example"
        for p in cmd.params:
            for opt in p.opts:
                if opt.startswith("--"):
                    assert "_" not in opt and opt == opt.lower(), f"{path}: flag {opt} is not kebab-case"


def test_import_and_help_stay_light():
    code = (
        "import sys, e2data, e2data.cli\n"
        "from typer.testing import CliRunner\n"
        "CliRunner().invoke(e2data.cli.app, ['--help'])\n"
        "heavy = [m for m in ('tensorflow', 'torch', 'mujoco', 'metaworld', 'rerun', 'pycolmap', "
        "'tensorflow_datasets') if m in sys.modules]\n"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"importing e2data / --help imported {out}"


def test_convert_validate_info_end_to_end(tmp_path, monkeypatch):
    store = tmp_path / "cli.zarr"
    res = runner.invoke(
        app,
        [
            "convert",
            "metaworld",
            "--tasks",
            "reach-v3",
            "--count",
            "1",
            "--cameras",
            "corner",
            "--size",
            "32",
            "--max-steps",
            "12",
            "--out",
            str(store),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "1 episodes written" in " ".join(res.output.split())
    monkeypatch.setenv("E2DATA_STORE", str(store))  # --store defaults to $E2DATA_STORE
    res = runner.invoke(app, ["validate"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["info", "--json"])
    assert res.exit_code == 0 and '"episodes": 1' in res.output
    res = runner.invoke(app, ["validate", "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout) == {
        "store": str(store),
        "episodes": 1,
        "episodes_failed": 0,
        "failures": [],
        "uncalibrated": {},
    }
    # rerunning the same command resumes: nothing new, nothing duplicated
    res = runner.invoke(
        app,
        [
            "convert",
            "metaworld",
            "--tasks",
            "reach-v3",
            "--count",
            "1",
            "--cameras",
            "corner",
            "--size",
            "32",
            "--max-steps",
            "12",
            "--out",
            str(store),
        ],
    )
    assert res.exit_code == 0 and "1 already in the store" in " ".join(res.output.split())
    res = runner.invoke(
        app,
        [
            "convert",
            "metaworld",
            "--tasks",
            "reach-v3",
            "--count",
            "1",
            "--cameras",
            "corner",
            "--size",
            "32",
            "--max-steps",
            "12",
            "--out",
            str(store),
            "--json",
        ],
    )
    report = json.loads(res.stdout)
    assert (
        res.exit_code == 0 and report["store"] == str(store) and (report["written"], report["already_done"]) == (0, 1)
    )
    assert len(e2data.open_store(store)) == 1


def test_store_defaults_to_cwd(tmp_path, monkeypatch):
    monkeypatch.delenv("E2DATA_STORE", raising=False)
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["info"])
    assert res.exit_code == 1 and "no store at store.zarr" in " ".join(res.output.split())


def _run(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "e2data.cli", *args], capture_output=True, text=True, env=env, cwd=cwd)


@pytest.mark.parametrize(
    "args, message",
    [
        (["info", "--store", "/nonexistent/x.zarr"], "no store at /nonexistent/x.zarr"),
        (
            ["convert", "metaworld", "--tasks", "pick-plaec-v3", "--out", "{tmp}/a.zarr"],
            "unknown Meta-world task 'pick-plaec-v3'",
        ),
        (
            [
                "convert",
                "metaworld",
                "--tasks",
                "reach-v3",
                "--cameras",
                "nocam",
                "--size",
                "32",
                "--out",
                "{tmp}/b.zarr",
            ],
            "unknown Meta-world camera 'nocam'",
        ),
        (["convert", "metaworld", "--out", "{tmp}/foreign"], "is an existing directory that is not an e2data store"),
        (["convert", "metaworld", "--out", "/proc/x.zarr"], "--out /proc/x.zarr: cannot create directory"),
        (["convert", "metaworld", "--shard", "3/2", "--out", "{tmp}/c.zarr"], "--shard '3/2'"),
        (["validate", "--store", "{tmp}/foreign"], "is not an e2data store"),
    ],
)
def test_bad_input_is_one_line_without_traceback(tmp_path, args, message):
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "data.bin").write_bytes(b"x")
    res = _run(*[a.replace("{tmp}", str(tmp_path)) for a in args])
    assert res.returncode != 0
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout
    assert message in " ".join(res.stderr.split()), res.stderr
    for name in ("a.zarr", "b.zarr", "c.zarr"):
        assert not (tmp_path / name).exists(), f"{name} was created by a failing command"


@pytest.mark.parametrize("name", ["no[/]such.zarr", "a [[fx, s, cx]] [bold]b[/bold] [red].zarr"])
def test_markup_in_user_text_prints_verbatim(tmp_path, name):
    """Paths and messages are never parsed as rich markup: no MarkupError, no lost [bracketed] text."""
    res = _run("info", "--store", str(tmp_path / name))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 1 and len(lines) == 1, res.stderr
    assert (
        lines[0]
        == f"error: no store at {tmp_path / name}: the path does not exist (convert data first, or pass --store)"
    )


def test_help_texts_escape_their_brackets():
    """Help goes through rich markup (ours); a bare [default: x] there would vanish from --help."""
    import re

    for path, cmd in all_commands():
        for p in getattr(cmd, "params", []):
            assert not re.search(r"(?<!\\)\[[a-z#/@]", getattr(p, "help", None) or ""), (path, p.name, p.help)
    res = runner.invoke(app, ["convert", "maniskill", "--help"], env={"COLUMNS": "300"})
    assert "[default: the JSON's control_freq, else 20 Hz]" in res.output


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["validate", "--store", "{store}", "--episodes", "-2:"],
            "--episodes '-2:': expected non-negative range bounds",
        ),
        (["validate", "--store", "{store}", "--episodes", "3:1"], "--episodes '3:1': expected start <= stop"),
        (
            ["view", "store", "--store", "{store}", "--episodes", ":-1"],
            "--episodes ':-1': expected non-negative range bounds",
        ),
        (
            ["convert", "metaworld", "--tasks", "", "--out", "{tmp}/t.zarr"],
            "--tasks: expected at least one Meta-world task",
        ),
        (
            ["convert", "metaworld", "--tasks", " , ", "--out", "{tmp}/t.zarr"],
            "--tasks: expected at least one Meta-world task",
        ),
        (
            ["convert", "metaworld", "--size", "100000", "--out", "{tmp}/t.zarr"],
            "Invalid value for '--size': Input should be less than or equal to 4096",
        ),
        (
            ["convert", "libero", "--input", "{tmp}", "--size", "100000", "--out", "{tmp}/t.zarr"],
            "Invalid value for '--size': Input should be less than or equal to 4096",
        ),
        (
            ["eval", "metaworld", "--checkpoint", "{tmp}/x.pt", "--size", "100000"],
            "Invalid value for '--size': Input should be less than or equal to 4096",
        ),
        (
            ["eval", "robosuite", "--checkpoint", "{tmp}/x.pt", "--size", "100000"],
            "Invalid value for '--size': Input should be less than or equal to 4096",
        ),
        (
            ["convert", "robosuite", "--size", "100000", "--out", "{tmp}/t.zarr"],
            "Invalid value for '--size': Input should be less than or equal to 4096",
        ),
        (["view", "episode", "7", "--store", "{store}"], "episode 7 does not exist: the store"),
        (["view", "episode", "-7", "--store", "{store}"], "episode -7 does not exist: the store"),
    ],
)
def test_bad_options_are_refused_up_front_in_one_line(metaworld_store, tmp_path, args, message):
    res = runner.invoke(app, [a.replace("{tmp}", str(tmp_path)).replace("{store}", str(metaworld_store)) for a in args])
    text = " ".join(res.output.split())
    assert res.exit_code in (1, 2) and message in text, res.output
    assert "Traceback" not in res.output and not (tmp_path / "t.zarr").exists()


def test_view_episode_accepts_a_negative_index(metaworld_store, tmp_path):
    """`view episode -1` is the last episode (an index, not an unknown option)."""
    png = tmp_path / "last.png"
    res = runner.invoke(app, ["view", "episode", "-1", "--store", str(metaworld_store), "--snapshot", str(png)])
    n = len(e2data.open_store(metaworld_store))
    assert res.exit_code == 0 and f"(episode {n - 1}, step 0)" in " ".join(res.output.split()), res.output
    assert png.stat().st_size > 0


def test_unknown_source_is_rejected():
    res = _run("convert", "nosuchsource")
    assert res.returncode != 0 and "Traceback" not in res.stderr
    assert "nosuchsource" in res.stderr


def test_dask_workers_give_the_same_episodes_as_one_process(tmp_path):
    args = [
        "convert",
        "metaworld",
        "--tasks",
        "reach-v3",
        "--count",
        "3",
        "--cameras",
        "corner",
        "--size",
        "32",
        "--max-steps",
        "6",
    ]
    one = _run(*args, "--out", str(tmp_path / "one.zarr"))
    assert one.returncode == 0, one.stderr
    par = _run(*args, "--workers", "2", "--out", str(tmp_path / "par.zarr"))
    assert par.returncode == 0, par.stderr
    a, b = e2data.open_store(tmp_path / "one.zarr"), e2data.open_store(tmp_path / "par.zarr")
    assert [e.source_id for e in a] == [e.source_id for e in b] == [f"reach-v3/{i:05d}" for i in range(3)]
    assert len(b.segments) == 2  # each worker wrote its own segment
    import numpy as np

    for ea, eb in zip(a, b):
        np.testing.assert_allclose(ea.ee_pose, eb.ee_pose)
