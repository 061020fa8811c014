"""Damaged stores: every kind of damage is one line from the API, `info` and `validate` (non-zero exit),
naming the segment (and the episode and array where there is one); nothing reads back silently wrong.

Each case damages a real store the way a user, a disk or a half-finished copy would: metadata files deleted,
renamed, emptied or edited; chunks deleted, truncated or with flipped bytes; records edited.
"""

import json
import shutil

import numpy as np
import pytest
import zarr
from synthetic import synthetic_episode
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.errors import E2DataError
from e2data.store import RunInfo, StoreWriter
from e2data.validate import validate_store

runner = CliRunner()


@pytest.fixture
def store(tmp_path):
    path = tmp_path / "s.zarr"
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="test"))
    for i in range(3):
        w.write(synthetic_episode(T=6, seed=i), key=f"ep{i}", ordinal=i)
    (seg,) = [p for p in (path / "segments").iterdir() if p.is_dir()]
    return path, seg


def _edit_attrs(seg, fn):
    meta = json.loads((seg / "zarr.json").read_text())
    fn(meta["attributes"])
    (seg / "zarr.json").write_text(json.dumps(meta))


def _edit_records(seg, fn):
    """Edit the columns of the segment's record table (store/records.py)."""
    _edit_attrs(seg, lambda a: fn(a["episodes"]["columns"]))


def _repeat_record(table, i):
    """Append a copy of record ``i`` to every column (a record listed twice)."""
    for col in table["columns"].values():
        values = col.get("codes", []) if isinstance(col, dict) else col  # no codes: every record has the value
        if values:
            values.append(values[i])
    table["count"] += 1


def _chunk(seg, array, key="c/0"):
    return seg / array / key


# damage -> the words the one line must hold. Damage found when the store is opened:
AT_OPEN = {
    "segment zarr.json deleted": (lambda p, s: (s / "zarr.json").unlink(), "zarr.json is missing"),
    "segment zarr.json renamed": (lambda p, s: (s / "zarr.json").rename(s / "zarr.json.bak"), "zarr.json is missing"),
    "segment zarr.json empty": (lambda p, s: (s / "zarr.json").write_text(""), "zarr.json is not valid JSON"),
    "segment zarr.json invalid": (
        lambda p, s: (s / "zarr.json").write_text("{not json"),
        "zarr.json is not valid JSON",
    ),
    "segment is an array": (
        lambda p, s: (s / "zarr.json").write_text(json.dumps({"zarr_format": 3, "node_type": "array"})),
        "is not a zarr group",
    ),
    "segments/zarr.json invalid": (lambda p, s: (p / "segments" / "zarr.json").write_text("{"), "the 'segments' group"),
    "segments/ missing": (lambda p, s: shutil.rmtree(p / "segments"), "the 'segments' group is missing"),
    "record column missing": (lambda p, s: _edit_records(s, lambda c: c.pop("stop")), "episode records: missing stop"),
    "record column too short": (
        lambda p, s: _edit_records(s, lambda c: c["key"].pop()),
        "column key must list 3 values",
    ),
    "record with a wrong type": (
        lambda p, s: _edit_records(s, lambda c: c["start"].__setitem__(1, "6")),
        "episode record 1: start: wrong type",
    ),
    "record code out of range": (
        lambda p, s: _edit_records(s, lambda c: c["task"].update(codes=[0, 0, 5])),
        "episode record 2: task: code 5 is not one of its 1 values",
    ),
    "record start > stop": (
        lambda p, s: _edit_records(s, lambda c: (c["start"].__setitem__(1, 9), c["stop"].__setitem__(1, 7))),
        "episode record 1: rows start=9, stop=7",
    ),
    "record with an unknown camera": (
        lambda p, s: _edit_records(s, lambda c: c["cameras"]["values"][0].update(side={})),
        "camera 'side' is not declared",
    ),
    "language not strings": (
        lambda p, s: _edit_records(s, lambda c: c["language"]["values"].__setitem__(0, [3])),
        "episode record 0: 'language' must be a list of strings",
    ),
    "episodes not a table": (
        lambda p, s: _edit_attrs(s, lambda a: a.update(episodes=[{"start": 0}])),
        "'episodes' must be a record table",
    ),
    "overlapping records": (lambda p, s: _edit_records(s, lambda c: c["start"].__setitem__(1, 3)), "overlap record 0"),
    "duplicated record": (lambda p, s: _edit_attrs(s, lambda a: _repeat_record(a["episodes"], 2)), "overlap record 2"),
}

