"""The episode table and its SQL: columns, --where, query, the lock-down, and one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from curation_fixtures import synthetic_store
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.curation import sql
from e2data.curation.select import parse_indices, select_episodes
from e2data.errors import E2DataError
from e2data.validate import projection_flags

runner = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return e2data.open_store(synthetic_store(tmp_path_factory.mktemp("table") / "s.zarr", n=6))


def test_rows_carry_the_index_record(store):
    cols, rows = sql.query(store, "SELECT * FROM episodes ORDER BY index")
    r = [dict(zip(cols, x)) for x in rows]
    assert [x["index"] for x in r] == list(range(6))
    e = store.episode(4)
    assert r[4]["source_id"] == e.source_id and r[4]["length"] == len(e) and r[4]["task"] == "place"
    assert r[4]["cameras"] == ["front", "wrist"] and r[4]["calibrated"] is False and r[3]["success"] is False
    assert r[4]["calibration"]["front"]["calibrated"] is False and r[4]["calibration"]["wrist"]["version"] == "source"
    assert r[1]["duration"] == pytest.approx(float(e2data.open_store(store.path).episode(1).timestamps[-1]))
    assert r[1]["fps"] == pytest.approx(10.0)
    assert r[3]["meta_nested_a"] == 3 and r[3]["meta_scene_id"] == 1
    assert r[3]["meta_mixed"] == "3" and r[0]["meta_mixed"] == '"x"'  # mixed types become JSON text
    assert json.loads(r[2]["metadata"])["nested"] == {"a": 2}
    assert r[0]["uid"] == f"{e.record['run']}/0" and r[0]["deleted"] is False and r[0]["split"] is None


def test_where_selects(store):
    assert select_episodes(store, where="success AND length >= 10 AND task LIKE 'p%'") == [2, 4, 5]
    assert select_episodes(store, where="NOT calibrated") == [4]
    assert select_episodes(store, where="NOT calibration.front.calibrated") == [4]
    assert select_episodes(store, where="list_contains(cameras, 'wrist') AND meta_scene_id = 1") == [2, 3]
    assert select_episodes(store, where="success", episodes="0,3:6") == [0, 4, 5]
    assert select_episodes(
        store, where="index IN (SELECT index FROM cameras WHERE camera = 'front' AND NOT calibrated)"
    ) == [4]
    assert select_episodes(store) == list(range(6))
    assert parse_indices("3,7,10:12,-1", 20) == [3, 7, 10, 11, 19]
    with pytest.raises(E2DataError, match="episode 30 does not exist"):
        parse_indices("30", 20)


def test_geometry_table_is_the_validate_check(store):
    cols, rows = sql.query(store, "SELECT index, camera, ee_visible FROM geometry ORDER BY index, camera")
    for i, cam, frac in rows:
        ep = store.episode(i)
        assert frac == pytest.approx(float(np.mean(projection_flags(ep.cameras[cam], ep.ee_pose))))
    assert select_episodes(
        store, where="index IN (SELECT index FROM geometry WHERE camera = 'front' AND ee_visible >= 0.5)"
    ) == list(range(6))


@pytest.mark.parametrize(
    "text",
    [
        "SELECT * FROM read_csv('/etc/passwd')",
        "SELECT * FROM read_text('/etc/hostname')",
        "COPY episodes TO '/tmp/e2data-leak.csv'",
        "ATTACH '/tmp/e2data-leak.db'",
        "SET enable_external_access = true",
        "INSTALL httpfs",
        "LOAD httpfs",
        "SELECT * FROM 'https://example.com/x.parquet'",
        "DROP TABLE episodes",
        "CREATE TABLE x AS SELECT 1",
        "SELECT 1; SELECT 2",
    ],
)
def test_sql_is_locked_down(store, text, tmp_path):
    with pytest.raises(E2DataError) as err:
        sql.query(store, text)
    assert "\n" not in str(err.value)
    with pytest.raises(E2DataError):  # the same through --where (an injected second statement included)
        select_episodes(store, where=f"true); {text}; SELECT (1")


def test_cli_lists_queries_and_fails_in_one_line(store):
    res = runner.invoke(app, ["episodes", "--store", store.path, "--where", "NOT success", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [r["index"] for r in rows] == [3] and rows[0]["calibration"]["front"]["calibrated"] is True
    res = runner.invoke(app, ["episodes", "--store", store.path, "--where", "task = 'pick'", "--csv"])
    assert res.exit_code == 0 and res.stdout.splitlines()[0].startswith("index,key,run,uid,source")
    assert len(res.stdout.strip().splitlines()) == 4
    res = runner.invoke(app, ["episodes", "--store", store.path])
    assert res.exit_code == 0 and "6 of 6 episodes" in res.output
    res = runner.invoke(
        app,
        [
            "query",
            "--store",
            store.path,
            "SELECT task, count(*) AS n FROM episodes GROUP BY ALL ORDER BY task",
            "--json",
        ],
    )
    assert res.exit_code == 0 and json.loads(res.stdout) == [{"task": "pick", "n": 3}, {"task": "place", "n": 3}]
    res = runner.invoke(app, ["episodes", "--store", store.path, "--where", "lenght > 3"])
    assert res.exit_code == 1 and "--where 'lenght > 3'" in res.output and "lenght" in res.output
    assert len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    res = runner.invoke(app, ["query", "--store", store.path, "SELECT * FROM read_csv('/etc/passwd')"])
    assert res.exit_code == 1 and "disabled by configuration" in res.output


def _command_options():
    """command path -> its option names, for every command of the CLI (groups walked)."""
    import typer.main

    def walk(cmd, path):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                yield from walk(sub, path + (name,))
        else:
            yield " ".join(path), {o for p in cmd.params for o in getattr(p, "opts", [])}

    return dict(walk(typer.main.get_command(app), ()))


def test_every_command_that_selects_stored_episodes_takes_where():
    """One vocabulary: a command that selects stored episodes (by --split or a list of --episodes) also
    takes --where; the commands the issue names are among them."""
    commands = _command_options()
    # not stored episodes: a conversion's --episodes selects source items, eval's counts closed-loop runs
    selecting = {
        c
        for c, opts in commands.items()
        if not c.startswith(("convert", "eval")) and ("--split" in opts or "--episodes" in opts)
    }
    assert {
        "curate",
        "delete",
        "split",
        "stats",
        "view store",
        "train",
        "validate",
        "export lerobot",
        "episodes",
        "calibrate run",
    } <= selecting | {"split"}
    assert all("--where" in commands[c] for c in selecting | {"split"}), {
        c for c in selecting if "--where" not in commands[c]
    }


def _geometry_store(path):
    """The synthetic store plus one episode whose fixed camera looks away from the end-effector."""
    import dataclasses

    from synthetic import synthetic_episode

    from e2data import geometry
    from e2data.store import RunInfo, StoreWriter

    synthetic_store(path, n=3)
    ep = synthetic_episode(T=10, seed=7, source_id="away")
    front = ep.cameras["front"]
    turned = front.T_base_cam @ geometry.make_pose(
        np.diag([-1.0, 1.0, -1.0]), [0, 0, 0]
    )  # 180 deg about y: looks backwards
    ep.cameras["front"] = dataclasses.replace(front, T_base_cam=turned)
    StoreWriter(str(path), RunInfo(source="synthetic", input="away")).write(ep, key="away", ordinal=0)
    return path


def test_ee_visible_fraction_is_the_validate_check_and_deletes_doubtful_geometry(tmp_path):
    from e2data.validate import validate_store

    path = _geometry_store(tmp_path / "g.zarr")
    s = e2data.open_store(path)
    cols, rows = sql.query(s, "SELECT index, ee_visible_fraction, ee_in_front_fraction FROM episodes ORDER BY index")
    for i, visible, in_front in rows:
        ep = s.episode(i)  # the fixed, calibrated cameras: 'front' (wrist cameras are not checked)
        assert visible == pytest.approx(float(np.mean(projection_flags(ep.cameras["front"], ep.ee_pose))))
        assert in_front <= 1.0 and visible <= in_front
    fractions = {i: v for i, v, _ in rows}
    away = next(ep.index for ep in s if ep.source_id == "away")
    assert fractions.pop(away) == 0.0 and set(fractions.values()) == {1.0}
    flagged = {f.episode for f in validate_store(s, min_visible=0.5) if f.check.endswith("ee projects into image")}
    assert flagged == {away}
    # an episode without a fixed, calibrated camera has NULL (kept by a comparison, found by IS NULL)
    store6 = e2data.open_store(synthetic_store(tmp_path / "six.zarr", n=6))
    assert select_episodes(store6, where="ee_visible_fraction IS NULL") == [4]
    res = runner.invoke(app, ["delete", "--store", str(path), "--where", "ee_visible_fraction < 0.5"])
    assert res.exit_code == 0, res.output
    s = e2data.open_store(path)
    assert sorted(ep.source_id for ep in s) == ["synthetic-0", "synthetic-1", "synthetic-2"]
    assert validate_store(s) == []
    res = runner.invoke(
        app, ["validate", "--store", str(path), "--where", "ee_visible_fraction >= 0.5 AND task = 'pick'"]
    )
    assert res.exit_code == 0 and ": 1 episodes valid" in " ".join(res.output.split()), res.output
    res = runner.invoke(
        app, ["calibrate", "run", "--store", str(path), "--where", "ee_visible_fraction < 0.5", "--fixed", "front"]
    )
    assert res.exit_code == 1 and "selects no episode" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["delete", "--store", str(path), "--undo", "--where", "ee_visible_fraction < 0.5"])
    assert res.exit_code == 0, res.output  # the deleted episodes' geometry is read from their rows too
    assert sorted(ep.source_id for ep in e2data.open_store(path)) == [
        "away",
        "synthetic-0",
        "synthetic-1",
        "synthetic-2",
    ]
