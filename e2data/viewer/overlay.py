"""Where the end-effector and its future targets land in each camera, and the cv2 drawing of one step.

Pixel convention: OpenCV's, as everywhere in e2data (pixel centres at integer coordinates, the image spans
[-0.5, W-0.5] x [-0.5, H-0.5]). rerun puts pixel centres at +0.5; ``recording`` shifts once when logging.

The future positions are **decoded from the stored targets** with the paper's decoder D_r
(``targets.decode(y, T_base_cam(t), T_base_ee(t))``), not read from the future poses, so the picture shows
what a policy is trained on: a target computed with a wrong camera rotation, a stale target array or a wrong
stride lands visibly away from where the gripper goes. The current end-effector is the measured pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .. import geometry, targets
from ..errors import E2DataError

EE_COLOR = (255, 0, 255)  # RGB; unique to the end-effector marker (drawn without anti-aliasing)
PATH_COLOR = (255, 220, 0)
OFF_COLOR = (255, 40, 40)
OPEN_COLOR = np.array([60, 220, 60])
CLOSED_COLOR = np.array([255, 140, 0])
TEXT_COLOR = (235, 235, 235)
BG_COLOR = (32, 32, 32)
SNAPSHOT_MIN_HEIGHT = 256  # images smaller than this are enlarged by an integer factor
HEADER = 44  # px of episode text above the tiles
CAPTION = 20  # px of camera text above each image
GAP = 8  # px around tiles


@dataclass
class CameraOverlay:
    """Projections for one camera at the selected ``steps`` (n,). Pixels (OpenCV convention), depth z in metres.

    ``tgt_*`` are (n,H,...) for the H future targets; ``tgt_valid`` is the camera's targets_mask (False where
    the horizon ran past the end of the episode and the target was clamped, everywhere while it is
    uncalibrated); ``tgt_open`` is the target gripper openness (0 closed .. 1 open); ``tgt_pos`` the decoded
    positions in the base frame (metres).
    """

    name: str
    width: int
    height: int
    steps: np.ndarray
    ee_uv: np.ndarray
    ee_z: np.ndarray
    ee_cam: np.ndarray
    tgt_pos: np.ndarray
    tgt_uv: np.ndarray
    tgt_z: np.ndarray
    tgt_cam: np.ndarray
    tgt_valid: np.ndarray
    tgt_open: np.ndarray

    @property
    def ee_inside(self) -> np.ndarray:
        return inside(self.ee_uv, self.ee_z, self.width, self.height)

    @property
    def tgt_inside(self) -> np.ndarray:
        return inside(self.tgt_uv, self.tgt_z, self.width, self.height)

    def ee_edge(self) -> np.ndarray:
        """(n,2) where to put the off-image marker of the end-effector (on the image border)."""
        return edge_point(self.ee_cam, self.ee_uv, self.width, self.height)

    def tgt_edge(self) -> np.ndarray:
        return edge_point(self.tgt_cam, self.tgt_uv, self.width, self.height)


def inside(uv: np.ndarray, z: np.ndarray, width: int, height: int) -> np.ndarray:
    """In front of the camera (z > 0) and within the image (``geometry.in_image``, pixel-centre convention)."""
    with np.errstate(invalid="ignore"):
        return (z > 0) & geometry.in_image(uv, width, height)


def edge_point(p_cam: np.ndarray, uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Marker position on the image border for points outside the image or behind the camera.

    In front (z > 0): where the segment from the image centre to the projection leaves the image. Behind:
    the same along the direction of the point's camera x, y (its projection would be mirrored).
    Points inside are returned unchanged.
    """
    c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    z = p_cam[..., 2]
    half = np.array([max(c[0], 0.5), max(c[1], 0.5)])
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where((z > 0)[..., None], uv - c, p_cam[..., :2])
        d = np.where(np.isfinite(d), d, 0.0)
        scale = np.max(np.abs(d) / half, axis=-1)
        d = np.where((scale > 1e-12)[..., None], d, np.array([0.0, half[1]]))  # straight behind: bottom edge
        scale = np.max(np.abs(d) / half, axis=-1)
        out = c + d / scale[..., None]
    keep = inside(uv, z, width, height)
    return np.where(keep[..., None], uv, out)


