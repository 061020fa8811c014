"""The model's view of one step, built the same way for training samples and closed-loop evaluation.

``build_observation`` takes base-frame quantities (frames at the stored resolution, K, T_base_cam in OpenCV
axes, T_base_ee, openness) and returns only relative ones (camera-to-reference poses, the end-effector in
the reference camera) plus the resized, padded images and their K; see ``dataset`` for the keys and units.
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from .. import geometry


def fit_image(rgb: np.ndarray | None, K: np.ndarray, size: int, src_hw: tuple[int, int] | None = None):
    """Resize (H,W,3) uint8 RGB to fit ``size`` x ``size`` keeping the aspect ratio, centre-pad with zeros.

    Returns ``(image (S,S,3) uint8, mask (S,S) bool, K' (3,3))``; K' maps camera points to pixels of the
    padded image (pixel-centre convention, ``geometry.K_scale`` then the pad offset). ``rgb=None`` with
    ``src_hw`` gives only the mask and K' (used for padded cameras).
    """
    H, W = rgb.shape[:2] if rgb is not None else src_hw
    s = min(size / W, size / H)
    nw, nh = max(1, int(round(W * s))), max(1, int(round(H * s)))
    K2 = geometry.K_scale(K, nw / W, nh / H)
    ox, oy = (size - nw) // 2, (size - nh) // 2
    K2[0, 2] += ox
    K2[1, 2] += oy
    mask = np.zeros((size, size), dtype=bool)
    mask[oy:oy + nh, ox:ox + nw] = True
    out = np.zeros((size, size, 3), dtype=np.uint8)
    if rgb is not None:
        if (nw, nh) == (W, H):
            small = rgb
        else:
            interp = cv2.INTER_AREA if nw < W else cv2.INTER_LINEAR
            small = cv2.resize(rgb, (nw, nh), interpolation=interp)
        out[oy:oy + nh, ox:ox + nw] = small
    return out, mask, K2


def build_observation(frames: Sequence[np.ndarray], K: Sequence[np.ndarray], T_base_cam: Sequence[np.ndarray],
                      T_base_ee: np.ndarray, gripper: float, size: int, max_cameras: int) -> dict:
    """The model's view of one step, from base-frame quantities. Camera 0 is the reference camera.

    ``frames`` (H,W,3) uint8 RGB at the stored resolution, ``K`` (3,3) for those frames, ``T_base_cam``
    (4,4) OpenCV axes, ``T_base_ee`` (4,4), ``gripper`` openness 0..1. Shared by the loader and the
    closed-loop evaluator so that both preprocess identically.
    """
    n = len(frames)
    if not 1 <= n <= max_cameras:
        raise ValueError(f"expected 1..{max_cameras} cameras, got {n}")
    N, S = max_cameras, size
    images = np.zeros((N, 3, S, S), dtype=np.uint8)
    image_mask = np.zeros((N, S, S), dtype=bool)
    Ks = np.zeros((N, 3, 3), dtype=np.float32)
    T_ref_cam = np.zeros((N, 4, 4), dtype=np.float32)
    T_base_ref = np.asarray(T_base_cam[0], dtype=np.float64)
    T_ref_base = geometry.inv(T_base_ref)
    for i in range(N):
        j = min(i, n - 1)
        if i < n:
            img, m, K2 = fit_image(frames[i], K[i], S)
            images[i] = img.transpose(2, 0, 1)
            image_mask[i] = m
        else:  # padded camera: no pixels, geometry of the last real camera
            _, _, K2 = fit_image(None, K[j], S, src_hw=frames[j].shape[:2])
        Ks[i] = K2
        T_ref_cam[i] = T_ref_base @ np.asarray(T_base_cam[j], dtype=np.float64)
    camera_mask = np.arange(N) < n
    return {"images": images, "image_mask": image_mask, "camera_mask": camera_mask, "K": Ks, "T_ref_cam": T_ref_cam,
            "T_ref_ee": (T_ref_base @ np.asarray(T_base_ee, dtype=np.float64)).astype(np.float32),
            "gripper": np.float32(geometry.gripper_to_target(float(gripper))),
            "T_base_ref": T_base_ref, "ee_pose": np.asarray(T_base_ee, dtype=np.float64)}
