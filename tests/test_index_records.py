"""The columnar record table (store/records.py): what the writer commits is what the index and compact read."""

import json
import random
import re

import pytest
from synthetic import synthetic_episode

import e2data
from e2data.errors import E2DataError
from e2data.store import RunInfo, StoreWriter, records
from e2data.validate import validate_store


def _record(i: int, rng: random.Random) -> dict:
    return {
        "run": rng.choice(["run-a", "run-b"]),
        "ordinal": i,
        "key": f"k{i}",
        "source": "synthetic",
        "source_id": f"id-{i}",
        "start": 3 * i,
        "stop": 3 * i + rng.randint(0, 3),
        "cameras": {"front": {"calibrated": rng.random() < 0.5, "wrist": False, "calibration": {"pose": "x"}}},
        "language": rng.choice([[], ["pick"], ["pick", "lift it"]]),
        "task": f"t{rng.randint(0, 2)}",
        "robot": "arm",
        "success": rng.choice([True, False, None]),
        "identity": f"{i:040x}",
        "session": "s1",
        "digest": rng.getrandbits(32),
        "bytes": rng.randint(0, 10**9),
        "committed": 1.7e9 + i / 7,
        "metadata": rng.choice([{}, {"seed": i, "path": f"a/{i}.h5"}]),
    }


@pytest.mark.parametrize("seed", range(5))
def test_table_round_trips_every_record(seed):
    rng = random.Random(seed)
    recs = [_record(i, rng) for i in range(rng.randint(0, 40))]
    table = records.encode(recs)
    assert table["count"] == len(recs)
    assert records.decode(json.loads(json.dumps(table))) == recs
    assert "codes" not in table["columns"]["robot"]  # one value: nothing per record
    if len({r["task"] for r in recs}) > 1:
        assert len(table["columns"]["task"]["codes"]) == len(recs)


def test_pop_undoes_append_exactly():
    rng = random.Random(1)
    table = records.RecordTable()
    for i in range(5):
        table.append(_record(i, rng))
    before = table.json()
    table.append({**_record(5, rng), "task": "a new task", "metadata": {"new": True}})
    assert table.json() != before
    table.pop()
    assert table.json() == before and len(table) == 5


def test_index_entries_are_the_committed_records(tmp_path):
    """The entries built column by column hold the fields of the records the writer returned."""
    path = tmp_path / "s.zarr"
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="test"))
    written = []
    for i in range(4):
        ep = synthetic_episode(T=3 + i, seed=i, source_id=f"ep{i}")
        ep.task, ep.success, ep.metadata = f"task{i % 2}", [True, False, None, True][i], {"seed": i}
        written.append(w.write(ep, key=f"ep{i}", ordinal=i))
    s = e2data.open_store(path)
    assert [e.record for e in s.index] == written
    assert [e.metadata for e in s.index] == [{"seed": i} for i in range(4)]
    assert [e.success for e in s.index] == [True, False, None, True]
    assert [e.task for e in s.index] == ["task0", "task1", "task0", "task1"]
    assert [e.steps for e in s.index] == [3, 4, 5, 6]


def test_metadata_is_decoded_only_when_asked(tmp_path):
    """Damaged metadata text does not stop the store from opening; reading that episode's metadata is one line."""
    path = tmp_path / "s.zarr"
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="test"))
    w.write(synthetic_episode(T=3, seed=0), key="ep0", ordinal=0)
    (seg,) = [p for p in (path / "segments").iterdir() if p.is_dir()]
    meta = json.loads((seg / "zarr.json").read_text())
    meta["attributes"]["episodes"]["columns"]["metadata"]["values"] = ["{not json"]
    (seg / "zarr.json").write_text(json.dumps(meta))
    s = e2data.open_store(path)
    assert len(s) == 1 and s.episode(0).ee_pose.shape == (3, 4, 4)
    with pytest.raises(E2DataError, match=f"segment {seg.name}: episode record 0: metadata is not valid JSON"):
        s.episode(0).metadata
    (fail,) = validate_store(e2data.open_store(path))
    assert fail.check == "record" and fail.segment == seg.name and fail.message.startswith("metadata is not valid JSON")


def test_info_as_a_command_reads_only_the_metadata(tmp_path):
    """`e2data info` in a new process reads the index from the metadata documents: it imports neither zarr,
    numpy nor OpenCV, and of the command modules only its own (what made it slow at 100,000 episodes; see
    benchmarks/bench_index.py). Reading an episode's arrays afterwards still opens zarr."""
    import os
    import subprocess
    import sys

    path = tmp_path / "s.zarr"
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="test"))
    for i in range(2):
        w.write(synthetic_episode(T=3, seed=i, source_id=f"ep{i}"), key=f"ep{i}", ordinal=i)
    code = (
        "import sys, json\n"
        "sys.argv = ['e2data', 'info', '--store', sys.argv[1], '--json']\n"
        "from e2data import cli\n"
        "try:\n    cli.main()\nexcept SystemExit as exc:\n    assert not exc.code, exc.code\n"
        "loaded = [m for m in sys.modules if m.split('.')[0] in ('zarr', 'numpy', 'cv2') "
        "or m.startswith('e2data.commands.')]\n"
        "print('LOADED', json.dumps(sorted(loaded)))\n"
    )
    res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, env=os.environ.copy())
    assert res.returncode == 0, res.stderr
    summary, loaded = res.stdout.rsplit("LOADED", 1)
    assert json.loads(summary)["episodes"] == 2
    assert json.loads(loaded) == ["e2data.commands.common", "e2data.commands.info"]
    assert e2data.open_store(path).episode(1).ee_pose.shape == (3, 4, 4)


@pytest.mark.parametrize("seed", range(20))
def test_row_check_finds_exactly_the_overlaps(seed):
    """The row check (builtins, with a fast path for records in row order) against a pairwise reference:
    records in any order, empty records anywhere, and overlaps named by the records involved."""
    from e2data.store.entries import _check_rows

    rng = random.Random(seed)
    spans, row = [], 0
    for _ in range(rng.randint(1, 30)):
        n = rng.choice([0, 0, 1, 3])
        spans.append((row, row + n) if n else (rng.randint(0, row + 2),) * 2)
        row += n
    if rng.random() < 0.5:
        rng.shuffle(spans)
    if rng.random() < 0.5 and row > 1:  # one record that overlaps another
        a = rng.randint(0, row - 2)
        spans.insert(rng.randint(0, len(spans)), (a, a + 2))
    starts, stops = [a for a, _ in spans], [b for _, b in spans]
    clash = [(i, j) for i in range(len(spans)) for j in range(i) if max(starts[i], starts[j]) < min(stops[i], stops[j])]
    if not clash:
        _check_rows("seg", starts, stops)
        return
    with pytest.raises(E2DataError, match="overlap") as exc:
        _check_rows("seg", starts, stops)
    named = {int(i) for i in re.findall(r"record (\d+)", str(exc.value))}
    assert any(set(pair) == named for pair in clash), (str(exc.value), clash)
