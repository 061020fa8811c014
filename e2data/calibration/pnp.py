"""Fallback for a fixed camera that shares no view with the wrist camera: the robot is the target.

Given 2D detections ``uv`` (T,2) px of one end-effector point (the origin of ``T_base_ee``) in the
camera over the episode (NaN where it is not detected: a marker on the gripper, a keypoint network, ...),
pair them with the 3D positions from kinematics and solve PnP (RANSAC + Levenberg-Marquardt refinement).
With the focal length unknown, the focal is found by a coarse sweep and then refined with
``cv2.calibrateCamera`` (principal point, aspect ratio and distortion held fixed).

Output: ``T_base_cam`` (camera -> base, OpenCV axes, metres) and K (e2data's pixel-centre convention,
which is OpenCV's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import geometry


@dataclass
class PnPResult:
    T_base_cam: np.ndarray
    K: np.ndarray
    inliers: int
    detections: int
    rms_px: float
    track_spread_m: float
    steps: list[int]
    std_deg: float = float("inf")  # 1-sigma uncertainty of the camera's rotation
    std_mm: float = float("inf")  # 1-sigma uncertainty of the camera's position


def track_spread(points: np.ndarray) -> float:
    """RMS spread (m) of the 3D track off its main axis (0 for a straight line)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 3:
        return 0.0
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) / np.sqrt(len(p))
    return float(sv[1])


def uncertainty(obj, img, K, rvec, tvec, rms_px: float) -> tuple[float, float]:
    """1-sigma uncertainty of the camera rotation (degrees) and centre (mm) from the PnP Jacobian, with the
    pixel noise taken as the reprojection RMS (at least 0.1 px)."""
    import cv2

    _, J = cv2.projectPoints(obj, rvec, tvec, K, None)
    J = J[:, :6]
    try:
        cov = np.linalg.inv(J.T @ J) * max(rms_px, 0.1) ** 2
    except np.linalg.LinAlgError:
        return float("inf"), float("inf")

    def centre(p):
        R, _ = cv2.Rodrigues(p[:3])
        return -R.T @ p[3:]

    p0 = np.concatenate([rvec.ravel(), tvec.ravel()])
    Jc = np.zeros((3, 6))
    for k in range(6):
        dp = np.zeros(6)
        dp[k] = 1e-6
        Jc[:, k] = (centre(p0 + dp) - centre(p0 - dp)) / 2e-6
    cov_c = Jc @ cov @ Jc.T
    std_r = np.sqrt(max(np.linalg.eigvalsh(cov[:3, :3]).max(), 0.0))
    std_c = np.sqrt(max(np.linalg.eigvalsh(cov_c).max(), 0.0))
    return float(np.degrees(std_r)), float(std_c * 1000.0)


def _solve(obj, img, K, reproj_px):
    import cv2

    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj,
        img,
        K,
        None,
        reprojectionError=float(reproj_px),
        iterationsCount=500,
        confidence=0.999,
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not ok or inl is None or len(inl) < 4:
        return None
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
    err = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
    inl = np.flatnonzero(err < reproj_px)
    if len(inl) >= 4:
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
        err = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
        inl = np.flatnonzero(err < reproj_px)
    rms = float(np.sqrt(np.mean(err[inl] ** 2))) if len(inl) else float("inf")
    return rvec, tvec, inl, rms


def calibrate_fixed(
    p_base: np.ndarray, uv: np.ndarray, K: np.ndarray | None, width: int, height: int, reproj_px: float = 4.0
) -> PnPResult | None:
    """PnP of the end-effector track. ``K`` None = estimate the focal length (principal point at the image
    centre). Returns None when no pose is found."""
    import cv2

    p_base = np.asarray(p_base, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    ok = np.isfinite(uv).all(axis=1) & np.isfinite(p_base).all(axis=1)
    steps = np.flatnonzero(ok)
    obj, img = p_base[ok].astype(np.float64), uv[ok].astype(np.float64)
    spread = track_spread(obj)
    if len(obj) < 6:
        return None
    if K is None:
        c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
        best = None
        for hfov in np.arange(30.0, 121.0, 5.0):  # coarse focal sweep by horizontal field of view
            f = (width / 2.0) / np.tan(np.radians(hfov) / 2.0)
            Kf = np.array([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1.0]])
            sol = _solve(obj, img, Kf, reproj_px)
            if sol is not None and (best is None or (len(sol[2]), -sol[3]) > (len(best[1][2]), -best[1][3])):
                best = (Kf, sol)
        if best is None:
            return None
        Kf, (rvec, tvec, inl, _) = best
        flags = (
            cv2.CALIB_USE_INTRINSIC_GUESS
            | cv2.CALIB_FIX_PRINCIPAL_POINT
            | cv2.CALIB_FIX_ASPECT_RATIO
            | cv2.CALIB_ZERO_TANGENT_DIST
            | cv2.CALIB_FIX_K1
            | cv2.CALIB_FIX_K2
            | cv2.CALIB_FIX_K3
        )
        _, Kc, _, rv, tv = cv2.calibrateCamera(
            [obj[inl].astype(np.float32)],
            [img[inl].astype(np.float32)],
            (int(width), int(height)),
            Kf.copy(),
            np.zeros(5),
            flags=flags,
        )
        K = np.asarray(Kc, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    sol = _solve(obj, img, K, reproj_px)
    if sol is None:
        return None
    rvec, tvec, inl, rms = sol
    R, _ = cv2.Rodrigues(rvec)
    T_cam_base = geometry.make_pose(R, tvec.ravel())
    std_deg, std_mm = uncertainty(obj[inl], img[inl], K, rvec, tvec, rms) if len(inl) >= 6 else (float("inf"),) * 2
    return PnPResult(
        T_base_cam=geometry.inv(T_cam_base),
        K=K,
        inliers=int(len(inl)),
        detections=int(len(obj)),
        rms_px=rms,
        track_spread_m=spread,
        steps=[int(s) for s in steps],
        std_deg=std_deg,
        std_mm=std_mm,
    )
