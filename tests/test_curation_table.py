"""The episode table and its SQL: columns, --where, query, the lock-down, and one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.curation import sql
from e2data.curation.select import parse_indices, select_episodes
from e2data.errors import E2DataError
from e2data.validate import projection_flags

from curation_fixtures import synthetic_store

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
    assert select_episodes(store, where="index IN (SELECT index FROM cameras WHERE camera = 'front' AND NOT calibrated)") == [4]
    assert select_episodes(store) == list(range(6))
    assert parse_indices("3,7,10:12,-1", 20) == [3, 7, 10, 11, 19]
    with pytest.raises(E2DataError, match="episode 30 does not exist"):
        parse_indices("30", 20)


def test_geometry_table_is_the_validate_check(store):
    cols, rows = sql.query(store, "SELECT index, camera, ee_visible FROM geometry ORDER BY index, camera")
    for i, cam, frac in rows:
        ep = store.episode(i)
        assert frac == pytest.approx(float(np.mean(projection_flags(ep.cameras[cam], ep.ee_pose))))
    assert select_episodes(store, where="index IN (SELECT index FROM geometry WHERE camera = 'front' AND ee_visible >= 0.5)") == list(range(6))


@pytest.mark.parametrize("text", [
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
])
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
    res = runner.invoke(app, ["query", "--store", store.path, "SELECT task, count(*) AS n FROM episodes GROUP BY ALL ORDER BY task", "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout) == [{"task": "pick", "n": 3}, {"task": "place", "n": 3}]
    res = runner.invoke(app, ["episodes", "--store", store.path, "--where", "lenght > 3"])
    assert res.exit_code == 1 and "--where 'lenght > 3'" in res.output and "lenght" in res.output
    assert len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    res = runner.invoke(app, ["query", "--store", store.path, "SELECT * FROM read_csv('/etc/passwd')"])
    assert res.exit_code == 1 and "disabled by configuration" in res.output
