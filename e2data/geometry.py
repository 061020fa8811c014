"""SE(3) geometry and source conventions (the seed paper's action spaces are in ``e2data.action_spaces``).

Conventions used everywhere in e2data:

* Poses are 4x4 homogeneous matrices ``T_a_b`` mapping coordinates in frame ``b`` to frame ``a``
  (``p_a = T_a_b @ p_b``); ``T_base_cam`` is camera -> base, translation in metres.
* Cameras use OpenCV axes: x right, y down, z forward (optical axis).
* Quaternions are handled only through scipy's ``Rotation``; helpers name their order explicitly
  (``wxyz`` or ``xyzw``). Euler angles name their scipy sequence (lowercase = extrinsic).
* rot6d is the first two **rows** of a rotation matrix, flattened ``r00 r01 r02 r10 r11 r12``
  (the convention of the paper's code, PyTorch3D's ``matrix_to_rotation_6d``).
* Targets are ``[t(3), rot6d(6)]`` (+ gripper in [-1, 1] = 10 numbers in the store).
* Pixels follow OpenCV: pixel centres at integer coordinates, so pixel (0, 0) covers [-0.5, 0.5)^2, an image
  of W x H pixels spans u in [-0.5, W-0.5), v in [-0.5, H-0.5) (``in_image``), and its centre is
  ((W-1)/2, (H-1)/2) (``K_from_fovy``, ``K_scale``, ``K_rotate_180``).
* A rigid transform (``is_rigid``, ``rigid_problem``) is finite, has an orthonormal rotation with det +1 and
  the bottom row [0, 0, 0, 1], all within ``RIGID_TOL``.

Every function broadcasts over leading axes.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# OpenGL / MuJoCo camera (x right, y up, looking along -z) -> OpenCV camera (x right, y down, z forward).
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


# --------------------------------------------------------------------------- basic SE(3)
def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build (...,4,4) from rotations (...,3,3) and translations (...,3) in metres."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (...,4,4), using R^T (no general matrix inverse)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply (...,4,4) to points (...,3)."""
    T = np.asarray(T, dtype=np.float64)
    return np.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def as_4x4(T: np.ndarray) -> np.ndarray:
    """Accept (...,3,4) or (...,4,4) and return (...,4,4)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] == (4, 4):
        return T
    if T.shape[-2:] == (3, 4):
        return make_pose(T[..., :3, :3], T[..., :3, 3])
    raise ValueError(f"expected (...,3,4) or (...,4,4) transforms, got shape {T.shape}")


def _rot_flat(R: np.ndarray):
    R = np.asarray(R, dtype=np.float64)
    return R.reshape(-1, 3, 3), R.shape[:-2]


# --------------------------------------------------------------------------- source conventions
def pose_from_pos_quat_wxyz(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Position (...,3) m + quaternion [w,x,y,z] (MuJoCo, SAPIEN/ManiSkill) -> (...,4,4)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    R = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_matrix()
    return make_pose(R.reshape(q.shape[:-1] + (3, 3)), pos)


def pose_from_pos_quat_xyzw(pos: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """Position (...,3) m + quaternion [x,y,z,w] (robosuite, ROS) -> (...,4,4)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    R = Rotation.from_quat(q.reshape(-1, 4)).as_matrix()
    return make_pose(R.reshape(q.shape[:-1] + (3, 3)), pos)


def pose_from_pos_euler(pos: np.ndarray, euler: np.ndarray, seq: str = "xyz") -> np.ndarray:
    """Position (...,3) m + Euler angles (...,3) rad in scipy sequence ``seq`` (lowercase = extrinsic).

    DROID's ``cartesian_position`` and camera extrinsics are ``seq='xyz'`` (extrinsic x-y-z).
    """
    e = np.asarray(euler, dtype=np.float64)
    R = Rotation.from_euler(seq, e.reshape(-1, 3)).as_matrix()
    return make_pose(R.reshape(e.shape[:-1] + (3, 3)), pos)


