"""The store: layout readable with plain zarr, the public API, commits, resume, bad input."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from synthetic import synthetic_episode

import e2data
from e2data import action_spaces
from e2data.errors import E2DataError, EpisodeError
from e2data.schemas import load
from e2data.store import RunInfo, StoreWriter
from e2data.targets import TargetSpec, future_indices
from e2data.validate import validate_episode

ROOT = Path(__file__).resolve().parents[1]


def write(path, eps, **kw):
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="test"), **kw)
    for i, ep in enumerate(eps):
        w.write(ep, key=ep.source_id, ordinal=i)
    return w


def test_roundtrip_api(tmp_path):
    eps = [synthetic_episode(T=10 + i, seed=i) for i in range(3)]
    ref = [synthetic_episode(T=10 + i, seed=i) for i in range(3)]
    write(tmp_path / "s.zarr", eps)
    s = e2data.open_store(tmp_path / "s.zarr")
    assert len(s) == 3
    for i, r in enumerate(ref):
        ep = s.episode(i)
        assert len(ep) == len(r) and ep.source_id == r.source_id
        np.testing.assert_allclose(ep.ee_pose, r.ee_pose)
        np.testing.assert_allclose(ep.gripper, r.gripper, atol=1e-6)
        np.testing.assert_allclose(ep.gripper_cmd, r.gripper_cmd, atol=1e-6)
        np.testing.assert_allclose(ep.joints, r.joints)
        assert ep.language == ["do the thing"]  # empty strings dropped
        assert set(ep.cameras) == {"front", "wrist"} and ep.cameras["wrist"].wrist
        cam = ep.cameras["front"]
        assert (
            cam.rgb.shape == (len(r), 24, 32, 3) and cam.K.shape == (len(r), 3, 3) and cam.pose.shape == (len(r), 4, 4)
        )
        # JPEG is lossy but close on average; PNG is exact (below)
        assert np.abs(cam.rgb.astype(int) - r.cameras["front"].rgb).mean() < 4
        assert ep.targets["front"].shape == (len(r), 32, 10) and ep.targets_mask["front"].shape == (len(r), 32)
        assert validate_episode(ep) == []


def test_png_is_lossless(tmp_path):
    ep = synthetic_episode(T=5)
    rgb = ep.cameras["front"].rgb.copy()
    write(tmp_path / "s.zarr", [ep], encoding="png")
    cam = e2data.open_store(tmp_path / "s.zarr").episode(0).cameras["front"]
    assert cam.encoding == "png"
    np.testing.assert_array_equal(cam.rgb, rgb)


def test_jpeg_bytes_from_source_are_kept(tmp_path):
    import cv2

    ep = synthetic_episode(T=4, cams=("front",))
    frames = [
        cv2.imencode(".jpg", f[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 70])[1].tobytes() for f in ep.cameras["front"].rgb
    ]
    ep.cameras["front"].rgb = None
    ep.cameras["front"].jpeg, ep.cameras["front"].width, ep.cameras["front"].height = frames, 32, 24
    write(tmp_path / "s.zarr", [ep])
    cam = e2data.open_store(tmp_path / "s.zarr").episode(0).cameras["front"]
    assert [cam.encoded(t) for t in range(4)] == frames


def test_targets_clamp_and_mask(tmp_path):
    ep = synthetic_episode(T=6, cams=("front",))
    write(tmp_path / "s.zarr", [ep], targets=TargetSpec(horizon=4, stride=2))
    e = e2data.open_store(tmp_path / "s.zarr").episode(0)
    y, m = e.targets["front"], e.targets_mask["front"]
    assert y.shape == (6, 4, 10)
    np.testing.assert_array_equal(m[0], [True, True, False, False])  # t=0: steps 2, 4 exist; 6, 8 clamp to 5
    np.testing.assert_array_equal(m[5], [False] * 4)
    cam = e.cameras["front"]
    # every target decodes (D_r) to the future pose it names, clamped at the last step
    idx, _ = future_indices(6, TargetSpec(4, 2))
    dec = action_spaces.decode(cam.pose[:, None], e.ee_pose[:, None], y[..., :9])
    np.testing.assert_allclose(dec, e.ee_pose[idx], atol=1e-5)
    # gripper target = commanded openness mapped to [-1, 1]
    np.testing.assert_allclose(y[..., 9], (e.gripper_cmd[idx] - 0.5) * 2, atol=1e-6)


def test_plain_zarr_layout_matches_schema(tmp_path):
    write(tmp_path / "s.zarr", [synthetic_episode(T=7, seed=0), synthetic_episode(T=5, seed=1)])
    schema = load()
    root = zarr.open_group(str(tmp_path / "s.zarr"), mode="r")
    assert root.attrs["e2data"]["schema"] == schema["schema"]
    ((name, seg),) = root["segments"].groups()
    table = seg.attrs["episodes"]  # the columnar record table (schema: episode_record.table)
    cols = table["columns"]
    assert table["count"] == 2 and [b - a for a, b in zip(cols["start"], cols["stop"])] == [7, 5]
    for key, spec in schema["segment"]["arrays"].items():
        if key in seg:
            assert str(seg[key].dtype) == spec["dtype"]
    cam = seg["cameras/front"]
    for key, spec in schema["camera"]["arrays"].items():
        if key in cam:
            assert str(cam[key].dtype) == spec["dtype"]
    # read one frame with nothing but zarr + the description: frame_index -> byte range of 'frames' + crc32
    import zlib

    import cv2

    off, n, crc = cam["frame_index"][cols["start"][1] + 2]
    data = cam["frames"][off : off + n]
    assert zlib.crc32(data.tobytes()) == crc
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    assert img.shape == (24, 32, 3)
    layout = schema["episode_record"]["table"]
    assert set(cols) == set(layout["plain"]) | set(layout["coded"]) >= set(schema["episode_record"]["required"])
    assert all(len(cols[f]) == 2 for f in layout["plain"])
    assert all(
        len(cols[f]["codes"]) == 2 if len(cols[f]["values"]) > 1 else "codes" not in cols[f] for f in layout["coded"]
    )
    assert cols["task"] == {"values": ["thing"]} and len(cols["identity"][0]) == 40  # every record: task "thing"


def test_uncommitted_rows_are_invisible(tmp_path):
    w = write(tmp_path / "s.zarr", [synthetic_episode(T=5, seed=0)])
    seg = w._seg.group
    # simulate a writer killed after writing rows but before its commit
    seg["ee_pose"].resize((9, 4, 4))
    s = e2data.open_store(tmp_path / "s.zarr")
    assert len(s) == 1 and len(s.episode(0)) == 5


def test_bad_episode_is_named(tmp_path):
    ep = synthetic_episode(T=5, source_id="bad1")
    ep.gripper = ep.gripper * 3
    with pytest.raises(EpisodeError, match=r"episode synthetic:bad1: gripper: openness in \[0, 1\]"):
        write(tmp_path / "s.zarr", [ep])
    ep = synthetic_episode(T=5, source_id="bad2")
    ep.ee_pose[2, 0, 0] = np.nan
    with pytest.raises(EpisodeError, match="ee_pose: finite values"):
        write(tmp_path / "s2.zarr", [ep])


def test_open_errors(tmp_path):
    with pytest.raises(E2DataError, match="does not exist"):
        e2data.open_store(tmp_path / "nope.zarr")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "x.txt").write_text("hi")
    with pytest.raises(E2DataError, match="not an e2data store"):
        e2data.open_store(tmp_path / "foreign")
    with pytest.raises(E2DataError, match="not an e2data store"):
        write(tmp_path / "foreign", [synthetic_episode(T=3)])
    write(tmp_path / "ok.zarr", [synthetic_episode(T=3)])
    with pytest.raises(E2DataError, match="has 1 episodes"):
        e2data.open_store(tmp_path / "ok.zarr").episode(5)


def test_corrupt_store_is_one_line(tmp_path):
    write(tmp_path / "s.zarr", [synthetic_episode(T=3)])
    (tmp_path / "s.zarr" / "zarr.json").write_text("{not json")
    with pytest.raises(E2DataError):
        e2data.open_store(tmp_path / "s.zarr")


def test_segments_roll_and_order_is_stable(tmp_path):
    eps = [synthetic_episode(T=4, seed=i) for i in range(5)]
    write(tmp_path / "s.zarr", eps, max_episodes_per_segment=2)
    s = e2data.open_store(tmp_path / "s.zarr")
    assert len(s.segments) == 3
    assert [e.source_id for e in s] == [f"ep{i}" for i in range(5)]


def test_fast_frame_path_equals_zarr(tmp_path):
    write(tmp_path / "s.zarr", [synthetic_episode(T=30, seed=0, size=(160, 120))])
    s = e2data.open_store(tmp_path / "s.zarr")
    seg = s.segments[0]
    for t in (0, 7, 29):
        off, n, _ = seg.frame_index("front")[t]
        assert seg.frame_bytes("front", t) == seg.array("cameras/front/frames")[off : off + n].tobytes()
    assert seg._bytes["front"].dir is not None  # the pread path was used


KILL_SCRIPT = """
import sys
from e2data.converters import make_converter
from e2data.pipeline import run_conversion
conv = make_converter("metaworld", tasks=["reach-v3"], episodes=3, cameras=["corner"], size=32, max_steps=25)
run_conversion(conv, sys.argv[1])
"""


def test_sigkill_midway_then_resume(tmp_path):
    out = tmp_path / "kill.zarr"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(out)], env=env)
    deadline = time.time() + 240
    while time.time() < deadline:  # kill as soon as the first episode is committed
        try:
            if len(e2data.open_store(out)) >= 1:
                break
        except E2DataError:
            pass
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_before = len(e2data.open_store(out))
    assert 1 <= n_before < 3
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, str(out)], env=env, check=True)
    s = e2data.open_store(out)
    assert sorted(e.source_id for e in s) == [f"reach-v3/{i:05d}" for i in range(3)]
    for ep in s:
        assert validate_episode(ep, decode_frames="all") == []


def test_shards_partition_items_and_keep_groups_together():
    from e2data.converters.base import Item
    from e2data.pipeline import select
    from e2data.selection import parse_range

    items = [Item(key=str(i), ordinal=i, group=i // 3) for i in range(12)]
    parts = [select(items, slice(None), (i, 3)) for i in range(3)]
    assert sorted(it.key for p in parts for it in p) == sorted(it.key for it in items)  # disjoint and complete
    for p in parts:  # each file (group) is read by exactly one shard
        assert all(sum(it.group == g for it in p) in (0, 3) for g in range(4))
    plain = [Item(key=str(i), ordinal=i) for i in range(10)]
    assert [it.ordinal for it in select(plain, parse_range("2:8"), (1, 2))] == [3, 5, 7]
    assert parse_range("5") == slice(0, 5)


def test_index_holds_typed_records(tmp_path):
    from e2data.store.index import EpisodeEntry, SegmentInfo

    write(tmp_path / "s.zarr", [synthetic_episode(T=4, seed=i) for i in range(3)], max_episodes_per_segment=2)
    s = e2data.open_store(tmp_path / "s.zarr")
    idx = s.index
    assert len(idx) == 3 and idx.steps == 12 and len(idx.segments) == 2
    e = idx[1]
    assert isinstance(e, EpisodeEntry) and isinstance(e.segment, SegmentInfo)
    assert (e.index, e.source_id, e.steps, e.language) == (1, "ep1", 4, ("do the thing",))
    assert e.cameras["wrist"].wrist and not e.cameras["front"].wrist and e.cameras["front"].calibrated
    assert (idx.cameras["front"].width, idx.cameras["front"].height, idx.cameras["front"].encoding) == (32, 24, "jpeg")
    assert idx.camera_names() == ["front", "wrist"]
    assert sorted(seg.rows for seg in idx.segments.values()) == [4, 8]
    assert s.episode(1).entry is e


def test_arrays_are_created_from_the_schema(tmp_path):
    from e2data.store.arrays import specs

    write(tmp_path / "s.zarr", [synthetic_episode(T=4)], targets=TargetSpec(horizon=5))
    (seg_dir,) = [p for p in (tmp_path / "s.zarr" / "segments").iterdir() if p.is_dir()]
    seg = zarr.open_group(str(seg_dir), mode="r")
    for kind, group in (("segment", seg), ("camera", seg["cameras/front"])):
        for name, spec in specs(kind).items():
            if name in group:
                a = group[name]
                assert spec.problems(a, 4) == []
                assert a.chunks == spec.chunk_shape(H=5, J=7, Hpx=24, Wpx=32)
    assert seg["targets_mask"].shape[1:] == (5,) and seg["joints"].shape[1:] == (7,)
    assert "depth" not in seg["cameras/front"]  # optional and not recorded


def test_depth_is_millimetres_in_one_file_per_frame_and_survives_compaction(tmp_path):
    """Depth in metres is stored as uint16 millimetres (rounded, saturated to [0, 65535], 0 = invalid), one chunk
    file per frame directly in the array's folder ('.' chunk keys); the reader and plain zarr read it back, and
    a compaction keeps the values and the layout."""
    from typer.testing import CliRunner

    from e2data.cli import app

    rng = np.random.default_rng(4)
    eps = [synthetic_episode(T=5 + i, seed=i) for i in range(3)]
    for ep in eps:
        depth = rng.uniform(0.2, 3.0, size=(len(ep), 24, 32)).astype(np.float32)
        depth[:, 0, :3] = [0.0, 0.0004, 70.0]  # invalid, rounds to 0 mm, beyond 65.535 m
        ep.cameras["front"].depth = depth
    want = [
        np.clip(np.rint(ep.cameras["front"].depth.astype(np.float64) * 1000), 0, 65535).astype(np.uint16) for ep in eps
    ]
    path = tmp_path / "s.zarr"
    write(path, eps)
    (seg_dir,) = [p for p in (path / "segments").iterdir() if p.is_dir()]
    files = sorted(
        p.relative_to(seg_dir / "cameras/front/depth").as_posix()
        for p in (seg_dir / "cameras/front/depth").rglob("*")
        if p.is_file()
    )
    assert files == sorted(["zarr.json"] + [f"c.{t}.0.0" for t in range(sum(map(len, eps)))])
    plain = zarr.open_array(str(seg_dir / "cameras/front/depth"), mode="r")  # mm, as stored
    store, start = e2data.open_store(path), 0
    for i, ep in enumerate(eps):
        mm = plain[start : start + len(ep)]
        start += len(ep)
        assert (
            mm.dtype == np.uint16 and np.abs(mm.astype(int) - want[i]).max() <= 1
        )  # float32 products may round the other way
        assert list(mm[0, 0, :3]) == [0, 0, 65535]
        np.testing.assert_array_equal(
            store.episode(i).cameras["front"].depth, mm.astype(np.float32) / 1000.0
        )  # the reader: metres
    kept = [store.episode(i).cameras["front"].depth for i in (1, 2)]
    runner = CliRunner()
    assert runner.invoke(app, ["delete", "--store", str(path), "--episodes", "0"]).exit_code == 0
    res = runner.invoke(app, ["compact", "--store", str(path), "--min-age", "0"])
    assert res.exit_code == 0, res.output
    store = e2data.open_store(path)
    assert len(store) == 2 and store.episode(0).segment != seg_dir.name
    for i in (0, 1):
        np.testing.assert_array_equal(store.episode(i).cameras["front"].depth, kept[i])
    compacted = path / "segments" / store.episode(0).segment / "cameras/front/depth"
    assert all("/" not in p.relative_to(compacted).as_posix() for p in compacted.rglob("*") if p.is_file())


CONCURRENT_SCRIPT = """
import sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[3])
from synthetic import synthetic_episode
from e2data.store import RunInfo, StoreWriter
w = StoreWriter(sys.argv[1], RunInfo(source="synthetic", input="test"))
Path(sys.argv[2] + ".ready").touch()
while not Path(sys.argv[2] + ".go").exists():
    time.sleep(0.01)
