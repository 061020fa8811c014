"""The seed paper's action spaces: what a policy predicts for a future end-effector pose, and its decoder.

Every encoder maps the reference camera ``T_base_cam``, the current end effector ``T_base_ee`` and a future one
``T_base_ee_future`` (all (...,4,4), base frame, metres, OpenCV camera axes) to 9 numbers ``[t(3), rot6d(6)]``
(rot6d: the first two rows, ``geometry.rot6d_from_matrix``); its decoder maps them back to ``T_base_ee*``.

* ``ours``: the camera-relative target y_r of equation "D design stable" (the stored targets);
* ``full``: the fully equivariant target of equation "D design";
* ``be``, ``ee``, ``ce``: the paper's baselines (absolute pose in the base, relative to the current end
  effector, in the camera frame).

``ACTION_SPACES`` maps each name to its ``ActionSpace``; ``e2data.targets`` adds the horizon and the gripper.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from .geometry import inv, make_pose, matrix_from_rot6d, rot6d_from_matrix


def encode(T_base_cam: np.ndarray, T_base_ee: np.ndarray, T_base_ee_future: np.ndarray) -> np.ndarray:
    """Camera-relative target y_r of the paper's equation "D design stable" -> (...,9) = [t(3), rot6d(6)].

    rotation    = R_{c<-e*} R_{e<-c}  = R_cb R*_be R_be^T R_bc   (world delta rotation in camera axes)
    translation = R_{c<-e} t_{e<-e*}  = R_cb (p*_b - p_b)          (ee displacement in camera axes, metres)
    Only the camera *rotation* enters; camera translation errors cannot corrupt the target.

    Cost (the writer computes every camera's targets in one call): the world delta R*_be R_be^T does not depend on
    the camera, so with cameras on a leading axis (C,T,1,4,4) against (T,1,4,4) / (T,H,4,4) it is
    multiplied once for all of them; the small per-step factors are made contiguous first (numpy's matmul
    takes a slow loop on transposed views), and the translation is a matmul, not an einsum.
    """
    R_bc = np.ascontiguousarray(np.asarray(T_base_cam, dtype=np.float64)[..., :3, :3])
    R_cb = np.ascontiguousarray(np.swapaxes(R_bc, -1, -2))
    Rb_t = np.ascontiguousarray(np.swapaxes(np.asarray(T_base_ee, dtype=np.float64)[..., :3, :3], -1, -2))
    future = np.asarray(T_base_ee_future, dtype=np.float64)
    dp = future[..., :3, 3] - np.asarray(T_base_ee, dtype=np.float64)[..., :3, 3]
    R_rel = R_cb @ (future[..., :3, :3] @ Rb_t) @ R_bc
    t = (R_cb @ dp[..., None])[..., 0]
    return np.concatenate([t, rot6d_from_matrix(R_rel)], axis=-1)


def encode_steps(T_base_cam: np.ndarray, T_base_ee: np.ndarray, T_base_ee_future: np.ndarray) -> np.ndarray:
    """``encode`` of every step against each of its H future steps: ``T_base_cam`` (...,n,4,4) the camera at each
    step (leading axes: cameras), ``T_base_ee`` (n,4,4) the end effector at each step, ``T_base_ee_future``
    (n,H,4,4) its H future poses -> (...,n,H,9); equal (to rounding) to
    ``encode(T_base_cam[..., None, :, :], T_base_ee[:, None], T_base_ee_future)``.

    Cost: the rotation's two stored rows
    R_cb[:2] D R_bc, with D = R*_be R_be^T the camera-independent world delta, are linear in D: with
    K[(i,l),(j,k)] = R_cb[i,j] R_bc[k,l] (6x9, one per camera and step) they are K vec(D), so a step's H deltas
    take one (6x9)@(9xH) product instead of 2H 3x3 products.
    """
    R_bc = np.asarray(T_base_cam, dtype=np.float64)[..., :3, :3]
    R_cb = np.swapaxes(R_bc, -1, -2)
    ee, future = np.asarray(T_base_ee, dtype=np.float64), np.asarray(T_base_ee_future, dtype=np.float64)
    n, H = future.shape[:2]
    D = future[..., :3, :3] @ np.ascontiguousarray(np.swapaxes(ee[:, None, :3, :3], -1, -2))  # (n,H,3,3)
    K = np.einsum("...ij,...kl->...iljk", R_cb[..., :2, :], R_bc).reshape(R_bc.shape[:-2] + (6, 9))
    rows = K @ np.ascontiguousarray(D.reshape(n, H, 9).transpose(0, 2, 1))  # (...,n,6,H)
    t = R_cb @ np.ascontiguousarray(np.swapaxes(future[..., :3, 3] - ee[:, None, :3, 3], -1, -2))  # (...,n,3,H)
    return np.swapaxes(np.concatenate([t, rows], axis=-2), -1, -2)


def decode(T_base_cam: np.ndarray, T_base_ee: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The decoder D_r: (...,9) camera-relative target -> future end-effector pose ``T_base_ee*`` (...,4,4).

    R* = R_bc R(y) R_bc^T R_be,  p* = R_bc t(y) + p_be.
    """
    y = np.asarray(y, dtype=np.float64)
    R_bc = np.asarray(T_base_cam, dtype=np.float64)[..., :3, :3]
    Rb = np.asarray(T_base_ee, dtype=np.float64)[..., :3, :3]
    R = R_bc @ matrix_from_rot6d(y[..., 3:9]) @ np.swapaxes(R_bc, -1, -2) @ Rb
    p = np.einsum("...ij,...j->...i", R_bc, y[..., :3]) + np.asarray(T_base_ee)[..., :3, 3]
    return make_pose(R, p)


def _pack(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[..., :3, 3], rot6d_from_matrix(T[..., :3, :3])], axis=-1)


