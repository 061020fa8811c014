"""`e2data split`: deterministic, stable as the store grows, grouped by task or scene, stored by name."""

from __future__ import annotations

import json

import pytest
from curation_fixtures import synthetic_store
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.curation import splits
from e2data.curation.select import select_episodes

runner = CliRunner()


def test_hash_rule_and_fractions():
    recs = [{"source": "droid", "source_id": f"ep{i}", "task": f"t{i % 50}", "metadata": {}} for i in range(4000)]
    d = {"val": 0.05, "test": 0.1, "by": "episode", "seed": 0}
    parts = [splits.part_of(r, d) for r in recs]
    assert parts == [splits.part_of(r, d) for r in recs]  # deterministic
    assert abs(parts.count("val") / 4000 - 0.05) < 0.015 and abs(parts.count("test") / 4000 - 0.1) < 0.02
    other_seed = [splits.part_of(r, {**d, "seed": 1}) for r in recs]
    assert other_seed != parts
    by_task = [splits.part_of(r, {**d, "by": "task"}) for r in recs]
    for t in range(50):  # every episode of a task lands in the same part
        assert len({p for r, p in zip(recs, by_task) if r["task"] == f"t{t}"}) == 1
    scene = {"source": "droid", "source_id": "x", "task": "a", "metadata": {"scene_id": 7}}
    assert splits.group_key(scene, "scene") == "scene:7"


def test_the_loader_uses_the_split_hash():
    pytest.importorskip("torch")
    from e2data.learning import episodes

    assert episodes.split_values is splits.split_values  # one definition
    assert splits.split_values(3, ["metaworld:s1", "x:y"]).tolist() == [
        splits.split_value(3, "metaworld:s1"),
        splits.split_value(3, "x:y"),
    ]
    # the value the loader has always used: sha1("<seed>:<source>:<source_id>")
    import hashlib

    h = hashlib.sha1(b"3:metaworld:s1").digest()
    assert splits.split_value(3, "metaworld:s1") == int.from_bytes(h[:8], "little") / 2.0**64


def test_stored_split_is_stable_when_the_store_grows(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=12)
    res = runner.invoke(app, ["split", "--store", str(path), "--val", "0.25", "--test", "0.25", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert sum(summary["episodes"].values()) == 12 and summary["by"] == "episode"
    before = splits.assignment(e2data.open_store(path))
    synthetic_store(path, n=12, run_input="more", seed0=100)  # another run adds 12 episodes
    s = e2data.open_store(path)
    after = splits.assignment(s)
    assert len(after) == 24 and all(after[uid] == p for uid, p in before.items())
    val = select_episodes(s, split="val")
    assert val and val == select_episodes(s, where="split = 'val'")
    assert set(val) | set(select_episodes(s, split="train")) | set(select_episodes(s, split="test")) == set(range(24))
    res = runner.invoke(app, ["episodes", "--store", str(path), "--split", "test", "--json"])
    assert {r["split"] for r in json.loads(res.stdout)} == {"test"}
    # a second named split (by task, only successful episodes) becomes the default
    res = runner.invoke(
        app,
        [
            "split",
            "--store",
            str(path),
            "--val",
            "0.5",
            "--test",
            "0",
            "--by",
            "task",
            "--name",
            "tasks",
            "--where",
            "success",
        ],
    )
    assert res.exit_code == 0, res.output
    s = e2data.open_store(path)
    a = splits.assignment(s)
    assert len(a) == len(select_episodes(s, where="success"))
    tasks = {s.episode(i).task: s.episode(i) for i in range(len(s))}
    assert len({a[f"{e.record['run']}/{e.record['key']}"] for e in tasks.values() if e.success}) >= 1
    assert splits.definition(s)[0] == "tasks" and set(splits.definitions(s.root)[1]) == {"default", "tasks"}


def test_bad_options_are_one_line(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=3)
    for args, msg in (
        (["--val", "0.6", "--test", "0.5"], "val + test < 1"),
        (["--by", "robot"], "--by 'robot'"),
        (["--where", "nope = 1"], "--where 'nope = 1'"),
    ):
        res = runner.invoke(app, ["split", "--store", str(path), *args])
        assert res.exit_code == 1 and msg in res.output and len(res.output.strip().splitlines()) == 1, res.output
    s = e2data.open_store(path)
    with pytest.raises(e2data.errors.E2DataError, match="no split yet"):
        select_episodes(s, split="val")
