"""Synthetic episodes for store-level tests (the store does not care where data came from)."""

import numpy as np
from scipy.spatial.transform import Rotation

from e2data import geometry
from e2data.episode import Camera, Episode


def synthetic_episode(T=12, seed=0, cams=("front", "wrist"), size=(32, 24), source_id=None, **kw) -> Episode:
    rng = np.random.default_rng(seed)
    W, H = size
    t = np.linspace(0, 1, T)
    pos = np.stack([0.5 + 0.1 * t, 0.1 * np.sin(3 * t), 0.3 - 0.1 * t], axis=1)
    rot = Rotation.from_rotvec(np.stack([np.pi + 0 * t, 0.2 * t, 0.1 * t], axis=1)).as_matrix()
    ee = geometry.make_pose(rot, pos)
    K = geometry.K_from_fovy(60, W, H)
    cameras = {}
    for name in cams:
        if name == "wrist":
            T_ee_cam = geometry.make_pose(np.eye(3), [0, 0.05, -0.05])
            pose = ee @ T_ee_cam
        else:  # looking at the workspace from 1.5 m in front, OpenCV axes
            z = np.array([-1.0, 0, -0.3])
            z /= np.linalg.norm(z)
            x = np.cross(z, [0, 0, 1.0])
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            pose = geometry.make_pose(np.stack([x, y, z], axis=1), [2.0, 0, 0.75])
        yy, xx = np.mgrid[0:H, 0:W]
        base = np.stack([xx * 255 / W, yy * 255 / H, (xx + yy) * 127 / (W + H)], axis=-1)
        rgb = np.clip(base[None] + rng.integers(0, 40, size=(T, 1, 1, 3)), 0, 255).astype(np.uint8)
        cameras[name] = Camera(K=K, T_base_cam=pose, rgb=rgb, wrist=name == "wrist", calibration={"pose": "synthetic"})
    return Episode(
        source="synthetic",
        source_id=source_id or f"ep{seed}",
        ee_pose=ee,
        gripper=np.linspace(1, 0, T),
        gripper_cmd=np.linspace(1, 0, T) ** 2,
        timestamps=np.arange(T) * 0.1,
        cameras=cameras,
        language=["do the thing", ""],
        task="thing",
        robot="synthetic-arm",
        success=True,
        joints=rng.normal(size=(T, 7)),
        **kw,
    )


def bar_frames(T: int, size=(96, 72), phase: int = 0) -> np.ndarray:
    """(T,H,W,3) uint8 frames that show their own index: a smooth background, a vertical bar moving 3 px per
    step (from x = 8 + phase) and the bits of t as 8x8 blocks along the top edge (``frame_number`` reads them)."""
    W, H = size
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.stack([xx * 200 / W + 20, yy * 200 / H + 20, np.full_like(xx, 90.0)], axis=-1)
    out = np.empty((T, H, W, 3), np.uint8)
    for t in range(T):
        f = base.copy()
        x = 8 + (3 * t + phase) % (W - 12)
        f[12:, x : x + 4] = 250
        for b in range(W // 8 - 1):
            f[:8, 8 * b : 8 * b + 8] = 250 if (t >> b) & 1 else 10
        out[t] = f
    return out


def frame_number(rgb: np.ndarray) -> int:
    """The index a ``bar_frames`` frame shows (its top blocks' bits, read at their centres)."""
    W = rgb.shape[1]
    return sum(1 << b for b in range(W // 8 - 1) if rgb[2:6, 8 * b + 2 : 8 * b + 6].mean() > 128)


def bar_episode(T=21, seed=0, size=(96, 72), source_id=None) -> Episode:
    """``synthetic_episode`` whose cameras show ``bar_frames`` (each camera its own phase)."""
    ep = synthetic_episode(T=T, seed=seed, size=size, source_id=source_id)
    for i, cam in enumerate(ep.cameras.values()):
        cam.rgb = bar_frames(T, size, phase=7 * i + seed)
    return ep
