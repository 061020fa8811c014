"""Image encoding for the store: RGB uint8 frames <-> JPEG/PNG bytes (OpenCV, which releases the GIL)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

ENCODINGS = ("jpeg", "png")
_POOL: ThreadPoolExecutor | None = None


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
