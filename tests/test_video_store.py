"""Video-coded stores (``--image-format av1|h264``, store/video.py): exact frames by index, GOP random access,
quality against the source, damage, kill and resume, and every command that reads frames, on real encoders
(SVT-AV1, x264) and decoders (dav1d, FFmpeg's H.264) through PyAV.

The frames show their own index (``synthetic.bar_frames``: the bits of t as blocks, and a moving bar), so
reading frame t+1 or t-1 instead of t fails.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import av
import numpy as np
import pytest
import zarr
from synthetic import bar_episode, bar_frames, frame_number
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.errors import E2DataError
from e2data.formats.video import psnr
from e2data.images import VIDEO_CODECS
from e2data.store import RunInfo, StoreWriter, video
from e2data.validate import validate_episode, validate_store

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
GOP = 5  # episodes of 21, 19 and 12 steps: full GOPs, a last GOP of 1, 4 and 2 frames
LENGTHS = (21, 19, 12)
RAW_FORMAT = {"av1": "obu", "h264": "h264"}  # FFmpeg's demuxer of a GOP's bytes (store/video.py)


def _write(path, episodes, encoding, **kw):
    w = StoreWriter(str(path), RunInfo(source="synthetic", input=f"video-{encoding}"), encoding=encoding, **kw)
    for i, ep in enumerate(episodes):
        w.write(ep, key=ep.source_id, ordinal=i)
    return str(path)


def _episodes(size=(96, 72)):
    return [bar_episode(T=T, seed=i, size=size) for i, T in enumerate(LENGTHS)]


@pytest.fixture(scope="module", params=["av1", "h264"])
def store(request, tmp_path_factory):
    """(codec, path) of a store of three bar episodes, two cameras, GOPs of 5; read-only."""
    path = tmp_path_factory.mktemp(request.param) / "s.zarr"
    return request.param, _write(path, _episodes(), request.param, gop=GOP)


def _stream(cam) -> list[np.ndarray]:
    """Every frame of one episode-camera decoded as one stream by FFmpeg's own demuxer and decoder: the
    episode's bytes read with plain zarr, written to a file, opened as a raw elementary stream."""
    seg = zarr.open_group(cam.episode.store.path, mode="r")[f"segments/{cam.episode.segment}/cameras/{cam.name}"]
    fi = seg["frame_index"][cam._a : cam._b]
    data = seg["frames"][int(fi[0, 0]) : int(fi[-1, 0] + fi[-1, 1])].tobytes()
    path = Path(cam.episode.store.path).parent / f"stream-{cam.episode.index}-{cam.name}.{cam.encoding}"
    path.write_bytes(data)
    with av.open(str(path), format=RAW_FORMAT[cam.encoding]) as c:
        return [video.rgb(f, cam.width, cam.height) for f in c.decode(video=0)]


def test_frame_t_is_frame_t_of_the_whole_stream(store):
    codec, path = store
    s = e2data.open_store(path)
    rng = np.random.default_rng(0)
    for ep, T in zip(s, LENGTHS):
        for cam in ep.cameras.values():
            assert cam.video and cam.encoding == codec and len(cam) == T
            stream = _stream(cam)
            assert len(stream) == T
            assert [frame_number(f) for f in stream] == list(range(T))  # the stream itself is in step order
            video.CACHE.clear()
            for t in rng.permutation(T):  # random order: GOP starts, ends and middles, cached and not
                frame = cam.frame(int(t))
                np.testing.assert_array_equal(frame, stream[t])
                assert frame.shape == (72, 96, 3) and frame_number(frame) == t
            np.testing.assert_array_equal(cam.rgb, np.stack(stream))


