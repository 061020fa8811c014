"""Store-level curation: delete (tombstones) and undo, compact (killed at every stage), merge by reference."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from curation_fixtures import all_bytes, synthetic_store
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.store import compact, tombstones
from e2data.validate import validate_store

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


def _uid(ep) -> str:
    return f"{ep.record['run']}/{ep.record['key']}"


def snapshot(path) -> dict:
    """uid -> everything a reader sees of the episode, for the live episodes in index order."""
    s = e2data.open_store(path)
    return {_uid(ep): all_bytes(ep) for ep in s}


def assert_same(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for uid in a:
        for k, v in a[uid].items():
            if isinstance(v, list):
                assert v == b[uid][k], (uid, k)
            else:
                np.testing.assert_array_equal(v, b[uid][k], err_msg=f"{uid} {k}")


def _run(script: str, *args) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'tests'}"}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script), *map(str, args)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_delete_is_one_commit_hidden_at_once_and_undone(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=12, max_episodes_per_segment=5)
    before = snapshot(path)
    reader = e2data.open_store(path)  # opened before the delete: keeps its consistent view
    res = runner.invoke(app, ["delete", "--store", str(path), "--where", "task = 'pick' AND index < 6", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["episodes"] == [1, 3, 5] and out["deleted"] == 3 and out["remaining"] == 9
    after = snapshot(path)
    assert list(after) == [u for i, u in enumerate(before) if i not in (1, 3, 5)]
    assert_same({u: before[u] for u in after}, after)
    assert len(reader) == 12 and all_bytes(reader.episode(3))["ee_pose"].shape[0] == len(reader.episode(3))
    info = runner.invoke(app, ["info", "--store", str(path), "--json"])
    assert json.loads(info.stdout)["episodes"] == 9
    assert validate_store(e2data.open_store(path)) == []
    res = runner.invoke(app, ["delete", "--store", str(path), "--episodes", "0,8"])
    assert res.exit_code == 0 and "delete 2 episodes (7 remain)" in res.output
    # undo by --where over the deleted episodes, then everything
    res = runner.invoke(app, ["delete", "--store", str(path), "--undo", "--where", "task = 'pick'", "--json"])
    assert json.loads(res.stdout)["restored"] == 4  # 1, 3, 5 and 11 (the second delete's index 8)
    assert len(e2data.open_store(path)) == 11
    res = runner.invoke(app, ["delete", "--store", str(path), "--undo"])
    assert res.exit_code == 0 and "restore 1 episodes" in res.output
    assert_same(before, snapshot(path))
    res = runner.invoke(app, ["delete", "--store", str(path)])
    assert res.exit_code == 1 and "say what to delete" in res.output


def test_the_loader_stops_seeing_deleted_episodes(tmp_path):
    pytest.importorskip("torch")
    from e2data.learning.dataset import DataConfig, StoreDataset

    path = synthetic_store(tmp_path / "s.zarr", n=6)
    cfg = DataConfig(stores=[str(path)], val_fraction=0.0, horizon=4, image_size=16)
    assert len(StoreDataset(cfg, "all").episodes()) == 6
    tombstones.add(
        str(path), [tombstones.tombstone_id(e.segment, e.record["key"]) for e in list(e2data.open_store(path))[:2]]
    )
    ds = StoreDataset(cfg, "all")
    assert len(ds.episodes()) == 4 and ds[0]["episode"] == 0


def test_the_loader_trains_on_the_where_selection(tmp_path):
    """`train --where` goes through the one selection path: the loader keeps exactly the matching episodes,
    in each store of a mixture, and a bad expression is one line."""
    pytest.importorskip("torch")
    import dataclasses

    from e2data.curation.select import select_episodes
    from e2data.errors import E2DataError
    from e2data.learning.dataset import DataConfig, StoreDataset

    path = synthetic_store(tmp_path / "s.zarr", n=6)
    where = "success AND task = 'pick'"
    cfg = DataConfig(stores=[str(path)] * 2, val_fraction=0.0, horizon=4, image_size=16, where=where)
    wanted = select_episodes(e2data.open_store(path), where=where)
    assert wanted == [1, 5]
    assert StoreDataset(cfg, "all").episodes() == [(d, i) for d in (0, 1) for i in wanted]
    with pytest.raises(E2DataError, match="--where"):
        StoreDataset(dataclasses.replace(cfg, where="nope > 1"), "all")


def test_compact_rewrites_only_dead_segments_and_keeps_the_live_episodes(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=12, max_episodes_per_segment=4)  # 3 segments of 4
    s = e2data.open_store(path)
    segs = [s.episode(i).segment for i in (0, 4, 8)]
    assert len(set(segs)) == 3
    res = runner.invoke(
        app, ["delete", "--store", str(path), "--episodes", "1,2,8:12"]
    )  # 2 from the first, all of the last
    live = snapshot(path)
    size = sum(f.stat().st_size for f in Path(path, "segments").rglob("*") if f.is_file())
    res = runner.invoke(app, ["compact", "--store", str(path), "--min-age", "0", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert [old for old, _ in rep["rewritten"]] == [segs[0]] and rep["dead_episodes"] == 6
    assert set(rep["removed"]) == {segs[0], segs[2]}
    assert_same(live, snapshot(path))  # same episodes, same order, same bytes
    assert tombstones.read(e2data.open_store(path).root) == {}
    after = sum(f.stat().st_size for f in Path(path, "segments").rglob("*") if f.is_file())
    assert after < size and not Path(path, "segments", segs[0]).exists() and Path(path, "segments", segs[1]).exists()
    assert validate_store(e2data.open_store(path)) == []
    res = runner.invoke(app, ["delete", "--store", str(path), "--undo", "--json"])
    assert json.loads(res.stdout)["restored"] == 0  # compaction made the delete final
    res = runner.invoke(app, ["compact", "--store", str(path), "--min-age", "0", "--json"])
    assert json.loads(res.stdout)["rewritten"] == []  # nothing left to do


KILLED_WRITER = """
    import os, signal, sys
    from curation_fixtures import synthetic_store
    from e2data.store import writer
    original = writer._Segment.commit
    calls = []
    def commit_then_die(self, record):  # the harness: die at the 4th commit, after the rows were written
        calls.append(1)
        if len(calls) == 4:
            os.kill(os.getpid(), signal.SIGKILL)
        return original(self, record)
    writer._Segment.commit = commit_then_die
    synthetic_store(sys.argv[1], n=6, run_input="killed")
