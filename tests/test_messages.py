"""What the commands say (issue 27): empty or lopsided splits, a named split kept unless --replace, an empty
validation part, dropped idle steps, segments too young to compact, --fps checked once, a missing input said
the same way by every source before any heavy import, library chatter kept off the terminal, tables that fit,
CSV floats, help texts, the --inspect guess for xyz+rpy states."""

from __future__ import annotations

import json
from pathlib import Path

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