def test_the_store_records_gops_and_codec_settings(store):
    codec, path = store
    s = e2data.open_store(path)
    ep = s.episode(0)
    meta = zarr.open_group(path, mode="r")[f"segments/{ep.segment}"].attrs["cameras"]["front"]
    spec = VIDEO_CODECS[codec]
    assert meta == {
        "width": 96,
        "height": 72,
        "encoding": codec,
        "quality": None,
        "wrist": False,
        "crf": spec.crf,
        "gop": GOP,
        "pix_fmt": "yuv420p",
        "encoder": spec.encoder,
    }
    seg = ep._seg
    positions = seg.gop_position("front")
    expected = np.concatenate([np.arange(T) % GOP for T in LENGTHS])
    np.testing.assert_array_equal(positions, expected)  # every episode starts a GOP
    fi = seg.frame_index("front")
    np.testing.assert_array_equal(fi[1:, 0], fi[:-1, 0] + fi[:-1, 1])  # one packet per step, back to back
    first_packets = [seg.frame_bytes("front", r) for r in np.flatnonzero(positions == 0)]
    for data in first_packets:  # each GOP's first packet decodes on its own (a keyframe, closed GOP)
        (frame,) = video.decode(codec, [data])
        assert video.rgb(frame, 96, 72).shape == (72, 96, 3)


def test_random_access_across_gop_boundaries_reads_and_decodes_each_gop_once(store, monkeypatch):
    codec, path = store
    s = e2data.open_store(path)
    ep0, ep1 = s.episode(0), s.episode(1)
    calls = []
    real = video.decode

    def counted(*args, **kw):  # the real decoder, counted
        calls.append(len(args[1]))
        return real(*args, **kw)

    monkeypatch.setattr(video, "decode", counted)
    video.CACHE.clear()
    steps = [GOP - 1, GOP, GOP + 1, 2 * GOP - 1, 2 * GOP, 0, 20]  # both sides of two boundaries, the last GOP of one
    wanted = [(ep0.cameras["front"], t) for t in steps] + [(ep1.cameras["wrist"], t) for t in (18, 4, 3)]
    batch = s.read_frames(wanted)
    assert [frame_number(f) for f in batch] == [t for _, t in wanted]
    # GOPs read: ep0 front rows 0-4 (up to 4), 5-9 (up to 9), 10 (up to 10), 20; ep1 wrist 15-18, 0-4 (up to 4)
    assert sorted(calls) == sorted([5, 5, 1, 1, 4, 5])
    calls.clear()
    again = s.read_frames(wanted)  # all in the cache now
    assert calls == [] and all((a == b).all() for a, b in zip(batch, again))
    video.CACHE.clear()
    single = [cam.frame(t) for cam, t in wanted]
    assert all((a == b).all() for a, b in zip(batch, single))
    assert max(calls) <= GOP  # a frame costs at most its GOP's decodes


def test_gop_cache_keeps_within_its_limit():
    cache = video.GopCache(limit=3 * 100, nbytes=lambda frames: sum(f.nbytes for f in frames))
    frames = [np.zeros(100, np.uint8)]
    for k in range(5):
        cache.put(("s", "seg", "c", k), frames)
    assert cache.bytes == 300 and cache.get(("s", "seg", "c", 0), 0) is None
    assert cache.get(("s", "seg", "c", 4), 0) is not None and cache.get(("s", "seg", "c", 4), 1) is None
    cache.put(("s", "seg", "c", 4), frames * 2)  # a longer prefix replaces a shorter one, never the reverse
    cache.put(("s", "seg", "c", 4), frames)
    assert cache.get(("s", "seg", "c", 4), 1) is not None and cache.bytes == 300


