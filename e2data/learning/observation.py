"""The model's view of one step, built the same way for training samples and closed-loop evaluation.

``build_observation`` takes base-frame quantities (frames at the stored resolution, K, T_base_cam in OpenCV
axes, T_base_ee, openness) and returns only relative ones (camera-to-reference poses, the end-effector in
the reference camera) plus the resized, padded images and their K; see ``dataset`` for the keys and units.

Images: a W x H camera image is resized to fit S x S keeping its aspect ratio (``ImageFit``: new size
round(W*s) x round(H*s), s = min(S/W, S/H)), centre-padded with zeros, and K follows exactly in the
pixel-centre convention, u' = (u + 0.5) * new_width / W - 0.5 + left (``geometry.K_scale`` then the pad
offset). Shrinking uses ``cv2.INTER_AREA``, enlarging ``cv2.INTER_LINEAR``. The loader decodes stored JPEG
frames straight to a reduced size when the input is at most half the stored size (``decode_fitted``:
libjpeg's DCT scaling by 1/2, 1/4 or 1/8, then the area resize; only when W and H divide by the factor, so
the reduced pixel grid is exactly the stored one averaged and K maps the same way). The result differs from
the full-size decode + area resize by the DCT scaling's rounding (the tests bound it at 1.5 grey levels on
average, and projections at 0.15 px).

Robot masks (``train --mask-robot``, ``ROBOT_MASK_MODES``): the pixels a camera's stored ``robot_mask`` labels
as the masked parts (``arm``: label 1 only, the gripper (2) stays visible; ``robot``: labels 1 and 2) are set to
one constant colour (``ROBOT_MASK_FILL``, mid grey) at the scale the frame is decoded at, before the fit
(``fill_decoded``, the one rule, called by the loader (``dataset``) and the closed-loop evaluators (``rollout``)):

* the fill scale 1/r is ``mask_fit``'s ``reduce``: the reduced-decode factor of the frame's geometry (8, 4 or 2
  when W and H divide by it and W/r x H/r still covers the fitted size, as for the JPEG DCT decode), 1 when
  none fits, when ``reduced_decode`` is off, or under the ``stored`` rule (``MASK_SCALES``; what checkpoints
  written before the rule was recorded were trained with);
* the frame at 1/r: a JPEG decoded by libjpeg's DCT scaling, a video frame scaled to it in its colour
  conversion (swscale's area filter, ``store.video.rgb``), any other frame (PNG, a rendered one in evaluation)
  area-averaged over r x r blocks (``reduce_frame``, what both approximate);
* the pixels filled at 1/r: ``reduce_pixels``, a reduced pixel is filled when any of the r x r stored pixels
  under it is (a max-pool, so every stored robot pixel lies under a filled one: no robot colour enters an
  unfilled reduced pixel, up to the codec's own spread of colour); with ``arm`` a gripper pixel is filled
  only when its block also holds an arm pixel;
* then the fit (``fit_pixels``) blends the filled pixels into their neighbours alike in training and evaluation.

Masks off, none of this runs (no mask is read, frames decode as above).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .. import geometry
from ..episode import ARM, GRIPPER
from ..errors import E2DataError

# train --mask-robot: mode -> the robot_mask labels whose pixels are filled
ROBOT_MASK_MODES = {"none": (), "arm": (ARM,), "robot": (ARM, GRIPPER)}
# the fill, RGB uint8: mid grey, about 0 after the policy's x / 127.5 - 1 (recorded in each checkpoint)
ROBOT_MASK_FILL = (128, 128, 128)
# where the fill is applied (``mask_fit``): at the decoded scale 1/r, or at the stored size (r = 1: the rule of
# checkpoints that record no scale)
MASK_SCALES = ("decoded", "stored")


def check_mask_mode(mode: str, scale: str = "decoded") -> str:
    """``mode`` if it is one of ``ROBOT_MASK_MODES`` and ``scale`` one of ``MASK_SCALES``, else one line
    naming the choices."""
    if mode not in ROBOT_MASK_MODES:
        raise E2DataError(f"--mask-robot {mode!r}: expected one of {', '.join(ROBOT_MASK_MODES)}")
    if scale not in MASK_SCALES:
        raise E2DataError(f"mask_scale {scale!r}: expected one of {', '.join(MASK_SCALES)}")
    return mode


def robot_pixels(labels: np.ndarray, mode: str) -> np.ndarray:
    """(..., H, W) uint8 ``robot_mask`` labels -> (..., H, W) bool, True on the pixels ``mode`` fills."""
    which = ROBOT_MASK_MODES[mode]
    labels = np.asarray(labels)
    if which == (ARM,):
        return labels == ARM
    return (labels == ARM) | (labels == GRIPPER)


def fill_robot(rgb: np.ndarray, pixels: np.ndarray, fill=ROBOT_MASK_FILL) -> np.ndarray:
    """The one robot fill: (H,W,3) uint8 RGB with ``pixels`` ((H,W) bool, ``robot_pixels`` of the same
    frame's mask: same size and orientation, row 0 = top) set to ``fill``. Returns the filled frame: ``rgb``
    itself when it is writable and C-contiguous, else a filled copy. Cost: one masked copy (``cv2.copyTo``, a few
    microseconds at 224 px, where numpy's boolean assignment takes 50x that) from a cached frame of the fill."""
    h, w = rgb.shape[:2]
    if pixels.shape != (h, w):
        raise ValueError(f"robot mask is {pixels.shape[1]}x{pixels.shape[0]}, frame {w}x{h}")
    if not (rgb.flags.writeable and rgb.flags.c_contiguous):
        rgb = np.ascontiguousarray(rgb).copy() if rgb.flags.c_contiguous else np.ascontiguousarray(rgb)
    mask = np.ascontiguousarray(pixels).view(np.uint8)
    return cv2.copyTo(_fill_frame(h, w, tuple(int(v) for v in fill)), mask, rgb)


@functools.lru_cache(maxsize=32)
def _fill_frame(h: int, w: int, fill: tuple[int, int, int]) -> np.ndarray:
    """(h,w,3) uint8 of ``fill``, read-only, shared."""
    frame = np.empty((h, w, 3), np.uint8)
    frame[...] = fill
    frame.setflags(write=False)
    return frame


# cv2's IMREAD_REDUCED_COLOR_k flags ask for BGR; the same DCT scaling with RGB output
_REDUCED_RGB = {
    k: (flag & ~cv2.IMREAD_COLOR) | cv2.IMREAD_COLOR_RGB
    for k, flag in ((2, cv2.IMREAD_REDUCED_COLOR_2), (4, cv2.IMREAD_REDUCED_COLOR_4), (8, cv2.IMREAD_REDUCED_COLOR_8))
}


@dataclass(frozen=True, eq=False)  # compared and hashed by identity: ``image_fit`` hands out one per geometry
class ImageFit:
    """Where a ``width`` x ``height`` image goes in the ``size`` x ``size`` input: resized to
    ``new_width`` x ``new_height`` at (``left``, ``top``); ``reduce`` is the JPEG DCT scale to decode at
    (1 = full size). ``K_map`` (3,3) maps K of the stored image to K of the input (K' = K_map @ K)."""

    width: int
    height: int
    size: int
    new_width: int
    new_height: int
    left: int
    top: int
    reduce: int
    K_map: np.ndarray
    mask: np.ndarray  # (S,S) bool, True on real pixels (read-only, shared)


@functools.lru_cache(maxsize=256)
def image_fit(width: int, height: int, size: int, reduced_decode: bool = False) -> ImageFit:
    """The fit of a ``width`` x ``height`` image into ``size`` px (``reduced_decode``: the source is a JPEG
    that may be decoded at a reduced DCT scale)."""
    s = min(size / width, size / height)
    nw, nh = max(1, int(round(width * s))), max(1, int(round(height * s)))
    left, top = (size - nw) // 2, (size - nh) // 2
    sx, sy = nw / width, nh / height
    K_map = np.array([[sx, 0.0, 0.5 * sx - 0.5 + left], [0.0, sy, 0.5 * sy - 0.5 + top], [0.0, 0.0, 1.0]])
    mask = np.zeros((size, size), dtype=bool)
    mask[top : top + nh, left : left + nw] = True
    mask.setflags(write=False)
    K_map.setflags(write=False)
    reduce = 1
    if reduced_decode:
        for k in (8, 4, 2):
            if width % k == 0 and height % k == 0 and width // k >= nw and height // k >= nh:
                reduce = k
                break
    return ImageFit(width, height, size, nw, nh, left, top, reduce, K_map, mask)


def fit_pixels(rgb: np.ndarray, fit: ImageFit) -> np.ndarray:
    """(h,w,3) RGB (the stored image, or the stored image decoded at 1/``fit.reduce``) -> (new_height, new_width, 3)."""
    h, w = rgb.shape[:2]
    if (w, h) == (fit.new_width, fit.new_height):
        return rgb
    interp = cv2.INTER_AREA if fit.new_width < w else cv2.INTER_LINEAR
    return cv2.resize(rgb, (fit.new_width, fit.new_height), interpolation=interp)


def decode_fitted(
    data: bytes | np.ndarray, fit: ImageFit, pixels: np.ndarray | None = None, fill=ROBOT_MASK_FILL
) -> np.ndarray:
    """Encoded frame bytes -> (new_height, new_width, 3) RGB, decoded at 1/``fit.reduce`` scale when > 1 (a JPEG
    by its DCT scaling, other bytes decoded whole then ``reduce_frame``); an already decoded frame (a video
    frame, ``Store.read_frames``; never written to) at the stored size or at 1/``fit.reduce`` is reduced likewise,
    then fitted. ``pixels`` (bool, at 1/``fit.reduce``: ``reduce_pixels`` of the frame's ``robot_pixels``): set
    to ``fill`` (``fill_robot``) on the decoded frame, before the fit (``fill_decoded``'s rule)."""
    if isinstance(data, np.ndarray) and data.ndim == 3:
        if fit.reduce > 1 and data.shape[:2] == (fit.height, fit.width):
            rgb = reduce_frame(data, fit.reduce)
        else:  # the fitted or the 1/reduce size (``read_frames``' sizes); a copy to fill: it may be a cache entry
            rgb = data if pixels is None else data.copy()
    else:
        buf = np.frombuffer(data, dtype=np.uint8)
        dct = fit.reduce > 1 and buf[:2].tobytes() == b"\xff\xd8"  # a JPEG (its SOI marker): the DCT decode
        rgb = cv2.imdecode(buf, _REDUCED_RGB[fit.reduce] if dct else cv2.IMREAD_COLOR_RGB)
        if rgb is None:
            raise ValueError("could not decode image bytes")
        if fit.reduce > 1 and not dct and rgb.shape[:2] == (fit.height, fit.width):
            rgb = reduce_frame(rgb, fit.reduce)
        expected = (fit.height // fit.reduce, fit.width // fit.reduce)
        if rgb.shape[:2] != expected:
            raise ValueError(f"decoded image is {rgb.shape[1]}x{rgb.shape[0]}, expected {expected[1]}x{expected[0]}")
    if pixels is not None:
        rgb = fill_robot(rgb, pixels, fill)
    return fit_pixels(rgb, fit)


def mask_fit(width: int, height: int, size: int, reduced_decode: bool = True, scale: str = "decoded") -> ImageFit:
    """The fit of a masked camera's ``width`` x ``height`` frames into ``size`` px, whatever their encoding: its
    ``reduce`` r is the scale 1/r the fill is applied at (``fill_decoded``; r = 1 when ``reduced_decode`` is off
    or under the ``stored`` rule)."""
    check_mask_mode("none", scale)
    return image_fit(width, height, size, reduced_decode and scale == "decoded")


def reduce_frame(rgb: np.ndarray, r: int) -> np.ndarray:
    """(H,W,3) uint8 -> (H/r, W/r, 3): the mean of each r x r block (``cv2.INTER_AREA`` at an integer factor,
    rounded), what libjpeg's DCT scaling by 1/r approximates; ``rgb`` itself when r is 1."""
    if r == 1:
        return rgb
    h, w = rgb.shape[:2]
    return cv2.resize(rgb, (w // r, h // r), interpolation=cv2.INTER_AREA)


def reduce_pixels(pixels: np.ndarray, r: int) -> np.ndarray:
    """(..., H, W) bool (``robot_pixels``; H and W divisible by r) -> (..., H/r, W/r) bool: True where any of
    the r x r pixels under the reduced pixel is (a max-pool); ``pixels`` itself when r is 1."""
    if r == 1:
        return pixels
    h, w = pixels.shape[-2:]
    if h % r or w % r:
        raise ValueError(f"robot mask {w}x{h} does not divide by {r}")
    # the OR of each block's r rows, then of its r columns: 2(r-1) strided ORs (reshape(..., r, ..., r).any()
    # costs about 20x as much)
    rows = pixels[..., 0::r, :].copy()
    for k in range(1, r):
        rows |= pixels[..., k::r, :]
    out = rows[..., 0::r].copy()
    for k in range(1, r):
        out |= rows[..., k::r]
    return out


def packed_fill(labels: np.ndarray, mode: str, r: int) -> np.ndarray:
    """(T,H,W) uint8 ``robot_mask`` labels -> (T, H/r, ceil(W/(8r))) uint8: the bits of the pixels to fill at
    the scale 1/r (``reduce_pixels`` of ``robot_pixels``), packed along rows (``np.packbits``, big-endian);
    ``np.unpackbits(bits[t], axis=-1, count=W // r).view(bool)`` gives step t's."""
    return np.packbits(reduce_pixels(robot_pixels(labels, mode), r), axis=-1)


def fill_decoded(rgb: np.ndarray, labels: np.ndarray, mode: str, fit: ImageFit, fill=ROBOT_MASK_FILL) -> np.ndarray:
    """The robot fill of a decoded (H,W,3) uint8 frame at its stored (or rendered) size with its (H,W)
    ``robot_mask`` labels (``mask_fit``'s ``fit``): reduced to 1/``fit.reduce`` (``reduce_frame``), filled where
    ``reduce_pixels`` of ``robot_pixels(labels, mode)`` is True, then fitted -> (new_height, new_width, 3). The
    loader does the same from the stored bytes (``decode_fitted`` with the pooled mask it caches); ``rgb`` is
    not written to."""
    small = reduce_frame(rgb, fit.reduce)
    small = small.copy() if small is rgb else small
    return fit_pixels(fill_robot(small, reduce_pixels(robot_pixels(labels, mode), fit.reduce), fill), fit)


def fit_image(rgb: np.ndarray | None, K: np.ndarray, size: int, src_hw: tuple[int, int] | None = None):
    """Resize (H,W,3) uint8 RGB to fit ``size`` x ``size`` keeping the aspect ratio, centre-pad with zeros.

    Returns ``(image (S,S,3) uint8, mask (S,S) bool, K' (3,3))``; K' maps camera points to pixels of the
    padded image (pixel-centre convention). ``rgb=None`` with ``src_hw`` gives only the mask and K'.
    """
    H, W = rgb.shape[:2] if rgb is not None else src_hw
    fit = image_fit(int(W), int(H), int(size))
    out = np.zeros((size, size, 3), dtype=np.uint8)
    if rgb is not None:
        out[fit.top : fit.top + fit.new_height, fit.left : fit.left + fit.new_width] = fit_pixels(rgb, fit)
    return out, fit.mask.copy(), fit.K_map @ np.asarray(K, dtype=np.float64)


@dataclass(frozen=True)
class _Layout:
    """What stays the same for every sample with the same image fits: the (N,S,S) mask, the K maps of the
    N slots (padded slots repeat the last real camera), the slots' camera indices and the camera mask."""

    size: int
    full: bool  # every real camera fills its S x S square (no padding pixels to zero)
    mask: np.ndarray
    K_maps: np.ndarray
    slots: np.ndarray
    camera_mask: np.ndarray


@functools.lru_cache(maxsize=256)
def _layout(fits: tuple[ImageFit, ...], max_cameras: int) -> _Layout:
    n, N, S = len(fits), max_cameras, fits[0].size
    slots = np.minimum(np.arange(N), n - 1)
    mask = np.zeros((N, S, S), dtype=bool)
    for i, fit in enumerate(fits):
        mask[i] = fit.mask
    full = all(fit.new_width == S and fit.new_height == S for fit in fits)
    return _Layout(S, full, mask, np.stack([fits[j].K_map for j in slots]), slots, np.arange(N) < n)


def assemble(
    images: Sequence[np.ndarray],
    fits: Sequence[ImageFit],
    K: np.ndarray,
    T_base_cam: np.ndarray,
    T_base_ee: np.ndarray,
    gripper: float,
    max_cameras: int,
) -> dict:
    """The observation from already fitted images (``fit_pixels``/``decode_fitted``) and their fits, K (n,3,3)
    of the stored images, T_base_cam (n,4,4), T_base_ee (4,4), openness; camera 0 is the reference.
    Cameras n..max_cameras-1 are padding: no pixels, the geometry of the last real camera.

    Per-sample work is kept to a few array operations (the loader's budget is a fraction of a JPEG decode):
    the masks and K maps of a camera layout are computed once (``_layout``), K and the poses of all
    cameras are transformed in one matrix product each, and the images are split into planes in place."""
    n, N = len(images), max_cameras
    if not 1 <= n <= N:
        raise ValueError(f"expected 1..{N} cameras, got {n}")
    layout = _layout(tuple(fits), N)
    S = layout.size
    pixels = (np.empty if layout.full else np.zeros)((N, 3, S, S), dtype=np.uint8)
    if layout.full and n < N:
        pixels[n:] = 0
    for i, (img, fit) in enumerate(zip(images, fits)):
        region = (slice(fit.top, fit.top + fit.new_height), slice(fit.left, fit.left + fit.new_width))
        planes = [pixels[(i, c) + region] for c in range(3)]
        # HWC -> CHW: cv2.split writes the planes in place (no strided numpy copy); a copy only where it did not
        if any(a is not b for a, b in zip(cv2.split(img, planes), planes)):
            pixels[(i, slice(None)) + region] = img.transpose(2, 0, 1)
    T_base_cam, K = np.asarray(T_base_cam, dtype=np.float64), np.asarray(K, dtype=np.float64)
    if n < N:  # padded slots repeat the last real camera
        T_base_cam, K = T_base_cam[layout.slots], K[layout.slots]
    T_base_ref = T_base_cam[0]
    T_ref_base = np.zeros((4, 4))  # the rigid inverse: R^T, -R^T t
    T_ref_base[:3, :3] = T_base_ref[:3, :3].T
    T_ref_base[:3, 3] = T_ref_base[:3, :3] @ -T_base_ref[:3, 3]
    T_ref_base[3, 3] = 1.0
    T_base_ee = np.asarray(T_base_ee, dtype=np.float64)
    return {
        "images": pixels,
        "image_mask": layout.mask.copy(),
        "camera_mask": layout.camera_mask.copy(),
        "K": (layout.K_maps @ K).astype(np.float32),
        "T_ref_cam": (T_ref_base @ T_base_cam).astype(np.float32),
        "T_ref_ee": (T_ref_base @ T_base_ee).astype(np.float32),
        "gripper": np.float32(geometry.gripper_to_target(float(gripper))),
        "T_base_ref": T_base_ref,
        "ee_pose": T_base_ee,
    }


def build_observation(
    frames: Sequence[np.ndarray],
    K: Sequence[np.ndarray],
    T_base_cam: Sequence[np.ndarray],
    T_base_ee: np.ndarray,
    gripper: float,
    size: int,
    max_cameras: int,
    robot_masks: Sequence[np.ndarray] | None = None,
    mask_mode: str = "none",
    fill=ROBOT_MASK_FILL,
    mask_scale: str = "decoded",
    reduced_decode: bool = True,
) -> dict:
    """The model's view of one step, from base-frame quantities. Camera 0 is the reference camera.

    ``frames`` (H,W,3) uint8 RGB at the stored resolution, ``K`` (3,3) for those frames, ``T_base_cam``
    (4,4) OpenCV axes, ``T_base_ee`` (4,4), ``gripper`` openness 0..1. Shared by the loader (which decodes
    straight to the fitted size, ``decode_fitted``, then calls ``assemble``) and the closed-loop evaluator.
    With ``mask_mode`` other than 'none', ``robot_masks`` ((H,W) uint8 labels, one per frame, pixel for pixel)
    say which pixels are set to ``fill``, by the loader's rule (``fill_decoded`` at ``mask_fit``'s scale, from
    the run's ``mask_scale`` and ``reduced_decode``); the frames are not written to.
    """
    if not 1 <= len(frames) <= max_cameras:
        raise ValueError(f"expected 1..{max_cameras} cameras, got {len(frames)}")
    if mask_mode != "none":
        fits = [mask_fit(f.shape[1], f.shape[0], size, reduced_decode, mask_scale) for f in frames]
        images = [fill_decoded(f, m, mask_mode, fit, fill) for f, m, fit in zip(frames, robot_masks, fits)]
    else:
        fits = [image_fit(f.shape[1], f.shape[0], size) for f in frames]
        images = [fit_pixels(f, fit) for f, fit in zip(frames, fits)]
    return assemble(
        images,
        fits,
        np.stack(K),
        np.stack(T_base_cam),
        T_base_ee,
        gripper,
        max_cameras,
    )