for i in range(4):
    w.write(synthetic_episode(T=5, seed=i), key=f"ep{i}", ordinal=i)
"""


def test_concurrent_identical_runs_resolve_to_one_copy(tmp_path):
    """The same conversion run twice at once: both writers commit every episode (no locks), the index shows
    one copy of each (the first committed), validate reports the rest and `e2data delete --duplicates` removes them."""
    from typer.testing import CliRunner

    from e2data.cli import app
    from e2data.validate import validate_store

    out = tmp_path / "s.zarr"
    write(out, [])  # the store exists before both start
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CONCURRENT_SCRIPT, str(out), str(tmp_path / f"w{i}"), str(ROOT / "tests")], env=env
        )
        for i in range(2)
    ]
    deadline = time.time() + 120
    while not all((tmp_path / f"w{i}.ready").exists() for i in range(2)) and time.time() < deadline:
        time.sleep(0.05)
    (tmp_path / "w0.go").touch(), (tmp_path / "w1.go").touch()
    assert [p.wait(timeout=180) for p in procs] == [0, 0]
    s = e2data.open_store(out)
    assert len(s.index.segments) == 2
    assert sorted(e.source_id for e in s) == [f"ep{i}" for i in range(4)]
    assert len(s.index.duplicates) == 4 and all(d.same_content for d in s.index.duplicates)
    kept = {d.kept.session for d in s.index.duplicates}  # one session's copies win: the one that committed first
    assert len(kept) == 1 and min(d.kept.committed for d in s.index.duplicates) < min(
        d.hidden.committed for d in s.index.duplicates
    )
    ids = [e.id for e in s]
    fails = validate_store(s)
    assert [f.check for f in fails] == ["duplicate"] * 4 and all("identical content" in f.message for f in fails)
    runner = CliRunner()
    res = runner.invoke(app, ["validate", "--store", str(out)])
    assert res.exit_code == 1 and "4 duplicate record(s)" in res.output
    res = runner.invoke(app, ["delete", "--store", str(out), "--duplicates"])
    assert res.exit_code == 0, res.output
    assert "delete 4 episodes (4 remain)" in res.output
    s = e2data.open_store(out)
    assert [e.id for e in s] == ids and s.index.duplicates == [] and len(s.index.deleted) == 4
    assert runner.invoke(app, ["validate", "--store", str(out)]).exit_code == 0
    res = runner.invoke(app, ["compact", "--store", str(out), "--min-age", "0"])  # the copies' rows go
    assert res.exit_code == 0, res.output
    s = e2data.open_store(out)
    assert [e.id for e in s] == ids and s.index.deleted == () and validate_store(s, decode_frames="all") == []
    assert s.index.steps == sum(info.rows for info in s.index.segments.values())  # no dead rows left


def test_episode_identity_ignores_the_run_key(tmp_path):
    """A rerun whose run key differs (another input path, a selection option) but converts the same episodes
    with the same content options adds nothing; a content option (horizon) makes new episodes."""
    out = tmp_path / "s.zarr"
    eps = lambda: [synthetic_episode(T=4, seed=i) for i in range(3)]  # noqa: E731
    w = StoreWriter(str(out), RunInfo(source="synthetic", input="/mnt/a", options={"horizon": 32}))
    assert all(w.write(ep, key=ep.source_id, ordinal=i) for i, ep in enumerate(eps()))
    w = StoreWriter(
        str(out), RunInfo(source="synthetic", input="/mnt/elsewhere", options={"horizon": 32, "success_only": True})
    )
    assert (
        w.run.key != StoreWriter(str(out), RunInfo(source="synthetic", input="/mnt/a", options={"horizon": 32})).run.key
    )
    assert [w.write(ep, key=ep.source_id, ordinal=i) for i, ep in enumerate(eps())] == [None] * 3
    assert len(e2data.open_store(out)) == 3
    w = StoreWriter(
        str(out), RunInfo(source="synthetic", input="/mnt/a", options={"horizon": 8}), targets=TargetSpec(horizon=8)
    )
    assert all(w.write(ep, key=ep.source_id, ordinal=i) for i, ep in enumerate(eps()))
    assert len(e2data.open_store(out)) == 6


def test_indices_are_commit_order_and_ids_are_stable(tmp_path):
    """Another run committing later (whatever its run key) appends: earlier episodes keep their index; within
    one session (the shards of one run) episodes keep the input's order; the stable id is accepted wherever an
    index is."""
    out = tmp_path / "s.zarr"
    a = StoreWriter(str(out), RunInfo(source="synthetic", input="aaa"))
    for i in range(2):
        a.write(synthetic_episode(T=4, seed=i, source_id=f"a{i}"), key=f"a{i}", ordinal=i)
    before = [(e.index, e.source_id, e.id) for e in e2data.open_store(out).index]
    b = StoreWriter(str(out), RunInfo(source="synthetic", input="zzz"))
    assert b.run.key < a.run.key  # the old order (run key, ordinal) would have put b first
    for i in range(2):
        b.write(synthetic_episode(T=4, seed=i, source_id=f"b{i}"), key=f"b{i}", ordinal=i)
    # run a resumed later (a new session, as every invocation is): appended, nothing moves
    a = StoreWriter(str(out), RunInfo(source="synthetic", input="aaa"))
    a.write(synthetic_episode(T=4, seed=5, source_id="a2"), key="a2", ordinal=2)
    s = e2data.open_store(out)
    assert [(e.index, e.source_id, e.id) for e in s.index][:2] == before
    assert [e.source_id for e in s] == ["a0", "a1", "b0", "b1", "a2"]
    # one session (the shards of one run share it) is ordered by input position, whatever the commit order
    run = RunInfo(source="synthetic", input="ccc")
    shards = [
        StoreWriter(str(out), RunInfo(source="synthetic", input="ccc", shard=(i, 2), session=run.session))
        for i in range(2)
    ]
    for i in (3, 1, 2, 0):
        shards[i % 2].write(synthetic_episode(T=4, seed=10 + i, source_id=f"c{i}"), key=f"c{i}", ordinal=i)
    s = e2data.open_store(out)
    assert [e.source_id for e in s] == ["a0", "a1", "b0", "b1", "a2", "c0", "c1", "c2", "c3"]
    for e in s:
        assert s.episode(e.id).source_id == e.source_id == s.episode(str(e.index)).source_id
    with pytest.raises(E2DataError, match="no episode with id 'ffffffffffff'"):
        s.episode("ffffffffffff")


FULL_DISK_SCRIPT = """
import resource, signal, sys
sys.path.insert(0, sys.argv[2])
from synthetic import synthetic_episode
from e2data.errors import E2DataError
from e2data.store import RunInfo, StoreWriter
w = StoreWriter(sys.argv[1], RunInfo(source="synthetic", input="test"))
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of killing us
# no file may grow past 300 kB: the 1 MiB frame chunk fails
resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))
try:
    w.write(synthetic_episode(T=4, seed=9, source_id="big"), key="big", ordinal=9)