@pytest.mark.parametrize("codec", ["av1", "h264"])
def test_psnr_against_the_source_is_above_the_crf_bound(codec, tmp_path):
    """Bound: PSNR(stored, source) >= P420 - (1 + 4 (crf / crf0)^2) dB over all frames, where P420 is the PSNR
    of the source's own RGB -> YUV 4:2:0 -> RGB round trip (the ceiling of any 4:2:0 codec, FFmpeg's swscale
    as the store uses it) and crf0 the codec's default; a lower crf also costs more bytes and gives a higher
    PSNR. Odd frame sizes (65x49: coded with one replicated column and row) included."""
    crf0 = VIDEO_CODECS[codec].crf
    for size in ((96, 72), (65, 49)):
        W, H = size
        src = bar_frames(21, size)
        padded = np.pad(src, ((0, 0), (0, H % 2), (0, W % 2), (0, 0)), mode="edge")
        ceiling = psnr(
            np.stack(
                [
                    av.VideoFrame.from_ndarray(f, format="rgb24")
                    .reformat(format="yuv420p")
                    .to_ndarray(format="rgb24")[:H, :W]
                    for f in padded
                ]
            ),
            src,
        )
        results = {}
        for crf in (crf0 // 3, crf0, min(crf0 * 5 // 3, VIDEO_CODECS[codec].crf_range[1])):
            ep = bar_episode(T=21, size=size)
            ep.cameras["front"].rgb = src
            path = _write(tmp_path / f"{codec}-{W}-{crf}.zarr", [ep], codec, crf=crf, gop=8)
            cam = e2data.open_store(path).episode(0).cameras["front"]
            p = psnr(cam.rgb, src)
            assert p >= ceiling - (1 + 4 * (crf / crf0) ** 2), (size, crf, p, ceiling)
            results[crf] = (p, int(cam._seg.frame_index("front")[:, 1].sum()))
        (p_lo, b_lo), _, (p_hi, b_hi) = results.values()
        assert p_lo > p_hi + 2 and b_lo > b_hi, results


def _flip_packet_byte(path, row: int):
    """Flip a byte in the middle of row ``row``'s packet of camera front (in the frames chunk file)."""
    s = e2data.open_store(path)
    seg = s.segments[0]
    off, n, _ = (int(v) for v in seg.frame_index("front")[row])
    chunk = Path(path, "segments", seg.name, "cameras/front/frames/c/0")
    data = bytearray(chunk.read_bytes())
    data[off + n // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))


def test_a_corrupted_gop_is_one_line_from_validate_and_from_a_read(store, tmp_path):
    import shutil

    codec, src = store
    path = tmp_path / "damaged.zarr"
    shutil.copytree(src, path)
    _flip_packet_byte(path, 7)  # episode 0, GOP 5..9, position 2
    video.CACHE.clear()
    res = runner.invoke(app, ["validate", "--store", str(path), "--checksums"])
    assert res.exit_code != 0
    lines = [line for line in res.output.splitlines() if "crc32" in line]
    assert len(lines) == 1 and "row 7" in lines[0] and "front" in lines[0], res.output
    cam = e2data.open_store(path).episode(0).cameras["front"]
    for t in (7, 9):  # frames that decode from the damaged packet
        with pytest.raises(E2DataError) as err:
            cam.frame(t)
        assert "\n" not in str(err.value) and "frame at row 7 fails its crc32 check" in str(err.value)
    assert [frame_number(cam.frame(t)) for t in (5, 6, 10, 4)] == [5, 6, 10, 4]  # before it, and other GOPs
    assert validate_episode(e2data.open_store(path).episode(1), checksums=True) == []


KILLED = """
    import os, signal, sys
    from synthetic import bar_episode
    from e2data.store import RunInfo, StoreWriter, writer
    original, calls = writer._Segment.commit, []
    def commit_then_die(self, record):  # die at the 2nd commit, after its rows and packets were written
        calls.append(1)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGKILL)
        return original(self, record)
    writer._Segment.commit = commit_then_die
    w = StoreWriter(sys.argv[1], RunInfo(source="synthetic", input="killed"), encoding=sys.argv[2], gop=5)
    for i, T in enumerate((21, 19, 12)):
        w.write(bar_episode(T=T, seed=i), key=f"ep{i}", ordinal=i)
"""


@pytest.mark.parametrize("codec", ["av1"])
def test_killed_writer_leaves_invisible_rows_and_a_rerun_resumes(codec, tmp_path):
    path = tmp_path / "killed.zarr"
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'tests'}"}
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(KILLED), str(path), codec], env=env)
    assert r.returncode == -signal.SIGKILL
    s = e2data.open_store(path)
    assert len(s) == 1  # the second episode's rows and packets are written but not committed
    seg = s.segments[0]
    assert seg.group["cameras/front/frame_index"].shape[0] >= 21 + 19  # they are there, past the committed end
    assert validate_store(s, checksums=True) == []
    # a rerun of the same conversion skips the committed episode and writes the others after them
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="killed"), encoding=codec, gop=5)
    for i, T in enumerate(LENGTHS):
        w.write(bar_episode(T=T, seed=i), key=f"ep{i}", ordinal=i)
    s = e2data.open_store(path)
    assert [len(ep) for ep in s] == list(LENGTHS)
    for ep in s:
        assert [frame_number(f) for f in ep.cameras["wrist"].rgb] == list(range(len(ep)))
    assert validate_store(s, checksums=True) == []