def camera_overlay(ep, cam, steps=None) -> CameraOverlay:
    """Project the measured end-effector and the D_r-decoded stored targets of ``cam`` at ``steps``."""
    T = len(ep)
    steps = np.arange(T) if steps is None else np.asarray(steps, dtype=np.int64)
    K, cam_pose, ee = cam.K[steps], cam.pose[steps], ep.ee_pose[steps]
    future, openness = targets.decode(cam.targets[steps], cam_pose, ee)  # (n,H,4,4) T_base_ee*, (n,H)
    tgt_pos = future[..., :3, 3]
    cam_from_base = geometry.inv(cam_pose)
    ee_cam = geometry.transform_points(cam_from_base, ee[:, :3, 3])
    tgt_cam = geometry.transform_points(cam_from_base[:, None], tgt_pos)
    ee_uv, ee_z = geometry.project(K, cam_pose, ee[:, :3, 3])
    tgt_uv, tgt_z = geometry.project(K[:, None], cam_pose[:, None], tgt_pos)
    return CameraOverlay(
        cam.name,
        int(cam.width),
        int(cam.height),
        steps,
        ee_uv,
        ee_z,
        ee_cam,
        tgt_pos,
        tgt_uv,
        tgt_z,
        tgt_cam,
        np.asarray(cam.targets_mask[steps], dtype=bool),
        openness,
    )


def openness_colors(openness: np.ndarray) -> np.ndarray:
    """(...,) openness 0 closed .. 1 open -> (...,3) uint8 RGB from orange (closed) to green (open)."""
    o = np.clip(np.asarray(openness, dtype=np.float64), 0, 1)[..., None]
    return (CLOSED_COLOR * (1 - o) + OPEN_COLOR * o).round().astype(np.uint8)