"""


def test_compact_drops_the_uncommitted_tail_of_a_killed_writer(tmp_path):
    path = tmp_path / "s.zarr"
    synthetic_store(path, n=2)
    r = _run(KILLED_WRITER, path)
    assert r.returncode == -signal.SIGKILL, r.stderr
    s = e2data.open_store(path)
    assert len(s) == 5  # 2 + the 3 committed before the kill
    killed = [n for n in os.listdir(Path(path, "segments")) if n.startswith("synthetic") and "zarr.json" != n]
    live = snapshot(path)
    rep = compact.compact(str(path), min_age=0)
    assert len(rep.rewritten) == 1 and rep.dead_episodes == 0  # only the killed writer's segment had a tail
    assert_same(live, snapshot(path))
    again = compact.compact(str(path), min_age=0)
    assert again.rewritten == [] and len(killed) == 2


COMPACT_AND_DIE = """
    import os, signal, sys
    from e2data.store.compact import compact
    stage, nth = sys.argv[2], int(sys.argv[3])
    seen = []
    def progress(name, segment):
        if name == stage:
            seen.append(segment)
            if len(seen) == nth:
                os.kill(os.getpid(), signal.SIGKILL)
    compact(sys.argv[1], min_age=0, progress=progress)
    print("finished")
"""


@pytest.mark.parametrize(
    "stage,nth",
    [
        ("written", 1),
        ("published", 1),
        ("written", 2),
        ("tombstones", 1),
        ("removing", 1),
        ("removing", 2),
        ("removed", 1),
    ],
)
def test_kill_9_during_compaction_leaves_the_same_live_episodes(tmp_path, stage, nth):
    path = synthetic_store(tmp_path / "s.zarr", n=12, max_episodes_per_segment=4)
    tombstones.add(
        str(path),
        [
            tombstones.tombstone_id(e.segment, e.record["key"])
            for e in e2data.open_store(path)
            if e.index in (0, 5, 9, 10)
        ],
    )
    live = snapshot(path)
    r = _run(COMPACT_AND_DIE, path, stage, nth)
    assert r.returncode == -signal.SIGKILL, (r.stdout, r.stderr)
    assert_same(live, snapshot(path))  # killed: still a valid store with the same live episodes
    assert validate_store(e2data.open_store(path)) == []
    compact.compact(str(path), min_age=0)  # run again: finishes the job
    assert_same(live, snapshot(path))
    assert tombstones.read(e2data.open_store(path).root) == {}
    assert len([n for n in os.listdir(Path(path, "segments")) if n != "zarr.json"]) == 3


def test_a_reader_open_during_compaction_keeps_a_consistent_view(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=8, max_episodes_per_segment=4)
    tombstones.add(
        str(path),
        [tombstones.tombstone_id(e.segment, e.record["key"]) for e in e2data.open_store(path) if e.index == 2],
    )
    live = snapshot(path)
    early = e2data.open_store(path)
    checked = []

    def progress(stage, segment):
        if stage in ("written", "published", "tombstones"):
            assert_same(live, snapshot(path))  # a fresh reader at this instant
            assert_same(live, {_uid(ep): all_bytes(ep) for ep in early})  # the reader opened before
            checked.append(stage)

    compact.compact(str(path), min_age=0, progress=progress)
    assert checked == ["written", "published", "tombstones"]
    assert_same(live, snapshot(path))


def test_compact_leaves_active_segments_alone(tmp_path):
    path = synthetic_store(tmp_path / "s.zarr", n=4)
    tombstones.add(
        str(path),
        [tombstones.tombstone_id(e.segment, e.record["key"]) for e in e2data.open_store(path) if e.index == 0],
    )
    rep = compact.compact(str(path))  # just written: a writer may still be appending
    assert rep.rewritten == [] and len(rep.skipped_active) == 1 and len(e2data.open_store(path)) == 3


def test_merge_duplicates_are_one_identity_source_id_and_content_options(tmp_path):
    """The same source + source id + content-changing options is one episode (kept once, from the first
    input, wherever the inputs were converted from); other content options make another episode; a
    selection option (success_only) changes nothing."""
    from synthetic import synthetic_episode

    from e2data.store import RunInfo, StoreWriter
    from e2data.store.merge import identity

    def store(name, input, options):
        w = StoreWriter(str(tmp_path / name), RunInfo(source="alpha", input=input, options=options))
        for i in range(2):
            w.write(synthetic_episode(T=6, seed=i, source_id=f"alpha-{i}"), key=str(i), ordinal=i)
        return tmp_path / name

    first = store("a.zarr", "/data/one", {"upright": True, "horizon": 8, "success_only": False})
    moved = store("b.zarr", "/elsewhere/two", {"upright": True, "horizon": 8, "success_only": True})
    raw = store("c.zarr", "/data/one", {"upright": False, "horizon": 8, "success_only": False})
    ids = {p.name: [identity(e) for e in e2data.open_store(p).index] for p in (first, moved, raw)}
    assert ids["a.zarr"] == ids["b.zarr"] and not set(ids["a.zarr"]) & set(ids["c.zarr"])
    res = runner.invoke(app, ["merge", "--out", str(tmp_path / "mix.zarr"), str(first), str(moved), str(raw), "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["episodes"] == 4 and rep["per_input"] == {str(first): 2, str(moved): 0, str(raw): 2}
    assert [(d["input"], d["episode"]) for d in rep["duplicates"]] == [
        (str(moved), "synthetic:alpha-0"),
        (str(moved), "synthetic:alpha-1"),
    ]
    res = runner.invoke(app, ["merge", "--out", str(tmp_path / "twice.zarr"), str(first), str(first), "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["per_input"] == {str(first): 2}  # an input named twice: once


def test_merge_references_detects_changes_and_keeps_duplicates_once(tmp_path):
    a = synthetic_store(tmp_path / "a.zarr", n=4, source="alpha")
    b = synthetic_store(tmp_path / "b.zarr", n=3, source="beta")
    synthetic_store(b, n=2, source="alpha", run_input="again")  # alpha-0 and alpha-1 again, in another store
    res = runner.invoke(app, ["merge", "--out", str(tmp_path / "mix.zarr"), str(a), str(b), "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["episodes"] == 7 and [d["episode"] for d in rep["duplicates"]] == ["alpha:alpha-0", "alpha:alpha-1"]
    mix = e2data.open_store(tmp_path / "mix.zarr")
    assert len(mix) == 7 and sorted(e.source for e in mix).count("alpha") == 4
    sa, sb = snapshot(a), snapshot(b)
    got = snapshot(tmp_path / "mix.zarr")
    assert_same({u: v for u, v in {**sa, **sb}.items() if u in got}, got)
    assert validate_store(mix) == []
    assert (
        sum(f.stat().st_size for f in Path(tmp_path, "mix.zarr").rglob("*") if f.is_file()) < 10_000
    )  # nothing copied
    # the merged store's own delete; the inputs are untouched
    res = runner.invoke(app, ["delete", "--store", str(tmp_path / "mix.zarr"), "--where", "source = 'beta'"])
    assert res.exit_code == 0 and len(e2data.open_store(tmp_path / "mix.zarr")) == 4 and len(e2data.open_store(b)) == 5
    # --copy: a self-contained store with the same bytes
    res = runner.invoke(app, ["merge", "--out", str(tmp_path / "copy.zarr"), str(a), str(b), "--copy"])
    assert res.exit_code == 0, res.output
    copied = snapshot(tmp_path / "copy.zarr")
    assert len(copied) == 7
    by_id = {(e.source, e.source_id): all_bytes(e) for e in e2data.open_store(tmp_path / "copy.zarr")}
    for e in e2data.open_store(a):
        assert by_id[(e.source, e.source_id)]["front/frames"] == all_bytes(e)["front/frames"]
        np.testing.assert_allclose(
            by_id[(e.source, e.source_id)]["front/targets"], e.cameras["front"].targets, atol=1e-6
        )
    # a changed input is detected: compacting b away from the referenced segment
    tombstones.add(
        str(b),
        [tombstones.tombstone_id(e.segment, e.record["key"]) for e in e2data.open_store(b) if e.source_id == "beta-0"],
    )
    compact.compact(str(b), min_age=0)
    with pytest.raises(e2data.errors.E2DataError, match="run e2data merge again"):
        e2data.open_store(tmp_path / "mix.zarr")
    res = runner.invoke(app, ["merge", "--out", str(tmp_path / "mix.zarr"), str(a)])
    assert res.exit_code == 1 and "already exists" in res.output