# --------------------------------------------------------------------------- every command on a video store
def _cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


def _numbers(cam) -> list[int]:
    return [frame_number(f) for f in cam.rgb]


def test_info_validate_and_curate_both_ways(store, tmp_path):
    codec, path = store
    info = json.loads(_cli("info", "--store", path, "--json").stdout)
    assert info["episodes"] == 3
    assert "crc32" not in _cli("validate", "--store", path, "--checksums").output
    # video -> JPEG (decoded once, encoded as JPEG) and back to video with other settings
    jpeg = tmp_path / "jpeg.zarr"
    _cli("curate", "--store", path, "--out", jpeg)
    back = tmp_path / "back.zarr"
    _cli("curate", "--store", jpeg, "--out", back, "--image-format", codec, "--crf", 20, "--gop", 3)
    for p, enc in ((jpeg, "jpeg"), (back, codec)):
        s = e2data.open_store(p)
        assert len(s) == 3 and validate_store(s, checksums=True) == []
        for ep in s:
            cam = ep.cameras["front"]
            assert cam.encoding == enc and _numbers(cam) == list(range(len(ep)))
    seg = e2data.open_store(back).segments[0]
    assert (seg.info.cameras["front"].crf, seg.info.cameras["front"].gop) == (20, 3)
    assert seg.gop_position("front").max() == 2
    bad = runner.invoke(app, ["curate", "--store", path, "--out", tmp_path / "x.zarr", "--crf", "20"])
    assert bad.exit_code != 0 and "--crf and --gop apply to video frames" in bad.output


def test_delete_compact_and_merge(store, tmp_path):
    import shutil

    codec, src = store
    path = tmp_path / "s.zarr"
    shutil.copytree(src, path)
    before = e2data.open_store(path)
    packets = [before.episode(2).cameras["front"].encoded(t) for t in range(12)]
    frames = before.episode(2).cameras["front"].rgb
    _cli("delete", "--store", path, "--episodes", "0")
    s = e2data.open_store(path)
    assert [len(ep) for ep in s] == [19, 12]
    _cli("compact", "--store", path, "--min-age", 0)
    s = e2data.open_store(path)
    cam = s.episode(1).cameras["front"]
    assert s.episode(1).segment != before.episode(2).segment  # rewritten without episode 0's rows
    assert [cam.encoded(t) for t in range(12)] == packets  # the packets moved, byte for byte
    np.testing.assert_array_equal(cam.rgb, frames)
    np.testing.assert_array_equal(cam._seg.gop_position("front"), np.concatenate([np.arange(19), np.arange(12)]) % 5)
    assert validate_store(s, checksums=True) == []
    # merge: referenced (nothing copied), --copy (the GOPs copied) and --copy --reencode (encoded again with the
    # segment's crf and gop)
    for extra in ([], ["--copy"], ["--copy", "--reencode"]):
        out = tmp_path / f"merged{len(extra)}.zarr"
        _cli("merge", "--out", out, src, *extra)
        m = e2data.open_store(out)
        assert len(m) == 3 and validate_store(m, checksums=True) == []
        for ep, orig in zip(m, e2data.open_store(src)):
            cam = ep.cameras["wrist"]
            assert cam.encoding == codec and _numbers(cam) == list(range(len(ep)))
            assert (cam._seg.info.cameras["wrist"].gop, cam._seg.info.cameras["wrist"].crf) == (
                GOP,
                VIDEO_CODECS[codec].crf,
            )
            if len(extra) < 2:  # the same pixels: the same episode
                assert ep.id == orig.id
                np.testing.assert_array_equal(cam.rgb, orig.cameras["wrist"].rgb)
            else:
                assert ep.id != orig.id and ep.metadata["parent"] == orig.id
                assert cam.packets()[0] != orig.cameras["wrist"].packets()[0]
                assert psnr(cam.rgb, orig.cameras["wrist"].rgb) > 35
    bad = runner.invoke(app, ["merge", "--out", tmp_path / "x.zarr", src, "--reencode"])
    assert bad.exit_code != 0 and "--reencode applies to --copy" in bad.output


