"""Reading video-coded frames (``store/video.py``, ``store/frames.py``): the thread's persistent decoder against
a fresh one, GOP decodes counted by ``video.DECODES``, frames scaled in their colour conversion."""

from __future__ import annotations

import av
import numpy as np
import pytest
from synthetic import bar_episode, frame_number

import e2data
from e2data.images import VIDEO_CODECS
from e2data.store import RunInfo, StoreWriter, video

GOP = 4
LENGTHS = (10, 7)  # GOPs of 4, 4, 2 and 4, 3


@pytest.fixture(scope="module", params=["av1", "h264"])
def store(request, tmp_path_factory):
    """(codec, path) of a store of two bar episodes, cameras front and wrist (96x72), GOPs of 4; read-only."""
    path = tmp_path_factory.mktemp(f"read-{request.param}") / "s.zarr"
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="read"), encoding=request.param, gop=GOP)
    for i, T in enumerate(LENGTHS):
        ep = bar_episode(T=T, seed=i, size=(96, 72))
        w.write(ep, key=ep.source_id, ordinal=i)
    return request.param, str(path)


def _packets(cam, first: int, last: int) -> list[bytes]:
    return [cam._seg.frame_bytes(cam.name, cam._a + r) for r in range(first, last + 1)]


def _fresh(codec: str, packets: list[bytes]) -> list:
    """The frames of ``packets`` from a decoder opened for them alone, drained at the end."""
    ctx = av.CodecContext.create(VIDEO_CODECS[codec].decoder, "r")
    ctx.thread_count = 1
    frames = [f for p in packets for f in ctx.decode(av.Packet(p))]
    return frames + list(ctx.decode(None))


def test_the_persistent_decoder_gives_a_fresh_decoders_frames_at_every_position_across_interleaved_streams(store):
    codec, path = store
    s = e2data.open_store(path)
    cams = [ep.cameras[c] for ep in s for c in ("front", "wrist")]
    # every (stream, GOP, position), the streams interleaved: each decode follows another stream's GOP
    work = [(cam, g, p) for g in range(0, max(LENGTHS), GOP) for p in range(GOP) for cam in cams if g + p < len(cam)]
    assert len({id(c) for c, _, _ in work}) == 4 and len(work) == sum(LENGTHS) * 2
    for cam, g, p in work:
        packets = _packets(cam, g, g + p)
        got = video.decode(codec, packets)  # the thread's decoder, kept from call to call
        want = _fresh(codec, packets)
        assert len(got) == len(want) == p + 1
        for a, b in zip(got, want):  # the Y, U and V planes without their row padding
            assert a.format.name == b.format.name == "yuv420p"
            np.testing.assert_array_equal(a.to_ndarray(), b.to_ndarray())
        assert frame_number(video.rgb(got[-1], cam.width, cam.height)) == g + p


def test_a_batch_decodes_each_gop_it_needs_once(store):
    codec, path = store
    s = e2data.open_store(path)
    front, wrist = s.episode(0).cameras["front"], s.episode(1).cameras["wrist"]
    # ep0 front: GOP 0 at positions 3, 0, 1 (decoded up to 3: 4 packets), GOP 8 at 1 (2); ep1 wrist GOP 4 at 2 (3)
    wanted = [(front, 3), (wrist, 6), (front, 0), (front, 9), (front, 1)]
    video.CACHE.clear()
    before = video.DECODES.snapshot()
    frames = s.read_frames(wanted, cache=False)
    gops, packets = (a - b for a, b in zip(video.DECODES.snapshot(), before))
    assert [frame_number(f) for f in frames] == [3, 6, 0, 9, 1]
    assert (gops, packets) == (3, 4 + 2 + 3)
    before = video.DECODES.snapshot()  # one at a time: each frame its own GOP decode, up to the frame
    singles = [cam.frames([t])[0] for cam, t in wanted]
    gops, packets = (a - b for a, b in zip(video.DECODES.snapshot(), before))
    assert (gops, packets) == (5, 4 + 3 + 1 + 2 + 2)
    assert all((a == b).all() for a, b in zip(frames, singles))
    video.CACHE.clear()  # through the cache: a GOP decoded once up to its furthest frame serves the others
    s.read_frames(wanted)
    before = video.DECODES.snapshot()
    again = s.read_frames(wanted)
    assert video.DECODES.snapshot() == before and all((a == b).all() for a, b in zip(frames, again))


def test_frames_scaled_in_their_colour_conversion(store):
    codec, path = store
    s = e2data.open_store(path)
    cam = s.episode(0).cameras["front"]
    video.CACHE.clear()
    full = s.read_frames([(cam, 5)])[0]
    small, same = s.read_frames([(cam, 5), (cam, 5)], sizes=[(48, 36), None])
    assert full.shape == (72, 96, 3) and small.shape == (36, 48, 3)
    np.testing.assert_array_equal(same, full)
    frame = video.decode(codec, _packets(cam, 4, 5))[-1]  # step 5: position 1 of the GOP at step 4
    want = frame.reformat(width=48, height=36, format="rgb24", interpolation="AREA").to_ndarray()
    np.testing.assert_array_equal(small, want)
    # the area average of the full-size RGB image, up to the two conversions' rounding and chroma filters
    area = full.reshape(36, 2, 48, 2, 3).mean(axis=(1, 3))
    assert np.abs(small - area).mean() < 4.0