# --------------------------------------------------------------------------- cv2 snapshot
def snapshot_scale(height: int) -> int:
    """Integer enlargement of a camera image in the snapshot (small simulator renders are hard to read)."""
    return max(1, SNAPSHOT_MIN_HEIGHT // int(height))


def to_canvas(uv: np.ndarray, scale: int) -> np.ndarray:
    """OpenCV pixel coordinates of the stored image -> pixel coordinates of the image enlarged ``scale`` times."""
    return (np.asarray(uv, dtype=np.float64) + 0.5) * scale - 0.5


def _pt(uv, shift=4):
    f = 1 << shift
    return (int(round(uv[0] * f)), int(round(uv[1] * f)))


def draw_camera(rgb: np.ndarray, ov: CameraOverlay, i: int, scale: int) -> np.ndarray:
    """Draw row ``i`` of ``ov`` on the (H,W,3) RGB frame enlarged by ``scale``; returns the new image.

    Future targets: a yellow path through the in-image targets, a dot per target coloured by the target
    gripper openness (filled = closing, hollow = open). End-effector: a magenta cross in a ring, exactly
    at its projection. Red triangles on the border point at projections outside the image or behind
    the camera, with a count.
    """
    img = (
        cv2.resize(rgb, (rgb.shape[1] * scale, rgb.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
        if scale > 1
        else rgb.copy()
    )
    img = np.ascontiguousarray(img)
    valid = ov.tgt_valid[i]
    ins = ov.tgt_inside[i] & valid
    uv = to_canvas(ov.tgt_uv[i], scale)
    r = max(2, scale)
    path = [to_canvas(ov.ee_uv[i], scale)] if ov.ee_inside[i] else []
    path += [uv[k] for k in np.flatnonzero(ins)]
    if len(path) > 1:
        pts = np.array([_pt(p) for p in path], dtype=np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, PATH_COLOR, 1, cv2.LINE_AA, shift=4)
    cols = openness_colors(ov.tgt_open[i])
    for k in np.flatnonzero(ins):
        c = tuple(int(x) for x in cols[k])
        cv2.circle(img, _pt(uv[k]), r << 4, c, -1 if ov.tgt_open[i][k] < 0.5 else 1, cv2.LINE_AA, shift=4)
    # off-image markers
    off_t = valid & ~ov.tgt_inside[i]
    edges = to_canvas(ov.tgt_edge()[i], scale)
    for k in np.flatnonzero(off_t):
        _triangle(img, edges[k], r + 1)
    notes = []
    if off_t.any():
        behind = int((off_t & (ov.tgt_z[i] <= 0)).sum())
        notes.append(
            f"{int(off_t.sum())}/{int(valid.sum())} targets off-image" + (f" ({behind} behind)" if behind else "")
        )
    if ov.ee_inside[i]:
        c = to_canvas(ov.ee_uv[i], scale)
        arm = max(4, 2 * scale)
        cv2.line(img, _pt(c - [arm, 0]), _pt(c + [arm, 0]), EE_COLOR, 1, cv2.LINE_8, shift=4)
        cv2.line(img, _pt(c - [0, arm]), _pt(c + [0, arm]), EE_COLOR, 1, cv2.LINE_8, shift=4)
        cv2.circle(img, _pt(c), int(arm * 1.5) << 4, EE_COLOR, 1, cv2.LINE_8, shift=4)
    else:
        e = to_canvas(ov.ee_edge()[i], scale)
        _triangle(img, e, r + 3)
        notes.insert(0, "EE behind camera" if ov.ee_z[i] <= 0 else "EE off-image")
    for j, text in enumerate(notes):
        _text(img, text, (4, img.shape[0] - 6 - 15 * j), OFF_COLOR, size=0.38, box=True)
    return img


def _triangle(img, p, r):
    h, w = img.shape[:2]
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    d = np.asarray(p, dtype=np.float64) - c
    n = np.linalg.norm(d)
    d = d / n if n > 1e-9 else np.array([0.0, -1.0])
    p = np.clip(p, r, [w - 1 - r, h - 1 - r])
    tip = p + d * r
    side = np.array([-d[1], d[0]]) * r * 0.8
    pts = np.array([_pt(tip), _pt(p - d * r * 0.6 + side), _pt(p - d * r * 0.6 - side)], dtype=np.int32)
    cv2.fillPoly(img, [pts], OFF_COLOR, cv2.LINE_AA, shift=4)


def _text(img, text, org, color=TEXT_COLOR, size=0.42, box=False):
    x, y = int(org[0]), int(org[1])
    if box:  # a dark box behind text drawn on an image
        (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, size, 1)
        cv2.rectangle(img, (x - 2, y - h - 2), (x + w + 2, y + base), (0, 0, 0), -1)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, size, color, 1, cv2.LINE_AA)


@dataclass
class Tile:
    """Where a camera's image sits in the snapshot: top-left corner (x0, y0) and its enlargement."""

    camera: str
    x0: int
    y0: int
    scale: int
    width: int
    height: int

    def canvas_xy(self, uv: np.ndarray) -> np.ndarray:
        """Stored-image pixel coordinates (OpenCV convention) -> snapshot pixel coordinates."""
        return to_canvas(uv, self.scale) + np.array([self.x0, self.y0])


def snapshot_layout(ep, cameras) -> tuple[list[Tile], tuple[int, int]]:
    """Tiles left to right in ``cameras`` order below a header; returns the tiles and (height, width)."""
    tiles, x = [], GAP
    top = HEADER + CAPTION
    bottom = top
    for name in cameras:
        cam = ep.cameras[name]
        s = snapshot_scale(cam.height)
        tiles.append(Tile(name, x, top, s, cam.width * s, cam.height * s))
        x += cam.width * s + GAP
        bottom = max(bottom, top + cam.height * s)
    return tiles, (bottom + GAP, max(x, 480))


def snapshot(ep, t: int, cameras=None) -> tuple[np.ndarray, list[Tile]]:
    """(H,W,3) RGB image of step ``t``: every camera's frame with the projections drawn, side by side."""
    cameras = list(ep.cameras) if cameras is None else list(cameras)
    T = len(ep)
    if not 0 <= t < T:
        raise E2DataError(f"episode {ep.index}: --frame {t}: expected a step in 0..{T - 1}")
    tiles, (H, W) = snapshot_layout(ep, cameras)
    canvas = np.empty((H, W, 3), dtype=np.uint8)
    canvas[:] = BG_COLOR
    lang = ep.language[0] if ep.language else ""
    succ = {True: "success", False: "failure", None: "success unknown"}[ep.success]
    _text(
        canvas,
        f"episode {ep.index}  {ep.source}:{ep.source_id}  step {t}/{T - 1}  t={float(ep.timestamps[t]):.3f}s  {succ}",
        (GAP, 17),
        size=0.45,
    )
    _text(canvas, f'"{lang}"', (GAP, 36), size=0.45)
    for tile in tiles:
        cam = ep.cameras[tile.camera]
        ov = camera_overlay(ep, cam, [t])
        img = draw_camera(cam.frame(t), ov, 0, tile.scale)
        canvas[tile.y0 : tile.y0 + img.shape[0], tile.x0 : tile.x0 + img.shape[1]] = img
        tags = [tile.camera] + (["wrist"] if cam.wrist else []) + ([] if cam.calibrated else ["UNCALIBRATED"])
        _text(canvas, " ".join(tags), (tile.x0, tile.y0 - 6), TEXT_COLOR if cam.calibrated else OFF_COLOR)
    return canvas, tiles


def save_snapshot(path, ep, t: int, cameras=None) -> list[Tile]:
    img, tiles = snapshot(ep, t, cameras)
    if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise E2DataError(f"--snapshot {path}: cannot write a PNG there")
    return tiles