# --------------------------------------------------------------------------- GOPs copied by merge --copy, curate
def _coded(cam) -> tuple[list[bytes], np.ndarray]:
    """(the stored packets, the GOP positions) of a stored episode-camera, read with plain zarr."""
    seg = zarr.open_group(cam.episode.store.path, mode="r")[f"segments/{cam.episode.segment}/cameras/{cam.name}"]
    fi, frames = seg["frame_index"][cam._a : cam._b], seg["frames"]
    data = frames[int(fi[0, 0]) : int(fi[-1, 0] + fi[-1, 1])].tobytes()
    return [data[o - fi[0, 0] : o - fi[0, 0] + n] for o, n, _ in fi.tolist()], seg["gop_position"][cam._a : cam._b]


def _same_gops(copy_path, src_path, pairs) -> None:
    """Each (copy episode, source episode) of ``pairs`` holds the source's packets and GOP positions exactly
    and decodes to its pixels, read in a random order through the GOP cache (a position shifted by one
    decodes frame k from the wrong keyframe: another frame, or none)."""
    copy, src = e2data.open_store(copy_path), e2data.open_store(src_path)
    rng = np.random.default_rng(1)
    for i, j in pairs:
        a, b = copy.episode(i), src.episode(j)
        assert a.id == b.id and len(a) == len(b)
        for name in b.cameras:
            packets, positions = _coded(a.cameras[name])
            want_packets, want_positions = _coded(b.cameras[name])
            assert packets == want_packets
            np.testing.assert_array_equal(positions, want_positions)
            video.CACHE.clear()
            for k in rng.permutation(len(b)):
                np.testing.assert_array_equal(a.cameras[name].frame(int(k)), b.cameras[name].frame(int(k)))
                assert frame_number(a.cameras[name].frame(int(k))) == k


def test_merge_copy_and_curate_store_the_gops_as_they_are(store, tmp_path):
    codec, src = store
    merged = tmp_path / "merged.zarr"
    _cli("merge", "--out", merged, "--copy", src)
    _same_gops(merged, src, [(0, 0), (1, 1), (2, 2)])
    curated = tmp_path / "curated.zarr"  # a selection, the store's codec, crf and gop
    res = _cli("curate", "--store", src, "--out", curated, "--episodes", "2,0", "--image-format", codec,
               "--gop", GOP, "--cameras", "front,wrist")  # fmt: skip
    assert "GOP cut" not in res.output
    _same_gops(curated, src, [(0, 0), (1, 2)])
    for path in (merged, curated):
        assert validate_store(e2data.open_store(path), checksums=True) == []
    # the same episodes: a merge of the source and its copies keeps each once
    both = json.loads(_cli("merge", "--out", tmp_path / "both.zarr", src, merged, curated, "--json").stdout)
    assert both["episodes"] == 3 and len(both["duplicates"]) == 5


