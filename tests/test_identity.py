"""One episode identity everywhere (issue #27, items 1 and 2): the 12-digit id names an episode on every command
line that takes store episodes (indices are positions that renumber after a delete), commands that act on a
selection report the ids they acted on, copies that change no content keep the identity (so `merge`
deduplicates a store and its subsets), a transform gives a new identity that names its parent, a LeRobot export
read back keeps its source and source id, and an uncalibrated camera's targets are masked on every reader path
(the real BridgeData V2 copy)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import make_metaworld_store
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.errors import E2DataError
from e2data.selection import parse_indices

runner = CliRunner()
BRIDGE = Path(__file__).parent / "data" / "bridge_dataset" / "1.0.0"


def _run(*args, code: int = 0):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exit_code == code, res.output
    return res


def _json(*args):
    return json.loads(_run(*args, "--json").stdout)


def _ids(path) -> list[str]:
    return [e.id for e in e2data.open_store(path).index]


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """3 real Meta-world episodes (reach-v3, 32 px, corner + gripperPOV). Read-only: copy it to change it."""
    path = tmp_path_factory.mktemp("identity") / "s.zarr"
    report = make_metaworld_store(path, episodes=3, size=32, max_steps=30, cameras=("corner", "gripperPOV"))
    assert report.written == 3, report.failed
    return path


# ---------------------------------------------------------------------- 1: the id on the command line
def test_episode_lists_take_ids_indices_and_ranges():
    ids = {"6198378d6cf6": 4, "2e0f54feb0e7": 0}
    assert parse_indices("3,6198378d6cf6,1:3", 10, ids.__getitem__) == [1, 2, 3, 4]
    assert parse_indices("2E0F54FEB0E7", 10, ids.__getitem__) == [0]  # ids in any case
    with pytest.raises(E2DataError, match="only indices are accepted here"):
        parse_indices("6198378d6cf6", 10)
    with pytest.raises(E2DataError, match="12-digit episode ids"):
        parse_indices("3,abc", 10, ids.__getitem__)


def test_ids_name_episodes_in_every_command(store, tmp_path):
    ids = _ids(store)
    rows = _json("episodes", "--store", store, "--episodes", f"0,{ids[2]}")
    assert [(r["index"], r["id"]) for r in rows] == [(0, ids[0]), (2, ids[2])]
    res = _run("view", "episode", ids[1], "--store", store, "--snapshot", tmp_path / "v.png")
    assert "episode 1," in res.output and (tmp_path / "v.png").exists()
    assert "renumber" in _run("delete", "--help").output and "12-digit id" in _run("view", "episode", "--help").output
    # an id the store does not hold is one line naming it, in every command that takes episodes
    unknown = "0123456789ab"
    for args in (
        ("episodes", "--store", store, "--episodes", f"1,{unknown}"),
        ("view", "episode", unknown, "--store", store, "--snapshot", tmp_path / "x.png"),
        ("delete", "--store", store, "--episodes", unknown, "--dry-run"),
        ("curate", "--store", store, "--out", tmp_path / "c.zarr", "--episodes", unknown),
        ("export", "lerobot", "--store", store, "--out", tmp_path / "lr", "--episodes", unknown),
        ("calibrate", "run", "--store", store, "--episodes", unknown, "--fixed", "corner"),
    ):
        res = _run(*args, code=1)
        lines = res.output.strip().splitlines()
        assert f"no episode with id '{unknown}'" in lines[-1] and "Traceback" not in res.output, (args, res.output)
    assert not (tmp_path / "c.zarr").exists() and not (tmp_path / "lr").exists()


def test_delete_names_ids_indices_renumber_and_undo_names_them(store, tmp_path):
    path = _copy(store, tmp_path / "d.zarr")
    ids = _ids(path)
    res = _run("delete", "--store", path, "--episodes", "0")
    assert f"ids {ids[0]}" in res.output and "renumbered 0..1" in res.output
    assert _ids(path) == ids[1:]  # index 0 now names the episode that was 1: an index is a position
    out = _json("delete", "--store", path, "--episodes", ids[2])  # the same episode by id, whatever moved
    assert out["ids"] == [ids[2]] and out["episodes"] == [1] and _ids(path) == [ids[1]]
    res = _run("delete", "--store", path, "--episodes", ids[0], code=1)  # already deleted: says how to restore
    assert f"episode {ids[0]} is deleted" in res.output and "--undo" in res.output
    res = _run("delete", "--store", path, "--undo", "--episodes", "0", code=1)
    assert "deleted episodes have no index" in res.output
    res = _run("delete", "--store", path, "--undo", "--episodes", ids[2])
    assert f"restore 1 episodes: {ids[2]}" in res.output
    assert _json("delete", "--store", path, "--undo")["ids"] == [ids[0]]
    assert _ids(path) == ids


# ---------------------------------------------------------------------- 2: identity through copies
def test_curate_without_a_transform_keeps_identity_and_merge_dedupes(store, tmp_path):
    ids = _ids(store)
    sub = tmp_path / "sub.zarr"
    res = _run("curate", "--store", store, "--out", sub, "--episodes", f"{ids[1]},2")
    assert f"copied 2 episodes of {store}: {ids[1]}, {ids[2]}" in res.output
    a, b = e2data.open_store(store), e2data.open_store(sub)
    assert [e.identity for e in b.index] == [e.identity for e in a.index][1:]
    assert b.episode(ids[1]).metadata["copied_from"]["id"] == ids[1] and "parent" not in b.episode(0).metadata
    merged = _json("merge", "--out", tmp_path / "m.zarr", store, sub)
    assert merged["episodes"] == 3 and merged["per_input"][str(sub)] == 0 and len(merged["duplicates"]) == 2
    assert _ids(tmp_path / "m.zarr") == ids


def test_a_transform_gives_a_new_identity_that_names_its_parent(store, tmp_path):
    ids, first = _ids(store), e2data.open_store(store).index[0]
    for name, flags in (("resize", ("--resize", 16)), ("horizon", ("--horizon", 8)), ("cams", ("--cameras", "corner"))):
        out = tmp_path / f"{name}.zarr"
        _run("curate", "--store", store, "--out", out, "--episodes", ids[0], *flags)
        (copy,) = e2data.open_store(out).index
        assert copy.id != ids[0] and copy.metadata["parent"] == ids[0], name
        assert (copy.source, copy.source_id) == (first.source, first.source_id)
        merged = _json("merge", "--out", tmp_path / f"m_{name}.zarr", store, out)
        assert merged["episodes"] == 4 and merged["duplicates"] == []  # another content: both kept


def test_compact_and_merge_copy_keep_ids(store, tmp_path):
    ids = _ids(store)
    copy = tmp_path / "copy.zarr"
    assert _json("merge", "--out", copy, "--copy", store)["episodes"] == 3
    assert _ids(copy) == ids
    path = _copy(store, tmp_path / "c.zarr")
    _run("delete", "--store", path, "--episodes", ids[1])
    report = _json("compact", "--store", path, "--min-age", 0)
    assert report["rewritten"] and report["dead_episodes"] == 1, report
    assert _ids(path) == [ids[0], ids[2]]


def test_lerobot_export_then_import_keeps_source_and_names_parent(store, tmp_path):
    pytest.importorskip("pyarrow")
    ids = _ids(store)
    lr = tmp_path / "lr"
    out = _json("export", "lerobot", "--store", store, "--out", lr, "--video", "none", "--episodes", f"{ids[2]},0")
    assert out["ids"] == [ids[0], ids[2]]
    back = tmp_path / "back.zarr"
    _run("convert", "lerobot", "--input", lr, "--spec", "e2data_export", "--out", back)
    a, b = e2data.open_store(store), e2data.open_store(back)
    assert [(e.source, e.source_id) for e in b.index] == [(a.index[i].source, a.index[i].source_id) for i in (0, 2)]
    assert [e.metadata["parent"] for e in b.index] == [ids[0], ids[2]]


# ---------------------------------------------------------------------- 3: targets of uncalibrated cameras
def test_uncalibrated_targets_are_masked_on_every_episode_path(tmp_path):
    pytest.importorskip("tensorflow_datasets")
    path = tmp_path / "bridge.zarr"
    _run("convert", "rlds", "--input", BRIDGE, "--spec", "bridge", "--items", "0:1", "--out", path)
    ep = e2data.open_store(path).episode(0)
    assert ep.cameras and not any(c.calibrated for c in ep.cameras.values())
    assert ep.horizon_mask.any()  # the end of the episode alone, not a validity of any camera's targets
    for c, cam in ep.cameras.items():
        assert ep.targets[c].shape[:2] == ep.targets_mask[c].shape == ep.horizon_mask.shape
        assert not ep.targets_mask[c].any() and not cam.targets_mask.any()
    with pytest.raises(E2DataError, match=r"per camera: episode.targets_mask\[camera\]"):
        ep.targets_mask[0, :4]
    with pytest.raises(E2DataError, match="horizon_mask"):
        ep.targets[5]
    assert np.array_equal(ep.targets["image_0"], ep.cameras["image_0"].targets)
