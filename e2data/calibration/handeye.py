"""The scale-aware robot-world/hand-eye solve ``T_base_ee(i) X = Y S_s(T_world_cam(i))``.

Unknowns: ``X = T_ee_cam`` (the wrist mount, metres), ``Y = T_base_world`` (SfM world -> base) and the metric
scale ``s`` (metres per SfM unit); ``S_s`` scales a transform's translation. Inputs: the end-effector poses
``T_base_ee`` (N,4,4) from the robot and the SfM poses ``T_cam_world`` (N,4,4, world -> camera) of the same
steps. Steps (Andreff, Horaud & Espiau, IJRR 2001, the structure-from-motion formulation):

1. ``R_X`` from ``cv2.calibrateHandEye`` with a separable method (Park; rotation is solved without the
   translations, so the unknown scale cannot bias it), projected to SO(3);
2. ``R_Y`` as the chordal mean of ``R_ee,i R_X R_wc,i``;
3. a robust (soft-L1) refinement of ``R_X, R_Y`` on the rotation equations ``R_ee,i R_X = R_Y R_wc,i`` of all
   frames alone (absolute, not Park's relative motions);
4. one linear least-squares for ``[t_X, s, t_Y]`` from ``R_ee,i t_X + p_ee,i = s R_Y c_i + t_Y`` with the
   rotations fixed, then a robust (soft-L1) refinement of those seven numbers.

The rotation stays separable on purpose. SfM camera orientations are far more precise than SfM camera
positions (and those carry the scale), and the paper's stable target uses only the camera rotation: a joint
refinement of rotation and translation, whatever the weights, lets position errors tilt the rotation through
the lever arms. Measured (``benchmarks/bench_calibrate_rotation.py``): the joint refinement (rotation weighted
0.1 m/rad) left R_X 1.1-1.3x (and in the case reported in the issue about 3x) worse than the rotation-only
solutions of Park, Tsai and Horaud on the same reconstruction; the separable solve is at or below them.

Never Sim(3)-align camera centres to end-effector positions directly: the lever arm between camera and
end-effector biases that alignment by degrees and centimetres.

``known_mount`` is the same solve with the camera poses known per step (``X`` fixed), e.g. a wrist camera
whose calibration is trusted while fixed cameras are recovered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .. import geometry

ROT_F_SCALE_RAD = np.radians(1.0)  # soft-L1: rotation residuals beyond ~1 deg count linearly (bad frames)
TRANS_F_SCALE_M = 0.005  # soft-L1: translation residuals beyond ~5 mm count linearly
STD_FLOOR_RAD, STD_FLOOR_M = np.radians(0.01), 1e-4  # noise floors of the 1-sigma estimates: 0.01 deg, 0.1 mm


@dataclass
class HandEye:
    """Result of the solve. ``X`` = T_ee_cam, ``Y`` = T_base_world, ``scale`` m per SfM unit;
    residuals are per-frame camera-pose disagreements (degrees, millimetres); ``t_X_std_mm`` and
    ``R_X_std_deg`` are the 1-sigma uncertainties of the mount from the Jacobian (inf = unobservable)."""

    X: np.ndarray
    Y: np.ndarray
    scale: float
    rot_res_deg: np.ndarray
    trans_res_mm: np.ndarray
    t_X_std_mm: float = float("inf")
    R_X_std_deg: float = float("inf")

    @property
    def rot_rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.rot_res_deg**2)))

    @property
    def trans_rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.trans_res_mm**2)))

    def score(self) -> float:
        """One number to rank candidate solutions (lower is better): degrees + centimetres; inf when s <= 0."""
        if not np.isfinite(self.scale) or self.scale <= 0:
            return float("inf")
        return self.rot_rms_deg + self.trans_rms_mm / 10.0

    def T_base_cam(self, T_cam_world: np.ndarray) -> np.ndarray:
        """SfM poses (...,4,4 world -> camera) -> metric camera poses in the base frame, T_base_cam."""
        return self.Y @ scaled(geometry.inv(T_cam_world), self.scale)


def scaled(T: np.ndarray, s: float) -> np.ndarray:
    """S_s(T): the same rotation, translation multiplied by s."""
    out = np.array(T, dtype=np.float64, copy=True)
    out[..., :3, 3] *= s
    return out


def project_so3(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _rotation_park(T_base_ee: np.ndarray, T_cam_world: np.ndarray) -> np.ndarray | None:
    import cv2

    R, _ = cv2.calibrateHandEye(
        list(T_base_ee[:, :3, :3]),
        list(T_base_ee[:, :3, 3]),
        list(T_cam_world[:, :3, :3]),
        list(T_cam_world[:, :3, 3]),
        method=cv2.CALIB_HAND_EYE_PARK,
    )
    R = np.asarray(R, dtype=np.float64)
    return project_so3(R) if np.all(np.isfinite(R)) else None


def _linear(T_base_ee, T_wc, R_X, R_Y):
    """[t_X (3), s, t_Y (3)] from the 3N linear equations (least squares)."""
    N = len(T_base_ee)
    A = np.zeros((3 * N, 7))
    b = np.zeros(3 * N)
    for i in range(N):
        A[3 * i : 3 * i + 3, 0:3] = T_base_ee[i, :3, :3]
        A[3 * i : 3 * i + 3, 3] = -R_Y @ T_wc[i, :3, 3]
        A[3 * i : 3 * i + 3, 4:7] = -np.eye(3)
        b[3 * i : 3 * i + 3] = -T_base_ee[i, :3, 3]
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    return x[0:3], float(x[3]), x[4:7]


def _residuals(T_base_ee, T_wc, X, Y, s):
    """Per-frame pose disagreement between T_base_ee X and Y S_s(T_wc): (angles rad, translation m)."""
    pred = Y @ scaled(T_wc, s)
    meas = T_base_ee @ X
    E = geometry.inv(pred) @ meas
    ang = Rotation.from_matrix(E[:, :3, :3]).magnitude()
    d = np.linalg.norm(meas[:, :3, 3] - pred[:, :3, 3], axis=1)
    return ang, d


def _covariance_std(sol, floor: float, sl: slice) -> float:
    """1-sigma of the worst-determined parameter in ``sl`` from the Jacobian at the solution (inf = unobservable)."""
    J = sol.jac
    dof = max(J.shape[0] - J.shape[1], 1)
    sigma2 = max(float(np.sum(sol.fun**2)) / dof, floor**2)
    cond = np.linalg.cond(J)
    if not np.isfinite(cond) or cond > 1e10:
        return float("inf")
    try:
        d = np.diag(np.linalg.inv(J.T @ J) * sigma2)[sl]
    except np.linalg.LinAlgError:
        return float("inf")
    return float(np.sqrt(d.max())) if np.all(np.isfinite(d)) and np.all(d >= 0) else float("inf")


def _refine_rotation(R_ee, R_wc, R_X, R_Y, fix_X: bool):
    """R_X (unless ``fix_X``) and R_Y minimising the rotation residuals log((R_Y R_wc,i)^T R_ee,i R_X) of all
    frames (robust). Returns (R_X, R_Y, 1-sigma of R_X in radians)."""

    def unpack(p):
        RX = R_X if fix_X else Rotation.from_rotvec(p[0:3]).as_matrix()
        return RX, Rotation.from_rotvec(p[-3:]).as_matrix()

    def fun(p):
        RX, RY = unpack(p)
        E = np.swapaxes(RY @ R_wc, -1, -2) @ R_ee @ RX
        return Rotation.from_matrix(E).as_rotvec().ravel()

    p0 = np.concatenate(
        ([] if fix_X else [Rotation.from_matrix(R_X).as_rotvec()]) + [Rotation.from_matrix(R_Y).as_rotvec()]
    )
    sol = least_squares(fun, p0, loss="soft_l1", f_scale=ROT_F_SCALE_RAD, x_scale="jac", max_nfev=200)
    RX, RY = unpack(sol.x)
    return RX, RY, (float("inf") if fix_X else _covariance_std(sol, STD_FLOOR_RAD, slice(0, 3)))


def _refine_translation(T_base_ee, T_wc, R_X, R_Y, t_X, s, t_Y, fix_X: bool):
    """[t_X (unless ``fix_X``), s, t_Y] with the rotations fixed, robust, from the position equations
    R_ee,i t_X + p_ee,i = s R_Y c_i + t_Y. Returns (t_X, s, t_Y, 1-sigma of t_X in metres)."""
    R_ee, p_ee, c = T_base_ee[:, :3, :3], T_base_ee[:, :3, 3], T_wc[:, :3, 3]
    Rc = c @ R_Y.T  # R_Y c_i

    def unpack(p):
        return (t_X if fix_X else p[0:3]), float(p[-4]), p[-3:]

    def fun(p):
        tX, sp, tY = unpack(p)
        return (np.einsum("nij,j->ni", R_ee, tX) + p_ee - sp * Rc - tY).ravel()

    p0 = np.concatenate(([] if fix_X else [t_X]) + [[s], t_Y])
    sol = least_squares(fun, p0, loss="soft_l1", f_scale=TRANS_F_SCALE_M, x_scale="jac", max_nfev=200)
    tX, sr, tY = unpack(sol.x)
    return tX, sr, tY, (float("inf") if fix_X else _covariance_std(sol, STD_FLOOR_M, slice(0, 3)))


def solve(T_base_ee: np.ndarray, T_cam_world: np.ndarray) -> HandEye:
    """Wrist mount X, SfM->base Y and scale s from N >= 3 corresponding poses (see the module docstring)."""
    T_base_ee = np.asarray(T_base_ee, dtype=np.float64)
    T_cam_world = np.asarray(T_cam_world, dtype=np.float64)
    if len(T_base_ee) != len(T_cam_world) or len(T_base_ee) < 3:
        raise ValueError("hand-eye needs at least 3 corresponding end-effector and camera poses")
    T_wc = geometry.inv(T_cam_world)
    R_X = _rotation_park(T_base_ee, T_cam_world)
    if R_X is None:  # no rotation to speak of: the mount is unobservable
        nan = np.full((4, 4), np.nan)
        inf = np.full(len(T_base_ee), np.inf)
        return HandEye(nan, nan, float("nan"), inf, inf)
    R_Y = project_so3(np.einsum("nij,jk,nlk->il", T_base_ee[:, :3, :3], R_X, T_wc[:, :3, :3]))
    R_X, R_Y, r_std = _refine_rotation(T_base_ee[:, :3, :3], T_wc[:, :3, :3], R_X, R_Y, fix_X=False)
    t_X, s, t_Y = _linear(T_base_ee, T_wc, R_X, R_Y)
    candidates = [s, -s] if s < 0 else [s]  # a mirrored start: let the refinement try from |s| as well
    best = None
    for s0 in candidates:
        tX, s1, tY, t_std = _refine_translation(T_base_ee, T_wc, R_X, R_Y, t_X, s0, t_Y, fix_X=False)
        X, Y = geometry.make_pose(R_X, tX), geometry.make_pose(R_Y, tY)
        ang, d = _residuals(T_base_ee, T_wc, X, Y, s1)
        he = HandEye(X, Y, s1, np.degrees(ang), d * 1000.0, t_std * 1000.0, np.degrees(r_std))
        if best is None or he.score() < best.score():
            best = he
    return best


def known_mount(T_base_cam: np.ndarray, T_cam_world: np.ndarray) -> HandEye:
    """Y and s when the metric camera poses T_base_cam (N,4,4) of the SfM views are known (X = identity);
    rotation first, from the rotations alone, as in ``solve``."""
    T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
    T_wc = geometry.inv(np.asarray(T_cam_world, dtype=np.float64))
    if len(T_base_cam) < 2:
        raise ValueError("need at least 2 camera poses")
    R_Y = project_so3(np.einsum("nij,nkj->ik", T_base_cam[:, :3, :3], T_wc[:, :3, :3]))
    X = np.eye(4)
    _, R_Y, _ = _refine_rotation(T_base_cam[:, :3, :3], T_wc[:, :3, :3], X[:3, :3], R_Y, fix_X=True)
    N = len(T_base_cam)
    A = np.zeros((3 * N, 4))
    b = np.zeros(3 * N)
    for i in range(N):
        A[3 * i : 3 * i + 3, 0] = R_Y @ T_wc[i, :3, 3]
        A[3 * i : 3 * i + 3, 1:4] = np.eye(3)
        b[3 * i : 3 * i + 3] = T_base_cam[i, :3, 3]
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    _, s, t_Y, _ = _refine_translation(T_base_cam, T_wc, X[:3, :3], R_Y, X[:3, 3], abs(float(x[0])), x[1:4], fix_X=True)
    Y = geometry.make_pose(R_Y, t_Y)
    ang, d = _residuals(T_base_cam, T_wc, X, Y, s)
    return HandEye(X, Y, s, np.degrees(ang), d * 1000.0, 0.0, 0.0)


def rotation_diversity_deg(T_base_ee: np.ndarray) -> tuple[float, float]:
    """(largest, second largest) RMS spread in degrees of the end-effector orientations, measured as
    rotation vectors relative to their chordal mean. Hand-eye needs rotation about two non-parallel axes:
    the second number near 0 means a pure translation or single-axis trajectory."""
    R = np.asarray(T_base_ee, dtype=np.float64)[:, :3, :3]
    R_mean = project_so3(R.sum(axis=0))
    r = Rotation.from_matrix(np.einsum("ji,njk->nik", R_mean, R)).as_rotvec()
    r = r - r.mean(axis=0)
    sv = np.linalg.svd(r, compute_uv=False) / np.sqrt(max(len(r), 1))
    return float(np.degrees(sv[0])), float(np.degrees(sv[1]))
