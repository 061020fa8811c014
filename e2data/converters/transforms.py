"""Episode transforms shared by converters (``curate``'s store source; a converter's ``--upright``): trim
idle steps, resize frames, turn upside-down cameras upright.

Each takes and returns an in-memory ``e2data.episode.Episode`` (the writer recomputes the targets), and
records what it did in the episode's metadata or the camera's calibration provenance. The schema's optional
arrays (``schemas.optional_fields``) follow from their declaration alone: every per-step one (first dim N) is
cut with the steps, and a camera array marked ``image`` (shaped like the frames) is resized with its declared
interpolation and turned with the frame; the others are kept as they are.

* ``trim_idle``: openpi's DROID rule. A step t >= 1 is idle when every component of the velocity change
  |v(t) - v(t-1)| is below ``threshold``, with v the finite-difference velocity (units per second) of the
  joints (else of the end-effector position); step 0 is never idle. Idle runs of ``min_idle`` (7) or more
  steps are removed, then kept runs shorter than ``min_kept`` (16) are removed too. openpi applies this to
  DROID's commanded joint velocities; the store keeps joint positions, so their differences stand in.
  Episodes whose metadata carries DROID's own ``keep_ranges`` (applied at conversion) are left as they are.
  A video store's packets (``Camera.packets``) stay packets where the kept steps are whole GOPs; a camera
  with a GOP cut has its kept frames decoded (the writer encodes them again), named in the metadata
  (``trim_idle["gops_cut"]``).
* ``resize``: frames scaled to fit ``size`` x ``size`` (aspect kept, INTER_AREA when shrinking) and
  re-encoded (a camera already of that size is left as it is, its JPEG bytes or video packets too). K is
  scaled exactly in the pixel-centre convention (``geometry.K_scale``: c' = (c + 0.5) s - 0.5, the
  convention cv2.resize samples with);
  image-shaped arrays with their schema's interpolation (depth: nearest neighbour, no mixed depths).
* ``upright``: a camera whose image "down" axis (OpenCV +y) points up in the base frame
  (``geometry.upside_down``: mean z > 0.5; Meta-world's ``corner`` cameras converted with ``--no-upright``)
  is rotated 180 degrees about its optical axis: the image becomes
  ``img[::-1, ::-1]``, K's principal point c' = (W-1-cx, H-1-cy), ``T_base_cam`` is right-multiplied by
  diag(-1,-1,1,1). A rotation, never a mirror: det R stays +1 and every point projects where the rotated
  image shows it.
"""

from __future__ import annotations

import copy

import cv2
import numpy as np

from .. import geometry as geom
from .. import images as imgs
from ..episode import Camera, Episode
from ..geometry import upside_down
from ..schemas import optional_fields