def test_curate_encodes_again_where_the_pixels_or_the_settings_change(store, tmp_path):
    codec, src = store
    orig = e2data.open_store(src)
    cases = {  # name -> (curate's options, the stored size)
        "resize": (["--resize", 48, "--gop", GOP], (48, 36)),
        "gop": (["--gop", 3], (96, 72)),
        "reencode": (["--gop", GOP, "--reencode"], (96, 72)),
    }
    for name, (extra, size) in cases.items():
        out = tmp_path / f"{name}.zarr"
        _cli("curate", "--store", src, "--out", out, "--episodes", "1", "--image-format", codec, *extra)
        (ep,) = e2data.open_store(out)
        o = orig.episode(1)
        assert ep.id != o.id and ep.metadata["parent"] == o.id, name  # another generation: a new copy
        for c in ("front", "wrist"):
            cam = ep.cameras[c]
            assert (cam.width, cam.height, cam.encoding) == (*size, codec), name
            assert _coded(cam)[0] != _coded(o.cameras[c])[0], name
            frames = cam.rgb if size == (96, 72) else np.repeat(np.repeat(cam.rgb, 2, 1), 2, 2)
            assert [frame_number(f) for f in frames] == list(range(len(o))), name
        if size == (96, 72):
            assert psnr(ep.cameras["front"].rgb, o.cameras["front"].rgb) > 35, name


def test_view_saves_the_frames(store, tmp_path):
    from rerun.chunk import RrdReader  # noqa: F401  (the recording is read back in test_view.py's way)

    from e2data import images
    from e2data.viewer.recording import image_blobs

    codec, path = store
    out = tmp_path / "ep.rrd"
    _cli("view", "episode", 1, "--store", path, "--save", out)
    assert out.stat().st_size > 0
    cam = e2data.open_store(path).episode(1).cameras["front"]
    blobs, media = image_blobs(cam, [0, 7, 18])
    assert media == "image/jpeg" and [frame_number(images.decode(b)) for b in blobs] == [0, 7, 18]


def test_export_lerobot_round_trip(store, tmp_path):
    from e2data.converters import make_converter
    from e2data.export.lerobot import ExportOptions, export_lerobot
    from e2data.pipeline import run_conversion

    codec, path = store
    s = e2data.open_store(path)
    for kind in ("av1", "none"):
        out = tmp_path / f"export-{kind}"
        report = export_lerobot(s, out, ExportOptions(video=kind))
        assert report.episodes == 3
        back = tmp_path / f"back-{kind}.zarr"
        r = run_conversion(make_converter("lerobot", input=str(out), spec="e2data_export"), str(back))
        assert r.written == 3, r.failed
        for ep, orig in zip(e2data.open_store(back), s):
            got, want = ep.cameras["front"].rgb, orig.cameras["front"].rgb
            assert [frame_number(f) for f in got] == list(range(len(ep)))
            assert psnr(got, want) > (38 if kind == "none" else 30)  # back in a JPEG store (q95)


def test_loader_samples_are_the_fitted_frames(store):
    """With ``reduced_decode=False`` a sample's image is ``fit_image`` of ``frame(t)``; by default it is the
    decoded frame scaled in its colour conversion (``video.rgb(..., size)``), within a few grey levels of it."""
    from e2data.learning.dataset import DataConfig, StoreDataset
    from e2data.learning.observation import fit_image

    codec, path = store
    s = e2data.open_store(path)
    items = [0, 1, 2, 7, 25, 30]
    for reduced in (False, True):
        config = DataConfig(stores=[path], cameras=["front", "wrist"], image_size=48, horizon=4, reduced_decode=reduced)
        ds = StoreDataset(config, split="all")
        items.append(len(ds) - 1)
        video.CACHE.clear()
        batch = ds.__getitems__(items)
        for i, sample in zip(items, batch):
            single = ds[i]
            np.testing.assert_array_equal(sample["images"], single["images"])
            ep = s.episode(sample["episode"])
            cam = ep.cameras[sample["ref_camera"]]
            want, mask, _ = fit_image(cam.frame(sample["t"]), cam.K[sample["t"]], 48)
            got = sample["images"][0].transpose(1, 2, 0)
            if not reduced:
                np.testing.assert_array_equal(got, want)
                continue
            row = cam._a + sample["t"]
            first = row - int(cam._seg.gop_position(cam.name)[row])
            packets = [cam._seg.frame_bytes(cam.name, r) for r in range(first, row + 1)]
            scaled = video.rgb(video.decode(codec, packets)[-1], 96, 72, (48, 36))
            np.testing.assert_array_equal(got[6:42], scaled)  # 96x72 fits 48x36, 6 rows of padding above
            # two resamplers of the same frame (swscale; OpenCV after its I420 conversion), equal up to their
            # rounding and chroma filters: ~2.4 grey levels apart on average on these saturated, sharp bars
            assert np.abs(got.astype(int) - want)[mask].mean() < 4.0