except E2DataError as exc:
    print(exc)
    sys.exit(3)
"""


def test_full_disk_is_one_line_and_the_store_stays_valid(tmp_path):
    """A real failing write (the OS refuses a file past RLIMIT_FSIZE, as it refuses one on a full disk) in the
    middle of an episode: one line, and the store still holds exactly its committed episodes."""
    from e2data.validate import validate_store

    out = tmp_path / "s.zarr"
    write(out, [synthetic_episode(T=4, seed=i) for i in range(2)])
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run(
        [sys.executable, "-c", FULL_DISK_SCRIPT, str(out), str(ROOT / "tests")],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 3, res.stderr
    line = res.stdout.strip()
    assert "\n" not in line and "Traceback" not in res.stderr
    assert line.startswith(f"store {out}: cannot write episode big:") and "committed episodes are intact" in line
    s = e2data.open_store(out)
    assert [e.source_id for e in s] == ["ep0", "ep1"] and validate_store(s, decode_frames="all") == []


def test_read_only_store_mid_run_is_one_line(tmp_path, monkeypatch):
    """The file system turns read-only between two episodes (EROFS on the atomic rename of a chunk): one line; the
    first episode stays committed and readable."""
    import errno

    out = tmp_path / "s.zarr"
    w = write(out, [synthetic_episode(T=4, seed=0)])

    def refuse(source, target):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(E2DataError, match=r"cannot write episode ep1: Read-only file system \(errno 30\)"):
        w.write(synthetic_episode(T=4, seed=1), key="ep1", ordinal=1)
    monkeypatch.undo()
    assert [e.source_id for e in e2data.open_store(out)] == ["ep0"]


def test_foreign_zarr_group_is_not_written_into(tmp_path):
    foreign = tmp_path / "foreign.zarr"
    g = zarr.open_group(str(foreign), mode="w")
    g.create_array("data", shape=(4,), dtype="f4")
    with pytest.raises(E2DataError, match="not an e2data store"):
        write(foreign, [synthetic_episode(T=3)])
    assert sorted(p.name for p in foreign.iterdir()) == ["data", "zarr.json"]


def test_custom_spec_identity_is_its_content_not_its_text(tmp_path):
    """A comment added to a custom spec changes no episode (same run options, so same identities and run key);
    a changed value does."""
    from e2data.converters import make_converter

    text = (ROOT / "e2data" / "specs" / "ur5_robotiq.yaml").read_text()
    variants = {
        "plain": text,
        "comment": "# recorded in lab 2\n" + text,
        "changed": text.replace("robot: ", "robot: other-", 1),
    }
    opts = {}
    for name, t in variants.items():
        (tmp_path / f"{name}.yaml").write_text(t)
        opts[name] = make_converter("custom", input=str(tmp_path), spec=str(tmp_path / f"{name}.yaml")).run_options()
    assert opts["plain"] == opts["comment"] != opts["changed"]