def pose_from_pos_rotvec(pos: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """Position (...,3) m + rotation vector (axis * angle, rad), e.g. ur_rtde ``getActualTCPPose``."""
    r = np.asarray(rotvec, dtype=np.float64)
    R = Rotation.from_rotvec(r.reshape(-1, 3)).as_matrix()
    return make_pose(R.reshape(r.shape[:-1] + (3, 3)), pos)


def pose_to_pos_quat_xyzw(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Rf, lead = _rot_flat(np.asarray(T)[..., :3, :3])
    return np.asarray(T)[..., :3, 3], Rotation.from_matrix(Rf).as_quat().reshape(lead + (4,))


def pose_to_pos_rotvec(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Rf, lead = _rot_flat(np.asarray(T)[..., :3, :3])
    return np.asarray(T)[..., :3, 3], Rotation.from_matrix(Rf).as_rotvec().reshape(lead + (3,))


def mujoco_cam_to_opencv(cam_xpos: np.ndarray, cam_xmat: np.ndarray) -> np.ndarray:
    """MuJoCo ``cam_xpos`` (...,3) and ``cam_xmat`` (...,9 row-major; columns = camera x,y,z in world,
    camera looking along -z) -> ``T_world_cam`` (...,4,4) in OpenCV axes."""
    R = np.asarray(cam_xmat, dtype=np.float64).reshape(np.shape(cam_xmat)[:-1] + (3, 3))
    return opengl_to_opencv(make_pose(R, cam_xpos))


def opengl_to_opencv(T_world_cam_gl: np.ndarray) -> np.ndarray:
    """Camera->world pose with OpenGL camera axes -> same camera with OpenCV axes (right-multiply diag(1,-1,-1))."""
    return as_4x4(T_world_cam_gl) @ GL_TO_CV


def opencv_to_opengl(T_world_cam_cv: np.ndarray) -> np.ndarray:
    return as_4x4(T_world_cam_cv) @ GL_TO_CV


def world_to_cam_to_cam_to_world(T_cam_world: np.ndarray) -> np.ndarray:
    """An extrinsic matrix (world -> camera, (...,3,4) or (...,4,4)) -> camera pose ``T_world_cam``."""
    return inv(as_4x4(T_cam_world))


def rotate_image_180(T_world_cam: np.ndarray) -> np.ndarray:
    """Pose of the camera whose image is the original rotated by 180 degrees (``img[::-1, ::-1]``):
    a rigid rotation of the camera about its optical axis. (A single flip is a mirror and has no pose.)"""
    return as_4x4(T_world_cam) @ np.diag([-1.0, -1.0, 1.0, 1.0])


UPSIDE_DOWN_Z = 0.5
UPRIGHT_NOTE = (
    "rotated 180 deg about the optical axis: image[::-1, ::-1], c' = (W-1-cx, H-1-cy), T_base_cam @ diag(-1,-1,1,1)"
)


def upside_down(T_base_cam: np.ndarray) -> bool:
    """True when a camera's image "down" axis (OpenCV +y) points up in the base frame: mean z over the
    poses (4,4) or (T,4,4) above ``UPSIDE_DOWN_Z``. Such a camera is turned upright by ``rotate_image_180``
    and ``K_rotate_180`` (recorded as ``UPRIGHT_NOTE``)."""
    R = np.asarray(T_base_cam)[..., :3, :3]
    return float(np.mean(R[..., 2, 1])) > UPSIDE_DOWN_Z


def K_rotate_180(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Intrinsics after rotating the image 180 degrees (pixel-centre convention: u' = W-1-u)."""
    K = np.array(K, dtype=np.float64, copy=True)
    K[..., 0, 2] = (width - 1) - K[..., 0, 2]
    K[..., 1, 2] = (height - 1) - K[..., 1, 2]
    return K


def K_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole K of an OpenGL/MuJoCo render from its vertical field of view in degrees:
    f = (H/2)/tan(fovy/2), square pixels, principal point at the image centre in OpenCV's pixel
    convention (pixel centres at integers): c = ((W-1)/2, (H-1)/2).

    robosuite's ``get_camera_intrinsic_matrix`` says W/2, which is the centre in GL window coordinates
    (pixel edges at integers) and 0.5 px off in OpenCV's; tests measure this on real MuJoCo renders."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def K_scale(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics of an image resized by (sx, sy), pixel-centre exact: c' = (c + 0.5) * s - 0.5."""
    K = np.array(K, dtype=np.float64, copy=True)
    K[..., 0, 0] *= sx
    K[..., 1, 1] *= sy
    K[..., 0, 1] *= sx
    K[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    K[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return K


def in_image(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """(...,) True where pixel coordinates (...,2) fall inside a ``width`` x ``height`` image: the one
    definition of "inside" in e2data. Pixel centres are integers (OpenCV), so the image covers
    u in [-0.5, W-0.5), v in [-0.5, H-0.5); NaN/inf coordinates are outside."""
    uv = np.asarray(uv, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(uv).all(axis=-1)
            & (uv[..., 0] >= -0.5)
            & (uv[..., 0] < width - 0.5)
            & (uv[..., 1] >= -0.5)
            & (uv[..., 1] < height - 0.5)
        )


def visible(K: np.ndarray, T_base_cam: np.ndarray, p_base: np.ndarray, width: int, height: int) -> np.ndarray:
    """(...,) True where base-frame points (...,3) are in front of the camera (z > 0) and ``in_image``."""
    uv, z = project(K, T_base_cam, p_base)
    return (z > 0) & in_image(uv, width, height)


def project(K: np.ndarray, T_base_cam: np.ndarray, p_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project base-frame points (...,3) into pixels (...,2); also returns depth z (metres, >0 in front)."""
    p_cam = transform_points(inv(T_base_cam), p_base)
    z = p_cam[..., 2]
    uvw = np.einsum("...ij,...j->...i", np.asarray(K, dtype=np.float64), p_cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[..., :2] / uvw[..., 2:3]
    return uv, z


# --------------------------------------------------------------------------- rot6d
def rot6d_from_matrix(R: np.ndarray) -> np.ndarray:
    """(...,3,3) -> (...,6): the first two rows, flattened."""
    R = np.asarray(R)
    return R[..., :2, :].reshape(R.shape[:-2] + (6,))


def matrix_from_rot6d(d6: np.ndarray) -> np.ndarray:
    """(...,6) -> (...,3,3) by Gram-Schmidt on the two rows; third row = b1 x b2 (rows stacked)."""
    d6 = np.asarray(d6, dtype=np.float64)
    a1, a2 = d6[..., :3], d6[..., 3:6]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2p = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2p / np.linalg.norm(a2p, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-2)


# --------------------------------------------------------------------------- gripper polarity
def gripper_to_target(openness: np.ndarray) -> np.ndarray:
    """Openness in [0 closed, 1 open] -> [-1, 1]."""
    return (np.asarray(openness) - 0.5) * 2.0


def gripper_from_target(g: np.ndarray) -> np.ndarray:
    return np.asarray(g) / 2.0 + 0.5


# --------------------------------------------------------------------------- checks
RIGID_TOL = 1e-4  # max |R R^T - I|, |det R - 1| and |bottom row - [0 0 0 1]|; float32 storage is ~1e-7
RIGID_EXPECTED = "a rigid 4x4 transform (finite, orthonormal rotation with det +1, bottom row 0 0 0 1)"


def is_rigid(T: np.ndarray, tol: float = RIGID_TOL) -> np.ndarray:
    """(...,) True where the (...,4,4) transform is rigid: finite, rotation orthonormal with det +1 and bottom
    row [0, 0, 0, 1], each within ``tol``. Mirrors (det -1), scales, shears and projective rows fail.
    The one rigidity check of e2data (conversion input checks and ``validate`` use it)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"expected (...,4,4) transforms, got shape {T.shape}")
    finite = np.isfinite(T).all(axis=(-1, -2))
    T = np.where(finite[..., None, None], T, np.eye(4))  # keep NaN out of det/err; finite decides
    err, det = rotation_errors(T[..., :3, :3])
    bottom = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    return finite & (err <= tol) & (np.abs(det - 1.0) <= tol) & (bottom <= tol)


def rigid_problem(T: np.ndarray, tol: float = RIGID_TOL) -> str | None:
    """None when every (...,4,4) transform is rigid (``is_rigid``), else what is wrong with the first one that
    is not, for an error line: "not finite", "bottom row [...], expected [0 0 0 1]", "rotation det -1 (a
    mirror)" or "rotation not orthonormal (max |R R^T - I| = ...)", prefixed with its index when T is a stack."""
    T = np.asarray(T, dtype=np.float64)
    ok = is_rigid(T, tol)
    if ok.all():
        return None
    idx = np.unravel_index(int(np.flatnonzero(~ok.ravel())[0]), ok.shape) if ok.ndim else ()
    M = T[idx]
    where = f"at index {idx[0] if len(idx) == 1 else idx}: " if idx else ""
    if not np.isfinite(M).all():
        return where + "not finite"
    if np.abs(M[3] - [0.0, 0.0, 0.0, 1.0]).max() > tol:
        return where + f"bottom row {np.array2string(M[3], precision=4)}, expected [0 0 0 1]"
    err, det = rotation_errors(M[:3, :3])
    if det < 0:
        return where + f"rotation det {float(det):.3g} (a mirror)"
    return where + f"rotation not orthonormal (max |R R^T - I| = {float(err):.2g}, det {float(det):.4g})"


def rotation_errors(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-rotation orthonormality error max|R R^T - I| and determinant."""
    R = np.asarray(R, dtype=np.float64)
    err = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(axis=(-1, -2))
    return err, np.linalg.det(R)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle in radians between rotations (...,3,3)."""
    Rf, lead = _rot_flat(np.swapaxes(R_a, -1, -2) @ R_b)
    return Rotation.from_matrix(Rf).magnitude().reshape(lead)


PINHOLE_EXPECTED = "a pinhole K [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (finite, fx, fy > 0, no skew)"


def is_pinhole(K: np.ndarray, width: int | None = None, height: int | None = None) -> np.ndarray:
    """(...,) True where the (...,3,3) K is a pinhole without skew: finite, fx, fy > 0, ``K[0,1] = K[1,0] = 0``,
    bottom row [0, 0, 1] and, given the image size, its principal point inside the image (``in_image``). The
    one intrinsics check of e2data (conversion input checks and ``validate`` use it)."""
    K = np.asarray(K, dtype=np.float64)
    finite = np.isfinite(K).all(axis=(-1, -2))
    K = np.where(finite[..., None, None], K, np.eye(3))
    fx, fy = K[..., 0, 0], K[..., 1, 1]
    ok = (
        finite
        & (fx > 0)
        & (fy > 0)
        & (np.abs(K[..., 2, :] - np.array([0.0, 0.0, 1.0])).max(axis=-1) <= 1e-9)
        & (np.abs(K[..., 0, 1]) <= 1e-9 * np.abs(fx))
        & (np.abs(K[..., 1, 0]) <= 1e-9 * np.abs(fy))
    )
    if width is not None and height is not None:
        ok &= in_image(K[..., :2, 2], width, height)
    return ok


def pinhole_problem(K: np.ndarray, width: int | None = None, height: int | None = None) -> str | None:
    """None when every (...,3,3) K passes ``is_pinhole``, else what is wrong with the first that does not,
    prefixed with its index when K is a stack."""
    K = np.asarray(K, dtype=np.float64)
    ok = is_pinhole(K, width, height)
    if ok.all():
        return None
    idx = np.unravel_index(int(np.flatnonzero(~ok.ravel())[0]), ok.shape) if ok.ndim else ()
    M = K[idx]
    where = f"at index {idx[0] if len(idx) == 1 else idx}: " if idx else ""
    if not np.isfinite(M).all():
        return where + "not finite"
    if not (M[0, 0] > 0 and M[1, 1] > 0):
        return where + f"focal lengths fx {M[0, 0]:.6g}, fy {M[1, 1]:.6g} (expected > 0)"
    if np.abs(M[2] - [0.0, 0.0, 1.0]).max() > 1e-9:
        return where + f"bottom row {np.array2string(M[2], precision=4)}, expected [0 0 1]"
    if not (is_pinhole(M[None])[0]):
        return where + f"skew K[0,1] = {M[0, 1]:.6g}, K[1,0] = {M[1, 0]:.6g} (expected 0)"
    return where + f"principal point ({M[0, 2]:.6g}, {M[1, 2]:.6g}) outside the {width}x{height} image"