MIN_IDLE = 7
MIN_KEPT = 16
IDLE_THRESHOLD = 1e-3


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) runs of True."""
    padded = np.concatenate([[False], mask, [False]]).astype(int)
    d = np.diff(padded)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def idle_keep_mask(
    signal: np.ndarray,
    timestamps: np.ndarray,
    threshold: float = IDLE_THRESHOLD,
    min_idle: int = MIN_IDLE,
    min_kept: int = MIN_KEPT,
) -> np.ndarray:
    """(T,) True for the steps the rule keeps; ``signal`` (T,D) positions (joints or EE translation)."""
    T = len(signal)
    if T < 3:
        return np.ones(T, dtype=bool)
    dt = np.diff(np.asarray(timestamps, dtype=np.float64))
    dt = np.where(dt > 0, dt, np.median(dt[dt > 0]) if (dt > 0).any() else 1.0)
    v = np.diff(np.asarray(signal, dtype=np.float64), axis=0) / dt[:, None]  # v[i]: velocity over steps i -> i+1
    v = np.concatenate([v[:1], v])  # step t's velocity; step 0 has no change
    idle = np.concatenate([[False], np.all(np.abs(np.diff(v, axis=0)) < threshold, axis=1)])
    keep = np.ones(T, dtype=bool)
    for a, b in _runs(idle):
        if b - a >= min_idle:
            keep[a:b] = False
    for a, b in _runs(keep):
        if b - a < min_kept:
            keep[a:b] = False
    return keep


def _replace(obj, **changes):
    """A shallow copy of ``obj`` (an Episode or Camera) with ``changes``: every other attribute, the optional
    arrays included, is kept as it is."""
    out = copy.copy(obj)
    out.__dict__.update(changes)
    return out


def _optional(obj, kind: str, fn, images_only: bool = False) -> dict:
    """attribute -> ``fn(field, values)`` for every optional array of the schema that ``obj`` records (with
    ``images_only``, those the schema marks 'image': shaped like the camera's frames)."""
    out = {}
    for f in optional_fields(kind):
        values = getattr(obj, f.attribute, None)
        if values is not None and (f.image is not None or not images_only):
            out[f.attribute] = fn(f, values)
    return out


def _take(ep: Episode, idx: np.ndarray) -> tuple[Episode, list[str]]:
    """(the steps ``idx`` of ``ep``: every per-step array (the schema's first dim N) sliced on its step axis,
    the cameras whose video packets ``idx`` cuts inside a GOP). A camera's ``packets`` are kept where ``idx``
    keeps whole GOPs (``VideoPackets.take``), else its kept frames are decoded (the writer encodes them)."""

    def rows(f, values):
        return np.asarray(values)[idx] if f.per_step else values

    cams, cut = {}, []
    for n, c in ep.cameras.items():
        if c.jpeg is not None:
            kw = dict(jpeg=[c.jpeg[i] for i in idx])
        elif c.packets is not None and (kept := c.packets.take(idx)) is not None:
            kw = dict(packets=kept)
        else:
            if c.packets is not None:
                cut.append(n)
            kw = dict(rgb=_frames_rgb(c)[idx], packets=None)
        cams[n] = _replace(
            c,
            K=np.asarray(c.K)[idx] if np.ndim(c.K) == 3 else c.K,
            T_base_cam=np.asarray(c.T_base_cam)[idx] if np.ndim(c.T_base_cam) == 3 else c.T_base_cam,
            **kw,
            **_optional(c, "camera", rows),
        )
    return _replace(
        ep,
        ee_pose=ep.ee_pose[idx],
        gripper=ep.gripper[idx],
        timestamps=ep.timestamps[idx],
        cameras=cams,
        metadata=dict(ep.metadata),
        **_optional(ep, "segment", rows),
    ), cut


def trim_idle(
    ep: Episode, threshold: float = IDLE_THRESHOLD, min_idle: int = MIN_IDLE, min_kept: int = MIN_KEPT
) -> Episode:
    """The episode without its idle steps (see the module docstring); unchanged when DROID's own keep ranges
    were applied at conversion. Raises ``EpisodeError`` when nothing is left."""
    from ..errors import EpisodeError

    if isinstance(ep.metadata.get("keep_ranges"), list):
        ep.metadata["trim_idle"] = {"rule": "source keep_ranges (applied at conversion)", "removed": 0}
        return ep
    signal, name = (ep.joints, "joints") if ep.joints is not None else (ep.ee_pose[:, :3, 3], "ee translation")
    keep = idle_keep_mask(signal, ep.timestamps, threshold, min_idle, min_kept)
    if not keep.any():
        raise EpisodeError(
            ep.source_id, "trim-idle", f"no run of >= {min_kept} non-idle steps (all {len(ep)} steps idle or short)"
        )
    out, cut = _take(ep, np.flatnonzero(keep))
    out.metadata["trim_idle"] = {
        "rule": f"openpi DROID rule on {name} velocity change < {threshold:g}/s; idle runs >= {min_idle} "
        f"removed, kept runs >= {min_kept}",
        "kept_ranges": [list(r) for r in _runs(keep)],
        "removed": int((~keep).sum()),
        "steps_before": len(ep),
        **({"gops_cut": cut} if cut else {}),
    }
    return out


def _frames_rgb(c: Camera) -> np.ndarray:
    """(T,H,W,3) uint8 RGB of the camera's frames, decoded from its JPEG bytes or video packets if need be."""
    if c.rgb is not None:
        return c.rgb
    if c.packets is not None:
        from ..store.video import decode_stream

        p = c.packets
        return decode_stream(p.codec, p.packets, p.positions, c.width, c.height)
    return np.stack([imgs.decode(b) for b in c.jpeg])


def fitted_size(width: int, height: int, size: int) -> tuple[int, int]:
    s = min(size / width, size / height)
    return max(1, int(round(width * s))), max(1, int(round(height * s)))


def resize(ep: Episode, size: int) -> Episode:
    """Frames fit into ``size`` x ``size`` (aspect kept), K scaled exactly; re-encoded by the writer."""
    cams = {}
    for n, c in ep.cameras.items():
        rgb = _frames_rgb(c)
        H, W = rgb.shape[1:3]
        nw, nh = fitted_size(W, H, size)
        if (nw, nh) == (W, H):
            cams[n] = c
            continue
        interp = cv2.INTER_AREA if nw < W else cv2.INTER_LINEAR
        small = np.stack([cv2.resize(f, (nw, nh), interpolation=interp) for f in rgb])
        images = _optional(c, "camera", lambda f, v, w=nw, h=nh: _resized(v, w, h, f.image), images_only=True)
        cal = dict(c.calibration)
        cal["resized"] = {
            "from": [int(W), int(H)],
            "to": [int(nw), int(nh)],
            "K": "geometry.K_scale (pixel-centre exact)",
        }
        cams[n] = _replace(
            c,
            rgb=small,
            jpeg=None,
            packets=None,
            width=nw,
            height=nh,
            calibration=cal,
            K=geom.K_scale(c.K, nw / W, nh / H),
            **images,
        )
    return _replace(ep, cameras=cams)


INTERPOLATION = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR, "area": cv2.INTER_AREA}