def _unpack(y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=np.float64)
    return make_pose(matrix_from_rot6d(y[..., 3:9]), y[..., :3])


def encode_full(T_base_cam, T_base_ee, T_base_ee_future) -> np.ndarray:
    """Fully equivariant target of equation "D design": y = T_c<-e* T_e<-c = T_bc^-1 T_be* T_be^-1 T_bc."""
    T_bc = np.asarray(T_base_cam, dtype=np.float64)
    return _pack(inv(T_bc) @ T_base_ee_future @ inv(T_base_ee) @ T_bc)


def decode_full(T_base_cam, T_base_ee, y) -> np.ndarray:
    """D(m, y) = T_bc y T_bc^-1 T_be."""
    T_bc = np.asarray(T_base_cam, dtype=np.float64)
    return T_bc @ _unpack(y) @ inv(T_bc) @ T_base_ee


def encode_be(T_base_cam, T_base_ee, T_base_ee_future) -> np.ndarray:
    """BE baseline: the absolute future pose in the base frame."""
    return _pack(
        np.broadcast_to(T_base_ee_future, np.broadcast_shapes(np.shape(T_base_ee), np.shape(T_base_ee_future)))
    )


def decode_be(T_base_cam, T_base_ee, y) -> np.ndarray:
    return _unpack(y)


def encode_ee(T_base_cam, T_base_ee, T_base_ee_future) -> np.ndarray:
    """EE baseline: the future pose relative to the current end-effector frame, T_e<-e*."""
    return _pack(inv(T_base_ee) @ T_base_ee_future)


def decode_ee(T_base_cam, T_base_ee, y) -> np.ndarray:
    return np.asarray(T_base_ee, dtype=np.float64) @ _unpack(y)


def encode_ce(T_base_cam, T_base_ee, T_base_ee_future) -> np.ndarray:
    """CE baseline: the future pose in the camera frame, T_c<-e*."""
    return _pack(inv(T_base_cam) @ T_base_ee_future)


def decode_ce(T_base_cam, T_base_ee, y) -> np.ndarray:
    return np.asarray(T_base_cam, dtype=np.float64) @ _unpack(y)


class ActionSpace(NamedTuple):
    """One action space's encoder, decoder and per-step encoder (all poses (...,4,4), metres).

    ``encode(T_base_cam, T_base_ee, T_base_ee_future)`` (broadcast) -> (...,9); ``decode(T_base_cam,
    T_base_ee, y)`` -> (...,4,4) ``T_base_ee*``; ``encode_steps(T_base_cam (...,n,4,4), T_base_ee (n,4,4),
    T_base_ee_future (n,H,4,4))`` -> (...,n,H,9), every step against its H future steps: equal to ``encode``
    broadcast over H (tests/test_targets.py), and for 'ours' the faster ``encode_steps`` above.
    """

    encode: Callable
    decode: Callable
    encode_steps: Callable


def _broadcast_over_horizon(encode: Callable) -> Callable:
    """The per-step form of ``encode``: each step's camera and end effector against its H future poses."""

    def encode_each_step(T_base_cam, T_base_ee, T_base_ee_future):
        return encode(np.asarray(T_base_cam)[..., None, :, :], np.asarray(T_base_ee)[:, None], T_base_ee_future)

    return encode_each_step


ACTION_SPACES = {
    "ours": ActionSpace(encode, decode, encode_steps),
    "full": ActionSpace(encode_full, decode_full, _broadcast_over_horizon(encode_full)),
    "be": ActionSpace(encode_be, decode_be, _broadcast_over_horizon(encode_be)),
    "ee": ActionSpace(encode_ee, decode_ee, _broadcast_over_horizon(encode_ee)),
    "ce": ActionSpace(encode_ce, decode_ce, _broadcast_over_horizon(encode_ce)),
}
