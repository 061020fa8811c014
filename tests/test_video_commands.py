"""Every command on a store of each image format (conftest.py's ``format_store``: JPEG and AV1, GOPs of 5),
through the CLI and the real readers, encoders and decoders; and ``export lerobot``'s copy of a video store's
GOPs into LeRobot's MP4s (the real ``LeRobotDataset`` reads them in tests/test_lerobot_real.py).

The frames show their own step (``synthetic.bar_frames``), so a frame read from the wrong step, or steps
kept in the wrong order by a trim, fail; depth and robot masks are random, so any loss fails.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import av
import numpy as np
import pytest
import zarr
from conftest import FORMAT_GOP, format_episodes
from synthetic import frame_number
from typer.testing import CliRunner

import e2data
from e2data import geometry
from e2data.cli import app
from e2data.converters.transforms import idle_keep_mask
from e2data.export.lerobot import ExportOptions, export_lerobot
from e2data.formats.video import psnr
from e2data.store import video
from e2data.validate import validate_store

runner = CliRunner()
LENGTHS = (44, 21, 17)
CAMERAS = ("front", "wrist", "top")


def _cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


def _numbers(cam) -> list[int]:
    return [frame_number(f) for f in cam.rgb]


def _mm(depth) -> np.ndarray:
    """Depth in whole mm (the store keeps uint16 mm: lossless means the same mm)."""
    return np.round(np.asarray(depth, np.float64) * 1000).astype(np.int64)


def _copy(src, tmp_path, name="s.zarr") -> str:
    path = tmp_path / name
    shutil.copytree(src, path)
    return str(path)


def test_frames_by_step_and_lossless_depth_and_masks(format_store):
    fmt, path = format_store
    s = e2data.open_store(path)
    originals = format_episodes()
    assert [len(ep) for ep in s] == list(LENGTHS)
    for ep, orig in zip(s, originals):
        for c in ("front", "wrist"):
            cam = ep.cameras[c]
            assert cam.encoding == fmt and cam.video == (fmt != "jpeg")
            assert _numbers(cam) == list(range(len(ep)))
            video.CACHE.clear()
            assert [frame_number(cam.frame(t)) for t in (len(ep) - 1, 0, FORMAT_GOP, 3)] == [len(ep) - 1, 0, 5, 3]
        front = ep.cameras["front"]
        np.testing.assert_array_equal(_mm(front.depth), _mm(orig.cameras["front"].depth))  # lossless in every format
        np.testing.assert_array_equal(front.robot_mask, orig.cameras["front"].robot_mask)
        assert psnr(front.rgb, orig.cameras["front"].rgb) > 30
    if fmt != "jpeg":  # depth and masks are arrays of their own, never in the video stream
        group = zarr.open_group(path, mode="r")[f"segments/{s.episode(0).segment}/cameras/front"]
        assert group["depth"].dtype == np.uint16 and group["robot_mask"].dtype == np.uint8  # mm, labels


def test_info_episodes_and_split(format_store, tmp_path):
    fmt, src = format_store
    path = _copy(src, tmp_path)
    info = json.loads(_cli("info", "--store", path, "--json").stdout)
    assert info["episodes"] == 3 and info["steps"] == sum(LENGTHS)
    rows = json.loads(_cli("episodes", "--store", path, "--where", "length > 20", "--json").stdout)
    assert sorted(r["length"] for r in rows) == [21, 44]
    _cli("split", "--store", path, "--val", "0.34", "--seed", "0")
    s = e2data.open_store(path)
    parts = json.loads(_cli("episodes", "--store", path, "--split", "val", "--json").stdout)
    assert 1 <= len(parts) < 3
    assert all(_numbers(s.episode(r["index"]).cameras["wrist"]) == list(range(r["length"])) for r in parts)


def _flip(path, cam: str, row: int, rng) -> None:
    """Flip one random byte of the bytes of ``row`` (a JPEG frame, or a video packet inside its GOP)."""
    seg = e2data.open_store(path).segments[0]
    off, n, _ = (int(v) for v in seg.frame_index(cam)[row])
    chunk = Path(path, "segments", seg.name, f"cameras/{cam}/frames/c/0")
    data = bytearray(chunk.read_bytes())
    data[off + int(rng.integers(n))] ^= 0xFF
    chunk.write_bytes(bytes(data))


def test_validate_checksums_catch_a_flipped_byte_in_any_gop(format_store, tmp_path):
    """Every stored byte of the frames is under a crc32 (the rows tile ``frames``: a GOP's bytes are its
    packets'), so one flipped byte anywhere in a GOP is one failure line naming its row."""
    fmt, src = format_store
    assert "crc32" not in _cli("validate", "--store", src, "--checksums").output
    s = e2data.open_store(src)
    seg = s.segments[0]
    fi = seg.frame_index("wrist")
    np.testing.assert_array_equal(fi[1:, 0], fi[:-1, 0] + fi[:-1, 1])
    assert int(fi[0, 0]) == 0 and int(fi[-1, 0] + fi[-1, 1]) <= seg.array("cameras/wrist/frames").shape[0]
    if fmt != "jpeg":
        starts = np.flatnonzero(seg.gop_position("wrist") == 0)
        assert len(starts) == sum(-(-T // FORMAT_GOP) for T in LENGTHS)  # a GOP of 5 steps, each episode its own
    rng = np.random.default_rng(0)
    for row in (0, 7, sum(LENGTHS) - 1):  # a keyframe, inside a GOP, the last packet of the segment
        video.CACHE.clear()
        path = _copy(src, tmp_path, f"flip{row}.zarr")
        _flip(path, "wrist", row, rng)
        res = runner.invoke(app, ["validate", "--store", path, "--checksums"])
        lines = [line for line in res.output.splitlines() if "crc32" in line]
        assert res.exit_code != 0 and len(lines) == 1 and f"row {row}" in lines[0] and "wrist" in lines[0], res.output


def test_curate_trims_resizes_and_turns_upright_reencoding(format_store, tmp_path):
    fmt, src = format_store
    out = tmp_path / "curated.zarr"
    _cli("curate", "--store", src, "--out", out, "--trim-idle", "--resize", 32, "--upright", "--image-format", fmt)
    s, orig = e2data.open_store(out), e2data.open_store(src)
    assert validate_store(s, checksums=True) == []
    keep = np.flatnonzero(idle_keep_mask(orig.episode(0).joints, orig.episode(0).timestamps))
    assert 0 < len(keep) < LENGTHS[0]  # the idle stretch is cut
    for ep, o, steps in zip(s, orig, [keep, np.arange(21), np.arange(17)]):
        assert len(ep) == len(steps)
        for c in CAMERAS:
            cam = ep.cameras[c]
            assert (cam.width, cam.height, cam.encoding) == (32, 24, fmt)
        # resized 2x down, the step blocks are 4 px: read them at the original size
        numbers = [frame_number(np.repeat(np.repeat(f, 2, 0), 2, 1)) for f in ep.cameras["front"].rgb]
        assert numbers == list(steps)
        top = ep.cameras["top"]  # upright: front's view again
        assert "upright" in top.calibration and not geometry.upside_down(top.pose)
        assert psnr(top.rgb, ep.cameras["front"].rgb) > 25
        depth = ep.cameras["front"].depth  # nearest neighbour: only the stored depths, none mixed
        assert depth.shape == (len(steps), 24, 32) and np.isin(depth, o.cameras["front"].depth[steps]).all()
        assert np.isin(ep.cameras["front"].robot_mask, [0, 1, 2]).all()


def test_curate_trim_idle_copies_whole_gops_and_encodes_an_episode_whose_gop_it_cuts(format_store, tmp_path):
    """``--trim-idle`` into the store's own codec and GOP length: the untrimmed episodes keep their packets and
    GOP positions; the first, whose idle stretch ends inside a GOP, is decoded and encoded again (named in its
    metadata and the run's summary), its frames those of the kept steps."""
    fmt, src = format_store
    if fmt == "jpeg":
        pytest.skip("JPEG frames are always copied (test_curate_trims_resizes_and_turns_upright_reencoding)")
    out = tmp_path / "trimmed.zarr"
    res = _cli("curate", "--store", src, "--out", out, "--trim-idle", "--image-format", fmt, "--gop", FORMAT_GOP)
    assert "1 had a GOP cut by --trim-idle" in " ".join(res.output.split())
    s, orig = e2data.open_store(out), e2data.open_store(src)
    assert validate_store(s, checksums=True) == []
    keep = np.flatnonzero(idle_keep_mask(orig.episode(0).joints, orig.episode(0).timestamps))
    assert any(keep[i] % FORMAT_GOP for i in np.flatnonzero(np.diff(keep) > 1) + 1)  # a cut inside a GOP
    for ep, o in zip(s, orig):
        assert ep.metadata["parent"] == o.id  # trimmed copies are new episodes
        for c in CAMERAS:
            cam, ocam = ep.cameras[c], o.cameras[c]
            if ep.index == 0:
                assert ep.metadata["trim_idle"]["gops_cut"] == list(CAMERAS)
                assert len(cam) == len(keep)
                if c != "top":  # top is upside down: its step blocks are turned
                    assert [frame_number(f) for f in cam.rgb] == list(keep)
                np.testing.assert_array_equal(
                    cam._seg.gop_position(c)[cam._a : cam._b], np.arange(len(keep)) % FORMAT_GOP
                )
            else:
                assert "gops_cut" not in ep.metadata["trim_idle"]
                assert [cam.encoded(t) for t in range(len(cam))] == [ocam.encoded(t) for t in range(len(ocam))]
                np.testing.assert_array_equal(cam.packets()[1], ocam.packets()[1])
                np.testing.assert_array_equal(cam.rgb, ocam.rgb)


def test_video_packets_keep_whole_gops_only():
    """``VideoPackets.take`` keeps packets only where every GOP is kept whole or dropped whole, and ``problem``
    refuses positions that do not start each GOP at a keyframe."""
    from e2data.episode import VideoPackets

    positions = np.array([0, 1, 2, 0, 1, 2, 0, 1], np.int16)  # GOPs of 3, 3 and 2 steps
    p = VideoPackets("av1", 30, 3, tuple(bytes([i]) for i in range(8)), positions)
    assert p.problem() is None
    kept = p.take(np.array([0, 1, 2, 6, 7]))
    assert kept.packets == (b"\x00", b"\x01", b"\x02", b"\x06", b"\x07")
    np.testing.assert_array_equal(kept.positions, [0, 1, 2, 0, 1])
    for cut in ([0, 1, 3, 4, 5], [1, 2], [0, 1, 2, 3, 4], [3, 4, 5, 7]):  # a GOP's tail, head, a partial GOP
        assert p.take(np.array(cut)) is None, cut
    assert "step 0" in VideoPackets("av1", 30, 3, p.packets, np.roll(positions, 1)).problem()  # shifted by one
    assert "step 3" in VideoPackets("av1", 30, 3, p.packets, np.array([0, 1, 2, 3, 0, 1, 0, 1])).problem()


def test_curate_transcodes_a_selection(format_store, tmp_path):
    """``curate --image-format`` into another format, of a selection: a new copy (its own identity, the parent
    recorded), the codec settings recorded, the frames of the right steps."""
    fmt, src = format_store
    other = "jpeg" if fmt != "jpeg" else "av1"
    out = tmp_path / "other.zarr"
    extra = ["--crf", 40, "--gop", 3] if other != "jpeg" else []
    _cli("curate", "--store", src, "--out", out, "--episodes", "0,2", "--image-format", other, *extra)
    s, orig = e2data.open_store(out), e2data.open_store(src)
    assert [len(ep) for ep in s] == [44, 17] and validate_store(s, checksums=True) == []
    for ep, o in zip(s, (orig.episode(0), orig.episode(2))):
        assert ep.id != o.id and ep.metadata["parent"] == o.id
        assert ep.cameras["wrist"].encoding == other and _numbers(ep.cameras["wrist"]) == list(range(len(ep)))
        np.testing.assert_array_equal(_mm(ep.cameras["front"].depth), _mm(o.cameras["front"].depth))
    if other != "jpeg":
        meta = s.segments[0].info.cameras["wrist"]
        assert (meta.crf, meta.gop) == (40, 3) and s.segments[0].gop_position("wrist").max() == 2


def test_delete_compact_and_merge_keep_frames_depth_and_masks(format_store, tmp_path):
    fmt, src = format_store
    path = _copy(src, tmp_path)
    orig = e2data.open_store(src)
    _cli("delete", "--store", path, "--episodes", "1")
    _cli("compact", "--store", path, "--min-age", 0)
    s = e2data.open_store(path)
    assert [len(ep) for ep in s] == [44, 17] and validate_store(s, checksums=True) == []
    for ep, o in zip(s, (orig.episode(0), orig.episode(2))):
        cam, ocam = ep.cameras["front"], o.cameras["front"]
        assert [cam.encoded(t) for t in range(len(ep))] == [ocam.encoded(t) for t in range(len(o))]  # moved as bytes
        np.testing.assert_array_equal(_mm(cam.depth), _mm(ocam.depth))
        np.testing.assert_array_equal(cam.robot_mask, ocam.robot_mask)
    for extra in ([], ["--copy"]):
        out = tmp_path / f"merged{len(extra)}.zarr"
        _cli("merge", "--out", out, src, path, *extra)
        m = e2data.open_store(out)
        assert len(m) == 3 and validate_store(m, checksums=True) == []  # the compacted copies are the same episodes
        for ep in m:
            assert ep.cameras["top"].encoding == fmt and _numbers(ep.cameras["wrist"]) == list(range(len(ep)))
            np.testing.assert_array_equal(
                _mm(ep.cameras["front"].depth), _mm(orig.episode(ep.index).cameras["front"].depth)
            )


def test_view_records_the_frames(format_store, tmp_path):
    from rerun.chunk import RrdReader

    from e2data import images
    from e2data.viewer import paths

    fmt, path = format_store
    out = tmp_path / "ep.rrd"
    _cli("view", "episode", 1, "--store", path, "--save", out, "--every", 4, "--cameras", "wrist")
    blobs = []
    for ch in RrdReader(out).stream().collect().stream():
        rb = ch.to_record_batch()
        if ch.entity_path.lstrip("/") == paths.image("wrist") and "EncodedImage:blob" in rb.schema.names:
            blobs += [bytes(b[0]) for b in rb.column("EncodedImage:blob").to_pylist()]
    assert [frame_number(images.decode(b)) for b in blobs] == list(range(0, 21, 4))


def test_train_takes_a_few_steps(format_store, tmp_path):
    fmt, path = format_store
    run = tmp_path / "run"
    res = _cli(
        "train", "--store", path, "--out", run, "--steps", 3, "--cameras", "front,wrist", "--val-fraction", 0,
        "--hidden", 16, "--image-size", 32, "--horizon", 4, "--batch-size", 4, "--loader-workers", 0, "--json",
    )  # fmt: skip
    summary = json.loads(res.stdout[res.stdout.index("{") :])
    assert summary["step"] == 3 and np.isfinite(summary["loss"])
    assert (run / "last.pt").exists()


# --------------------------------------------------------------------------- export lerobot: GOPs copied
def _mp4_packets(path) -> tuple[list[bytes], list[int], list[bool]]:
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        assert stream.average_rate == 10
        packets = [p for p in c.demux(stream) if p.size]
        return (
            [bytes(p) for p in packets],
            [int(p.pts * p.time_base * 10) for p in packets],
            [p.is_keyframe for p in packets],
        )


def _without_temporal_delimiter(packet: bytes) -> bytes:
    """An AV1 temporal unit as MP4 stores it: without its leading temporal delimiter OBU (type 2, empty)."""
    assert packet[:2] == b"\x12\x00"
    return packet[2:]


def test_export_copies_the_gops_packet_for_packet(format_store, tmp_path):
    import pyarrow.parquet as pq

    fmt, path = format_store
    s = e2data.open_store(path)
    t0 = time.process_time()
    report = export_lerobot(s, tmp_path / "copy", ExportOptions(video="av1", action_space="ee"))
    copy_s = time.process_time() - t0
    if fmt == "jpeg":
        assert report.cameras == dict.fromkeys(CAMERAS, "encoded")
        assert report.reasons["front"] == "the store holds jpeg frames"
        return
    assert report.cameras == dict.fromkeys(CAMERAS, "copied") and report.reasons == {}
    info = json.loads((tmp_path / "copy/meta/info.json").read_text())
    feature = info["features"]["observation.images.wrist"]["info"]
    assert (feature["video.codec"], feature["video.g"], feature["e2data.copied_gops"]) == ("av1", FORMAT_GOP, True)
    table = pq.read_table(tmp_path / "copy/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    mp4 = tmp_path / "copy/videos/observation.images.wrist/chunk-000/file-000.mp4"
    packets, frame_numbers, keys = _mp4_packets(mp4)
    stored = [ep.cameras["wrist"].encoded(t) for ep in s for t in range(len(ep))]
    assert packets == [_without_temporal_delimiter(p) for p in stored]  # the store's coded frames, bit for bit
    assert frame_numbers == list(range(sum(LENGTHS)))
    positions = np.concatenate([np.arange(T) % FORMAT_GOP for T in LENGTHS])
    assert keys == list(positions == 0)  # every GOP start a sync sample: a reader seeks to it
    starts = np.cumsum([0, *LENGTHS[:-1]])
    assert [round(r["videos/observation.images.wrist/from_timestamp"] * 10) for r in table] == list(starts)
    with av.open(str(mp4)) as c:  # the MP4's frames are the reader's, exactly (the same YUV, the same conversion)
        frames = [video.rgb(f, 64, 48) for f in c.decode(video=0)]
    np.testing.assert_array_equal(np.stack(frames), np.concatenate([ep.cameras["wrist"].rgb for ep in s]))
    t0 = time.process_time()
    again = export_lerobot(s, tmp_path / "encoded", ExportOptions(video="av1", action_space="ee", reencode=True))
    encode_s = time.process_time() - t0
    assert again.cameras == dict.fromkeys(CAMERAS, "encoded") and again.reasons["wrist"] == "--reencode"
    print(f"export lerobot of {sum(LENGTHS)} steps x 3 cameras at 64x48: GOPs copied {copy_s:.3f} CPU s, "
          f"re-encoded {encode_s:.3f} CPU s ({encode_s / copy_s:.1f}x)")  # fmt: skip


def test_export_encodes_where_the_gops_cannot_be_copied(format_store, tmp_path):
    fmt, path = format_store
    if fmt == "jpeg":
        pytest.skip("a JPEG store is always encoded (test_export_copies_the_gops_packet_for_packet)")
    s = e2data.open_store(path)
    cases = {
        "h264": (ExportOptions(video="h264", action_space="ee"), "the store holds av1 frames"),
        "fps": (ExportOptions(video="av1", action_space="ee", fps=5), "--fps keeps every 2th step of episode 0"),
        "crf": (ExportOptions(video="av1", action_space="ee", crf=20), "--crf 20 (the store's is 30)"),
    }
    for name, (opts, reason) in cases.items():
        report = export_lerobot(s, tmp_path / name, opts)
        assert report.cameras["front"] == "encoded" and report.reasons["front"] == reason, name
        assert f"front: encoded ({reason})" in report.video_summary()
    same_crf = export_lerobot(s, tmp_path / "same", ExportOptions(video="av1", action_space="ee", crf=30))
    assert same_crf.cameras["front"] == "copied"
    res = _cli("export", "lerobot", "--store", path, "--out", tmp_path / "cli", "--action-space", "ee")
    assert "frames: front: copied; wrist: copied; top: copied" in res.output


def test_export_encodes_segments_of_other_gop_lengths(tmp_path):
    """A merged store whose segments differ in GOP length is encoded (LeRobot's video feature has one ``g``)."""
    from synthetic import bar_episode

    from e2data.store import RunInfo, StoreWriter

    paths = []
    for gop in (5, 3):
        path = tmp_path / f"gop{gop}.zarr"
        w = StoreWriter(str(path), RunInfo(source="synthetic", input=f"gop{gop}"), encoding="av1", gop=gop)
        w.write(bar_episode(T=9, seed=gop, size=(32, 24), source_id=f"g{gop}"), key=f"g{gop}", ordinal=0)
        paths.append(path)
    _cli("merge", "--out", tmp_path / "m.zarr", *paths)
    report = export_lerobot(e2data.open_store(tmp_path / "m.zarr"), tmp_path / "x", ExportOptions(action_space="ee"))
    assert (
        report.cameras["front"] == "encoded" and report.reasons["front"] == "its segments differ in crf or GOP length"
    )


def test_an_episode_of_another_codec_configuration_starts_a_new_file(tmp_path):
    """``Files.append_packets``: an episode whose keyframe declares another configuration (here another coded
    size) goes to a file of its own, and each file decodes to its episode's frames."""
    from synthetic import bar_frames

    from e2data.export.videos import Files

    opts = ExportOptions(video="av1")
    files = Files(tmp_path, None, {"c": (64, 48)}, opts, fps=10)
    spans = []
    for size in ((64, 48), (64, 48), (32, 24)):
        packets, positions = video.encode(bar_frames(7, size), "av1", 30, 4)
        spans.append(files.append_packets("c", packets, positions == 0))
    files.close()
    assert [(w["file_index"], a, b) for w, a, b in spans] == [(0, 0.0, 0.7), (0, 0.7, 1.4), (1, 0.0, 0.7)]
    for i, (W, H), n in ((0, (64, 48), 14), (1, (32, 24), 7)):
        with av.open(str(tmp_path / f"videos/observation.images.c/chunk-000/file-00{i}.mp4")) as c:
            frames = [video.rgb(f, W, H) for f in c.decode(video=0)]
        assert [frame_number(f) for f in frames] == [t % 7 for t in range(n)]
