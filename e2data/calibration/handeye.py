"""The scale-aware robot-world/hand-eye solve ``T_base_ee(i) X = Y S_s(T_world_cam(i))``.

Unknowns: ``X = T_ee_cam`` (the wrist mount, metres), ``Y = T_base_world`` (SfM world -> base) and the metric
scale ``s`` (metres per SfM unit); ``S_s`` scales a transform's translation. Inputs: the end-effector poses
``T_base_ee`` (N,4,4) from the robot and the SfM poses ``T_cam_world`` (N,4,4, world -> camera) of the same
steps. Steps (Andreff, Horaud & Espiau, IJRR 2001, the structure-from-motion formulation):

1. ``R_X`` from ``cv2.calibrateHandEye`` with a separable method (Park; rotation is solved without the
   translations, so the unknown scale cannot bias it), projected to SO(3);
2. ``R_Y`` as the chordal mean of ``R_ee,i R_X R_wc,i``;
3. one linear least-squares for ``[t_X, s, t_Y]`` from ``R_ee,i t_X + p_ee,i = s R_Y c_i + t_Y``;
4. a robust (soft-L1) nonlinear refinement of all seven-plus-six parameters with scipy.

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

ROT_WEIGHT_M = 0.1  # metres per radian: 1 degree of rotation residual weighs like 1.7 mm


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
        return float(np.sqrt(np.mean(self.rot_res_deg ** 2)))

    @property
    def trans_rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.trans_res_mm ** 2)))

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

    R, _ = cv2.calibrateHandEye(list(T_base_ee[:, :3, :3]), list(T_base_ee[:, :3, 3]),
                                list(T_cam_world[:, :3, :3]), list(T_cam_world[:, :3, 3]),
                                method=cv2.CALIB_HAND_EYE_PARK)
    R = np.asarray(R, dtype=np.float64)
    return project_so3(R) if np.all(np.isfinite(R)) else None


def _linear(T_base_ee, T_wc, R_X, R_Y):
    """[t_X (3), s, t_Y (3)] from the 3N linear equations (least squares)."""
    N = len(T_base_ee)
    A = np.zeros((3 * N, 7))
    b = np.zeros(3 * N)
    for i in range(N):
        A[3 * i:3 * i + 3, 0:3] = T_base_ee[i, :3, :3]
        A[3 * i:3 * i + 3, 3] = -R_Y @ T_wc[i, :3, 3]
        A[3 * i:3 * i + 3, 4:7] = -np.eye(3)
        b[3 * i:3 * i + 3] = -T_base_ee[i, :3, 3]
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


def _pack(X, Y, s, fix_X):
    p = [Rotation.from_matrix(Y[:3, :3]).as_rotvec(), Y[:3, 3], [s]]
    if not fix_X:
        p = [Rotation.from_matrix(X[:3, :3]).as_rotvec(), X[:3, 3]] + p
    return np.concatenate(p)


def _unpack(p, fix_X, X0):
    if fix_X:
        X, q = X0, p
    else:
        X, q = geometry.make_pose(Rotation.from_rotvec(p[0:3]).as_matrix(), p[3:6]), p[6:]
    Y = geometry.make_pose(Rotation.from_rotvec(q[0:3]).as_matrix(), q[3:6])
    return X, Y, float(q[6])


def _refine(T_base_ee, T_wc, X, Y, s, fix_X: bool, f_scale_m: float = 0.005):
    def fun(p):
        Xp, Yp, sp = _unpack(p, fix_X, X)
        pred = Yp @ scaled(T_wc, sp)
        meas = T_base_ee @ Xp
        E = geometry.inv(pred) @ meas
        r_rot = Rotation.from_matrix(E[:, :3, :3]).as_rotvec() * ROT_WEIGHT_M
        r_t = meas[:, :3, 3] - pred[:, :3, 3]
        return np.concatenate([r_rot.ravel(), r_t.ravel()])

    p0 = _pack(X, Y, s, fix_X)
    sol = least_squares(fun, p0, loss="soft_l1", f_scale=f_scale_m, x_scale="jac", max_nfev=200)
    Xr, Yr, sr = _unpack(sol.x, fix_X, X)
    t_std, r_std = float("inf"), float("inf")
    if not fix_X:
        J = sol.jac
        dof = max(J.shape[0] - J.shape[1], 1)
        sigma2 = max(float(np.sum(sol.fun ** 2)) / dof, (1e-4) ** 2)  # floor: 0.1 mm of noise
        try:
            cov = np.linalg.inv(J.T @ J) * sigma2
            d = np.diag(cov)
            if np.all(np.isfinite(d)) and np.all(d >= 0):
                r_std = float(np.degrees(np.sqrt(d[0:3].max())))
                t_std = float(np.sqrt(d[3:6].max()) * 1000.0)
        except np.linalg.LinAlgError:
            pass
        cond = np.linalg.cond(J)
        if not np.isfinite(cond) or cond > 1e10:
            t_std = r_std = float("inf")
    return Xr, Yr, sr, t_std, r_std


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
    t_X, s, t_Y = _linear(T_base_ee, T_wc, R_X, R_Y)
    X0, Y0 = geometry.make_pose(R_X, t_X), geometry.make_pose(R_Y, t_Y)
    candidates = [(X0, Y0, s)]
    if s < 0:  # a mirrored start; let the refinement try from |s| as well
        candidates.append((X0, Y0, -s))
    best = None
    for X, Y, s0 in candidates:
        X, Y, s1, t_std, r_std = _refine(T_base_ee, T_wc, X, Y, s0, fix_X=False)
        ang, d = _residuals(T_base_ee, T_wc, X, Y, s1)
        he = HandEye(X, Y, s1, np.degrees(ang), d * 1000.0, t_std, r_std)
        if best is None or he.score() < best.score():
            best = he
    return best


def known_mount(T_base_cam: np.ndarray, T_cam_world: np.ndarray) -> HandEye:
    """Y and s when the metric camera poses T_base_cam (N,4,4) of the SfM views are known (X = identity)."""
    T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
    T_wc = geometry.inv(np.asarray(T_cam_world, dtype=np.float64))
    if len(T_base_cam) < 2:
        raise ValueError("need at least 2 camera poses")
    R_Y = project_so3(np.einsum("nij,nkj->ik", T_base_cam[:, :3, :3], T_wc[:, :3, :3]))
    N = len(T_base_cam)
    A = np.zeros((3 * N, 4))
    b = np.zeros(3 * N)
    for i in range(N):
        A[3 * i:3 * i + 3, 0] = R_Y @ T_wc[i, :3, 3]
        A[3 * i:3 * i + 3, 1:4] = np.eye(3)
        b[3 * i:3 * i + 3] = T_base_cam[i, :3, 3]
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    X = np.eye(4)
    Y, s = geometry.make_pose(R_Y, x[1:4]), float(x[0])
    X, Y, s, _, _ = _refine(T_base_cam, T_wc, X, Y, abs(s) if s < 0 else s, fix_X=True)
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