def test_an_odd_sized_frame_is_cropped_before_it_is_scaled(tmp_path):
    w = StoreWriter(str(tmp_path / "odd.zarr"), RunInfo(source="synthetic", input="odd"), encoding="h264", gop=GOP)
    ep = bar_episode(T=5, seed=0, size=(95, 71))
    w.write(ep, key=ep.source_id, ordinal=0)
    s = e2data.open_store(str(tmp_path / "odd.zarr"))
    cam = s.episode(0).cameras["front"]
    full = cam.frame(2)
    assert full.shape == (71, 95, 3)
    (small,) = s.read_frames([(cam, 2)], sizes=[(47, 35)])
    import cv2

    np.testing.assert_array_equal(small, cv2.resize(full, (47, 35), interpolation=cv2.INTER_AREA))


def test_a_frame_grown_to_its_size_is_resized_like_a_jpeg_frame(store):
    import cv2

    _, path = store
    cam = e2data.open_store(path).episode(0).cameras["wrist"]
    full = cam.frame(3)
    (big,) = cam.episode.store.read_frames([(cam, 3)], sizes=[(128, 96)])
    np.testing.assert_array_equal(big, cv2.resize(full, (128, 96), interpolation=cv2.INTER_LINEAR))


def _nal_types(data: bytes) -> list[int]:
    """The NAL unit types of an H.264 Annex B byte string, in order."""
    return [chunk[0] & 0x1F for chunk in data.split(b"\x00\x00\x01")[1:] if chunk]


def test_an_h264_decoder_parses_a_keyframes_parameter_sets_only_when_they_change():
    from synthetic import bar_frames

    small = video.encode(bar_frames(6, (64, 48), phase=1), "h264", 20, 3)[0]  # its own SPS (another size)
    large = video.encode(bar_frames(6, (96, 72), phase=2), "h264", 20, 3)[0]
    other = video.encode(bar_frames(6, (96, 72), phase=3), "h264", 20, 3)[0]  # the same SPS/PPS as large's
    for stream in (small, large):
        for g in (0, 3):  # each keyframe opens with its SPS and PPS, then an SEI or the slice
            n = video.parameter_sets(stream[g])
            assert _nal_types(stream[g][:n]) == [7, 8] and _nal_types(stream[g][n:])[0] in (5, 6)
        assert video.parameter_sets(stream[1]) == 0  # an inter frame: none
    assert large[0][: video.parameter_sets(large[0])] == other[0][: video.parameter_sets(other[0])]
    assert small[0][: video.parameter_sets(small[0])] != large[0][: video.parameter_sets(large[0])]
    # GOPs of the three streams interleaved on the thread's decoder: parsed only where the parameter sets change
    work = [(small, 0, 3), (large, 0, 1), (other, 3, 3), (large, 3, 2), (small, 3, 1), (small, 0, 2), (other, 0, 1)]
    parsed = [0, 1, 0, 0, 1, 0, 1]
    video.decode("h264", small[:1])  # the decoder holds small's parameter sets
    for (stream, g, n), want_parsed in zip(work, parsed):
        before = video.DECODES.parameter_sets
        got = video.decode("h264", stream[g : g + n])
        assert video.DECODES.parameter_sets - before == want_parsed
        want = _fresh("h264", stream[g : g + n])
        assert len(got) == len(want) == n
        for a, b in zip(got, want):  # a fresh decoder's pixels, every position
            np.testing.assert_array_equal(a.to_ndarray(), b.to_ndarray())


def test_h264_streams_are_stored_without_x264s_text_sei_and_decode_to_the_same_pixels():
    from fractions import Fraction

    from synthetic import bar_frames

    rgb = bar_frames(5, (64, 48), phase=4)
    spec = VIDEO_CODECS["h264"]
    stored, _ = video.encode(rgb, "h264", spec.crf, spec.gop)
    ctx = av.CodecContext.create(spec.encoder, "w")  # the same encoder and settings, its packets as they come
    ctx.width, ctx.height, ctx.pix_fmt = 64, 48, spec.pix_fmt
    ctx.time_base, ctx.framerate = Fraction(1, 30), Fraction(30)
    ctx.thread_count = 1
    ctx.options = {**spec.options, "crf": str(spec.crf), **spec.gop_options(spec.gop)}
    raw = []
    for i, frame in enumerate(rgb):
        vf = av.VideoFrame.from_ndarray(frame, format="rgb24").reformat(format=spec.pix_fmt)
        vf.pts = i
        raw += [bytes(p) for p in ctx.encode(vf)]
    raw += [bytes(p) for p in ctx.encode(None)]
    assert b"x264 - core" in raw[0] and not any(b"x264 - core" in p for p in stored)
    assert 6 in _nal_types(raw[0]) and 6 not in _nal_types(stored[0])
    assert len(raw[0]) - len(stored[0]) > 300 and stored[1:] == raw[1:]
    for a, b in zip(_fresh("h264", stored), _fresh("h264", raw)):
        np.testing.assert_array_equal(a.to_ndarray(), b.to_ndarray())


@pytest.mark.parametrize("codec", ["av1", "h264"])
def test_each_packet_gives_its_frame_at_once_so_nothing_past_the_target_is_decoded(codec):
    from synthetic import bar_frames

    spec = VIDEO_CODECS[codec]
    packets, positions = video.encode(bar_frames(2 * spec.gop + 1, (64, 48)), codec, spec.crf, spec.gop)
    dec = video._Decoder(codec)  # the decoder as video.decode configures it
    for t, packet in enumerate(packets):  # every frame out at its own packet: no reorder delay, no drain
        out = dec.ctx.decode(av.Packet(packet))
        assert len(out) == 1, (codec, t, positions[t])
        assert frame_number(video.rgb(out[0], 64, 48)) == t
    assert list(dec.ctx.decode(None)) == []