# Damage found when the episode's data is read (the API raises; validate names segment, episode, array):
AT_READ = {
    "stop past the data": (
        lambda p, s: _edit_records(s, lambda c: c["stop"].__setitem__(2, 100_000)),
        "rows, the index needs 100000",
    ),
    "horizon disagrees with the arrays": (
        lambda p, s: _edit_attrs(s, lambda a: a["targets"].update(horizon=16)),
        "expected ['N', 'H', 10] with {'H': 16}",
    ),
    "pose chunk deleted": (lambda p, s: _chunk(s, "cameras/front/pose", "c/0/0/0").unlink(), "cameras/front/pose"),
    "ee_pose chunk truncated": (lambda p, s: _truncate(_chunk(s, "ee_pose", "c/0/0/0")), "ee_pose"),
    "bytes flipped in ee_pose": (lambda p, s: _flip(_chunk(s, "ee_pose", "c/0/0/0"), 200, 8), "ee_pose"),
    "negative frame length": (lambda p, s: _set(s, "cameras/front/frame_index", (5, 1), -5), "frame_index"),
}


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _flip(path, at, n):
    data = bytearray(path.read_bytes())
    for i in range(at, at + n):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _set(seg, array, where, value):
    a = zarr.open_array(str(seg / array), mode="r+")
    a[where] = value


def _one_line(res, *words):
    assert res.exit_code != 0, res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip() and "validating" not in ln]
    hit = [ln for ln in lines if all(w in ln for w in words)]
    assert hit, res.output


@pytest.mark.parametrize("case", list(AT_OPEN))
def test_damage_found_at_open(store, case):
    path, seg = store
    damage, words = AT_OPEN[case]
    damage(path, seg)
    where = "segments" if "segments" in case else seg.name
    with pytest.raises(E2DataError, match="damaged store") as exc:
        e2data.open_store(path)
    assert words in str(exc.value) and where in str(exc.value) and "\n" not in str(exc.value)
    for cmd in (["info"], ["validate"]):
        _one_line(runner.invoke(app, cmd + ["--store", str(path)]), "damaged store", words)


@pytest.mark.parametrize("case", list(AT_READ))
def test_damage_found_at_read(store, case):
    path, seg = store
    damage, words = AT_READ[case]
    damage(path, seg)
    s = e2data.open_store(path)
    with pytest.raises(E2DataError, match=f"segment {seg.name}") as exc:
        for ep in s:
            ep.ee_pose, ep.timestamps
            for cam in ep.cameras.values():
                cam.pose, cam.K, cam.targets, cam.encoded(len(cam) - 1)
    assert words in str(exc.value) and "\n" not in str(exc.value)
    fails = validate_store(e2data.open_store(path))
    assert fails and all(f.segment == seg.name for f in fails)
    res = runner.invoke(app, ["validate", "--store", str(path)])
    _one_line(res, seg.name)
    assert "failed validation" in res.output


def test_flipped_jpeg_bytes_fail_checksums(store):
    """400 flipped bytes inside a JPEG still decode; the frame's crc32 does not match."""
    path, seg = store
    s = e2data.open_store(path)
    off, n, _ = s.segments[0].frame_index("front")[8]  # episode 1, step 2
    assert n > 500
    _flip(_chunk(seg, "cameras/front/frames"), int(off) + 100, 400)
    assert validate_store(e2data.open_store(path), decode_frames="none") == []  # the cheap checks do not read frames
    for flags in (["--checksums"], ["--decode-frames", "all"]):
        res = runner.invoke(app, ["validate", "--store", str(path)] + flags)
        _one_line(res, "episode 1", "front: checksums", "crc32", seg.name)
    with pytest.raises(E2DataError, match="episode 1: camera front: frame at row 8 fails its crc32 check"):
        e2data.open_store(path).episode(1).cameras["front"].encoded(2)
    assert e2data.open_store(path).episode(0).cameras["front"].encoded(5)  # the others still read


def test_deleted_chunk_never_reads_back_as_zeros(store):
    """A missing chunk reads back as the fill value (NaN / -1), which the reader refuses; plain zarr shows NaN."""
    path, seg = store
    _chunk(seg, "cameras/front/K", "c/0/0/0").unlink()
    _chunk(seg, "targets_mask", "c/0/0").unlink()
    assert np.isnan(zarr.open_array(str(seg / "cameras/front/K"))[0]).all()
    with pytest.raises(E2DataError, match="episode 0: array cameras/front/K: row 0 holds the fill value"):
        e2data.open_store(path).episode(0).cameras["front"].K
    msgs = [str(f) for f in validate_store(e2data.open_store(path))]
    assert any("chunks: array targets_mask: 1 chunk(s) missing" in m for m in msgs)
    assert any("chunks: array cameras/front/K" in m for m in msgs)


@pytest.mark.parametrize("older", ["e2data/v1", "e2data/v2"])
def test_older_schema_is_one_line_everywhere(store, older):
    """A store written by an older e2data (schema v1: 2-column frame index, records without identity; v2:
    records as a list of objects) is refused in one line by the API, `info`, `validate` and a conversion
    into it: nothing reads it half-right."""
    path, _ = store
    meta = json.loads((path / "zarr.json").read_text())
    meta["attributes"]["e2data"]["schema"] = older
    (path / "zarr.json").write_text(json.dumps(meta))
    words = f"unsupported store schema '{older}', expected 'e2data/v3' (written by an older e2data: convert it again)"
    with pytest.raises(E2DataError) as exc:
        e2data.open_store(path)
    assert words in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(E2DataError, match="convert it again"):
        StoreWriter(str(path), RunInfo(source="synthetic", input="test"))
    for cmd in (["info"], ["validate"]):
        _one_line(runner.invoke(app, cmd + ["--store", str(path)]), words)
