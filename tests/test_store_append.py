"""The writer's chunk appender (e2data.store.append) stores exactly the chunks zarr itself writes."""

import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from e2data.store.append import ByteAppender, ChunkAppender
from e2data.store.append import write_all as _write_all
from e2data.store.arrays import specs

sys.path.insert(0, str(Path(__file__).parent))
from s3_server import serving  # noqa: E402

DIMS = {"H": 4, "J": 7, "Hpx": 6, "Wpx": 5}


@pytest.fixture(scope="module")
def s3():
    """A real S3 API (moto's server in its own process) with a bucket 'append'."""
    with serving("append") as server:
        yield server


def random_rows(spec, n, rng):
    shape = (n,) + spec.tail(**DIMS)
    dtype = np.dtype(spec.dtype)
    if dtype == np.dtype(bool):
        return rng.random(shape) < 0.5
    if dtype.kind in "iu":
        return rng.integers(0, min(np.iinfo(dtype).max, 1 << 20), size=shape).astype(dtype)
    return rng.normal(size=shape).astype(dtype)


def chunk_files(root: Path, array: str) -> dict[str, bytes]:
    base = root / array
    return {str(p.relative_to(base)): p.read_bytes() for p in sorted(base.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("kind,name", [(kind, name) for kind in ("segment", "camera") for name in specs(kind)])
def test_appended_chunks_are_the_bytes_zarr_writes(tmp_path, kind, name):
    """Every array of the schema, appended in pieces smaller than, across and exactly at chunk boundaries:
    the chunk files (and metadata) equal those of zarr's own writes of the same rows, and read back equal."""
    spec = specs(kind)[name]
    rng = np.random.default_rng(7)
    C = spec.chunk_shape(**DIMS)[0]
    sizes = [1, C // 3 + 1, C - 1, C, 2 * C + 5, 3] if C <= 4096 else [1000, C // 2, C + 17, 2 * C]
    pieces = [random_rows(spec, n, rng) for n in sizes]
    ours, theirs = (zarr.open_group(str(tmp_path / side), mode="w") for side in ("ours", "theirs"))
    a_ours, a_theirs = spec.create(ours, **DIMS), spec.create(theirs, **DIMS)
    appender, at = ChunkAppender(a_ours), 0
    for rows in pieces:
        _write_all([(appender, at, rows)])
        a_theirs.resize((max(appender.capacity, at + len(rows)),) + a_theirs.shape[1:])
        a_theirs[at : at + len(rows)] = rows
        at += len(rows)
    assert a_theirs.shape == zarr.open_array(str(tmp_path / "ours" / name), mode="r").shape
    assert chunk_files(tmp_path / "ours", name) == chunk_files(tmp_path / "theirs", name)
    np.testing.assert_array_equal(zarr.open_array(str(tmp_path / "ours" / name), mode="r")[:at], np.concatenate(pieces))
    if spec.separator == ".":  # depth: one chunk per frame, every chunk file directly in the array's folder
        assert len(chunk_files(tmp_path / "ours", name)) > 2 and all(
            "/" not in key for key in chunk_files(tmp_path / "ours", name)
        )


@pytest.mark.parametrize("remote", [False, True])
def test_frames_appended_as_buffers_are_the_bytes_zarr_writes(tmp_path, request, remote):
    """Frames given as lists of encoded images (sizes that end inside, exactly at and across chunk boundaries,
    a frame larger than a chunk): the chunk files equal zarr's own writes of the joined bytes. On a local
    store the committed bytes of a chunk are never rewritten: a chunk file keeps its inode (patched in place),
    and its committed prefix is unchanged; on S3 whole chunks are PUT."""
    spec = specs("camera")["frames"]
    rng = np.random.default_rng(3)
    C = spec.chunk_shape()[0]
    episodes = [
        [rng.integers(0, 256, n, dtype=np.uint8).tobytes() for n in sizes]
        for sizes in ([1000, 24_000, 7], [C - 25_007], [C // 2, C // 2 + 9], [2 * C + 3], [5])
    ]
    if remote:
        request.getfixturevalue("s3")
        ours = zarr.open_group(f"s3://append/{tmp_path.name}.zarr", mode="w")
    else:
        ours = zarr.open_group(str(tmp_path / "ours"), mode="w")
    theirs = zarr.open_group(str(tmp_path / "theirs"), mode="w")
    a_ours, a_theirs = spec.create(ours), spec.create(theirs)
    appender, at = ByteAppender(a_ours), 0
    for frames in episodes:
        before = (
            {}
            if remote
            else {p: (p.stat().st_ino, p.read_bytes()) for p in (tmp_path / "ours" / "frames" / "c").glob("*")}
        )
        _write_all([(appender, at, frames)])
        joined = np.frombuffer(b"".join(frames), dtype=np.uint8)
        a_theirs.resize((max(appender.capacity, at + len(joined)),))
        a_theirs[at : at + len(joined)] = joined
        for path, (inode, data) in before.items():
            committed = min(C, at - int(path.name) * C)  # bytes of this chunk before the append
            assert path.stat().st_ino == inode and path.read_bytes()[:committed] == data[:committed]
        at += len(joined)
    np.testing.assert_array_equal(ours["frames"][:at], np.frombuffer(b"".join(b"".join(f) for f in episodes), np.uint8))
    if not remote:
        assert chunk_files(tmp_path / "ours", "frames") == chunk_files(tmp_path / "theirs", "frames")


def test_a_failed_append_leaves_the_appender_where_it_was(tmp_path):
    """Staged chunks that were never stored do not move the appender: the next append at the same row
    writes over them, and rows appended before keep their values (rows past the end, which no record
    refers to, may hold what the failed append left: invisible, as after a killed writer)."""
    spec = specs("segment")["timestamp"]
    a = spec.create(zarr.open_group(str(tmp_path / "g"), mode="w"))
    appender = ChunkAppender(a)
    _write_all([(appender, 0, np.arange(10.0))])
    appender.stage(10, np.full(5, 99.0))  # staged, never stored (as when the store refused the write)
    with pytest.raises(ValueError, match="append at row 12, its end is 10"):
        appender.stage(12, np.ones(2))
    _write_all([(appender, 10, np.arange(10.0, 13.0))])
    back = zarr.open_array(str(tmp_path / "g" / "timestamp"), mode="r")
    np.testing.assert_array_equal(back[:13], np.arange(13.0))
    assert np.isnan(back[15 : a.chunks[0]]).all()  # never written: the fill value


def test_a_fresh_chunk_left_by_a_killed_writer_is_written_over(tmp_path):
    """A chunk past every row appended before is written at its key directly (no temporary file): what a killed
    writer left there (torn, or longer than the chunk) is replaced whole by the next append, and a chunk that
    holds rows appended before is still replaced by rename (a reader sees the old or the new file)."""
    spec = specs("camera")["targets"]
    C = spec.chunk_shape(**DIMS)[0]
    group = zarr.open_group(str(tmp_path / "g"), mode="w")
    a = spec.create(group, **DIMS)
    appender, rng = ChunkAppender(a), np.random.default_rng(5)
    first = random_rows(spec, C - 3, rng)
    _write_all([(appender, 0, first)])
    fresh = tmp_path / "g" / "targets" / a.metadata.encode_chunk_key((1, 0, 0))
    fresh.parent.mkdir(parents=True, exist_ok=True)
    fresh.write_bytes(b"torn" * 100_000)  # longer than any encoded chunk
    staged = appender.stage(C - 3, random_rows(spec, 10, rng))
    assert [w.fresh for w in staged.writes if w.where.endswith(("/0/0/0", "/1/0/0"))] == [False, True]
    second = random_rows(spec, 10, rng)
    _write_all([(appender, C - 3, second)])
    back = zarr.open_array(str(tmp_path / "g" / "targets"), mode="r")
    np.testing.assert_array_equal(back[: C + 7], np.concatenate([first, second]))
    assert fresh.stat().st_size < 400_000


def test_arrays_chunked_along_two_dims_are_refused(tmp_path):
    a = zarr.open_group(str(tmp_path / "g"), mode="w").create_array("x", shape=(8, 4), chunks=(4, 2), dtype="f8")
    with pytest.raises(ValueError, match="chunked along more than its first dim"):
        ChunkAppender(a)


def test_a_segment_made_at_once_holds_the_documents_zarr_writes(tmp_path):
    """create_group writes the group and its arrays (one chunk long) in two batches; the documents equal those
    of zarr's own Group.create_group + create_array, and plain zarr opens the arrays."""
    from e2data.store.arrays import create_group

    wanted = {name: (spec, {"H": 4, "J": 7}) for name, spec in specs("segment").items()}
    wanted.update(
        {f"cameras/front/{name}": (spec, {"H": 4, "Hpx": 6, "Wpx": 5}) for name, spec in specs("camera").items()}
    )
    attrs = {"episodes": [], "run": {"key": "k"}}
    ours = zarr.open_group(str(tmp_path / "ours"), mode="w")
    group, arrays = create_group(ours, "seg", attrs, wanted)
    theirs = zarr.open_group(str(tmp_path / "theirs"), mode="w").create_group("seg", attributes=attrs)
    for path, (spec, dims) in wanted.items():  # one chunk long, as the writer makes them
        theirs.create_array(path, **spec._create_args(spec.chunk_shape(**dims)[:1] + spec.tail(**dims), dims))
    assert chunk_files(tmp_path / "ours", "seg") == chunk_files(tmp_path / "theirs", "seg")
    assert group.attrs["episodes"] == [] and set(arrays) == set(wanted)
    reopened = zarr.open_group(str(tmp_path / "ours" / "seg"), mode="r")
    for path, handle in arrays.items():
        assert reopened[path].metadata.to_dict() == handle.metadata.to_dict()