def _resized(values: np.ndarray, width: int, height: int, how: str) -> np.ndarray:
    """(T, H, W, ...) image-shaped per-step values resized to (T, height, width, ...) with the schema's
    interpolation ('nearest' keeps only values that were there)."""
    values = np.asarray(values)
    return np.stack([cv2.resize(v, (width, height), interpolation=INTERPOLATION[how]) for v in values]).reshape(
        (len(values), height, width) + values.shape[3:]
    )


def rotate_camera_180(c: Camera) -> Camera:
    """The same camera rotated 180 degrees about its optical axis (image, K and pose exactly)."""
    rgb = _frames_rgb(c)
    H, W = rgb.shape[1:3]
    cal = dict(c.calibration)
    cal["upright"] = geom.UPRIGHT_NOTE
    return _replace(
        c,
        rgb=np.ascontiguousarray(rgb[:, ::-1, ::-1]),
        jpeg=None,
        packets=None,
        calibration=cal,
        K=geom.K_rotate_180(c.K, W, H),
        T_base_cam=geom.rotate_image_180(c.T_base_cam),
        **_optional(c, "camera", lambda f, v: np.ascontiguousarray(np.asarray(v)[:, ::-1, ::-1]), images_only=True),
    )


def upright(ep: Episode, cameras=None) -> Episode:
    """Rotate the upside-down cameras (or exactly ``cameras``) by 180 degrees; recorded per camera."""
    cams = dict(ep.cameras)
    turned = []
    for n, c in ep.cameras.items():
        if (n in cameras) if cameras is not None else upside_down(c.T_base_cam):
            cams[n] = rotate_camera_180(c)
            turned.append(n)
    out = _replace(ep, cameras=cams, metadata=dict(ep.metadata))
    if turned:
        out.metadata["upright"] = turned
    return out