def test_ranged_gets_on_an_object_store(tmp_path):
    """On S3 (moto's real S3 API) a batch of video frames is one ``cat_ranges`` call and reads the same frames."""
    pytest.importorskip("moto")
    from s3_server import serving

    from e2data.store import remote

    with serving("e2data-video"):
        url = "s3://e2data-video/s.zarr"
        _write(url, _episodes()[:2], "av1", gop=GOP)
        local = _write(tmp_path / "s.zarr", _episodes()[:2], "av1", gop=GOP)
        s, here = e2data.open_store(url), e2data.open_store(local)
        calls = []
        real = remote.read_ranges

        def counted(requests):
            calls.append(len(requests))
            return real(requests)

        import e2data.store.frames as frames_module

        original = frames_module.read_ranges
        frames_module.read_ranges = counted  # the real function, counted (restored below)
        try:
            video.CACHE.clear()
            wanted = [(ep.cameras[c], t) for ep in s for c in ("front", "wrist") for t in (3, 11, 12)]
            got = s.read_frames(wanted)
        finally:
            frames_module.read_ranges = original
        assert calls == [len(wanted) - 4]  # one call; frames 11 and 12 share a GOP per episode-camera
        expected = [here.episode(cam.episode.index).cameras[cam.name].frame(t) for cam, t in wanted]
        assert all((a == b).all() for a, b in zip(got, expected))


def test_calibrate_recovers_the_cameras_from_video_frames(tmp_path):
    """`calibrate run` on an av1 store of the textured MuJoCo scene (true poses known) recovers the wrist mount
    and the fixed cameras within test_calibrate.py's tolerances for JPEG frames (0.5 deg, 10 mm)."""
    from e2data import geometry
    from e2data.calibration import synthetic as scene

    sc = scene.make_scene(320, 240)
    try:
        ep, truth = scene.record(sc, scene.trajectory(30))
    finally:
        sc.close()
    for cam in ep.cameras.values():
        cam.calibrated, cam.T_base_cam, cam.calibration = False, np.eye(4), {"K": "cam_fovy", "pose": "unknown"}
    path = _write(tmp_path / "scene.zarr", [ep], "av1")
    res = runner.invoke(
        app,
        ["calibrate", "run", "--store", path, "--episodes", "0:1", "--wrist", "wrist", "--fixed", "front,side"]
        + ["--frames", "30", "--write", "--json"],
    )
    assert res.exit_code == 0, res.output
    cams = json.loads(res.stdout)["results"][0]["cameras"]
    assert all(c["ok"] for c in cams.values()), cams

    def err(T, T_true):
        rot = float(np.degrees(geometry.rotation_angle(T[:3, :3], T_true[:3, :3])))
        return rot, float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1000.0)

    results = [err(np.array(cams["wrist"]["T_ee_cam"]), scene.WRIST_MOUNT)]
    results += [err(np.array(cams[c]["T_base_cam"]), truth[c][0]) for c in ("front", "side")]
    assert all(rot < 0.5 and mm < 10.0 for rot, mm in results), results
    assert e2data.open_store(path).episode(0).cameras["front"].calibrated
