"""Image encoding for the store: RGB uint8 frames <-> JPEG/PNG bytes (OpenCV, which releases the GIL), and the
video codecs a store may hold its frames in (``VIDEO_CODECS``: encoder, decoder and settings; the GOP stream
itself is ``store/video.py``, LeRobot's MP4 files ``formats/video.py``)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

ENCODINGS = ("jpeg", "png")  # one still image per frame
_POOL: ThreadPoolExecutor | None = None


@dataclass(frozen=True)
class VideoCodec:
    """A video codec of the store (``--image-format av1|h264``) through FFmpeg (PyAV).

    ``encoder``/``decoder`` are FFmpeg codec names; ``crf`` and ``gop`` the store's defaults (frames per closed
    GOP); ``options`` the encoder options other than the rate factor and the GOP structure (``gop_options``).
    Frames are coded as ``pix_fmt`` (YUV 4:2:0, FFmpeg's swscale BT.601 conversion both ways)."""

    name: str
    encoder: str
    decoder: str
    crf: int
    gop: int
    crf_range: tuple[int, int]
    options: dict = field(default_factory=dict)
    pix_fmt: str = "yuv420p"

    def gop_options(self, gop: int) -> dict:
        """Encoder options for closed GOPs of exactly ``gop`` frames, each starting with a keyframe that needs
        no earlier frame (no scene-cut keyframes in between, no B-frames, no open GOPs), one thread (the same
        bytes on every machine)."""
        if self.encoder == "libsvtav1":
            return {"svtav1-params": f"keyint={gop}:irefresh-type=2:scd=0:enable-tf=0:lp=1"}
        return {"x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:bframes=0:open-gop=0:threads=1"}


VIDEO_CODECS = {
    "av1": VideoCodec("av1", "libsvtav1", "libdav1d", crf=30, gop=8, crf_range=(0, 63), options={"preset": "12"}),
    # tune fastdecode: CAVLC entropy coding and no deblocking, about half FFmpeg's decode time of the same
    # frames coded with CABAC, for ~10 % more bytes; psnr: no psychovisual rate-distortion or adaptive
    # quantisation (bits spent on fidelity to the frame, not on how it looks); no 8x8 transform (4x4 only:
    # a tenth less decode time at the same bytes and PSNR). Preset fast (trellis, RD mode decision) for the
    # bytes. Measured (docs/store.md, "Video-coded frames"): crf 20, gop 2 stays within LeRobot's export's bytes
    # and quality on both data sets, and a random read decodes a keyframe and at most one frame after it.
    "h264": VideoCodec(
        "h264",
        "libx264",
        "h264",
        crf=20,
        gop=2,
        crf_range=(0, 51),
        options={"preset": "fast", "tune": "fastdecode,psnr", "8x8dct": "0"},
    ),
}
IMAGE_FORMATS = ENCODINGS + tuple(VIDEO_CODECS)  # --image-format


def video_settings(image_format: str, crf: int | None = None, gop: int | None = None) -> tuple[int, int] | None:
    """(crf, gop) of a video ``image_format`` (the codec's defaults where None), None for JPEG/PNG; ValueError
    for an unknown format, a crf outside the codec's range, a gop < 1, or crf/gop with JPEG/PNG."""
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"--image-format {image_format!r}: expected one of {', '.join(IMAGE_FORMATS)}")
    codec = VIDEO_CODECS.get(image_format)
    if codec is None:
        if crf is not None or gop is not None:
            raise ValueError(f"--crf and --gop apply to video frames (--image-format av1|h264), not {image_format}")
        return None
    crf = codec.crf if crf is None else int(crf)
    gop = codec.gop if gop is None else int(gop)
    lo, hi = codec.crf_range
    if not lo <= crf <= hi:
        raise ValueError(f"--crf {crf}: {image_format} takes {lo}..{hi}")
    if not 1 <= gop <= 1024:
        raise ValueError(f"--gop {gop}: expected 1..1024 frames per GOP")
    return crf, gop


def encode(rgb: np.ndarray, encoding: str = "jpeg", quality: int = 95) -> bytes:
    """(H,W,3) RGB uint8 -> encoded bytes."""
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif encoding == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        raise ValueError(f"unknown image encoding {encoding!r}; expected one of {ENCODINGS}")
    if not ok:
        raise ValueError("image encoding failed")
    return buf.tobytes()


def encode_many(frames: np.ndarray, encoding: str = "jpeg", quality: int = 95) -> list[bytes]:
    """Encode (T,H,W,3) frames on a small thread pool."""
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=4)
    return list(_POOL.map(lambda f: encode(f, encoding, quality), frames))


def decode(data: bytes | np.ndarray) -> np.ndarray:
    """Encoded JPEG/PNG bytes -> (H,W,3) RGB uint8."""
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR_RGB)
    if img is None:
        raise ValueError("could not decode image bytes")
    return img
