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


@dataclass
class Refined:
    """A robust refinement of a PnP pose (``refine``): ``rvec``/``tvec`` map base to camera (OpenCV), K px;
    1-sigma uncertainties from the Jacobian with the pixel noise taken as ``rms_px`` (at least 0.1 px):
    rotation (degrees), camera centre (mm) and, when the focal length was free, ``focal_std_rel`` (relative)."""

    rvec: np.ndarray
    tvec: np.ndarray
    K: np.ndarray
    rms_px: float
    std_deg: float
    std_mm: float
    focal_std_rel: float | None


def _soft_l1(model, x0, img, scale_px: float) -> np.ndarray:
    """The parameters minimising the soft-L1 reprojection error of ``model(x)`` -> (predicted uv flattened,
    its Jacobian) against ``img`` (N,2) px, residuals beyond ``scale_px`` counting linearly."""
    from scipy.optimize import least_squares

    with np.errstate(over="ignore"):  # a far-off trial step squares huge residuals: harmless, rejected
        res = least_squares(
            lambda x: model(x)[0] - img.ravel(),
            x0,
            jac=lambda x: model(x)[1],
            loss="soft_l1",
            f_scale=float(scale_px),
            x_scale="jac",
            max_nfev=200,
        )
    return res.x


def refine(obj, img, K, rvec, tvec, focal: bool = False, scale_px: float = 1.0) -> Refined:
    """Soft-L1 least squares of the reprojection error of ``obj`` (N,3) base-frame points against ``img``
    (N,2) px over the pose (and the focal length f = fx = fy when ``focal``; principal point held), from the
    start ``rvec``/``tvec``; residuals beyond ``scale_px`` count linearly, so a few wrong detections cannot pull
    it. Cost: a few dozen Jacobians of N points."""
    import cv2

    obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(img, dtype=np.float64).reshape(-1, 2)
    K0 = np.asarray(K, dtype=np.float64)
    x0 = np.concatenate([np.ravel(rvec), np.ravel(tvec)] + ([[np.log(K0[0, 0])]] if focal else []))

    def unpack(x):
        Kx = K0.copy()
        if focal:
            Kx[0, 0] = Kx[1, 1] = np.exp(x[6])
        return Kx

    def project(x):
        Kx = unpack(x)
        proj, Jall = cv2.projectPoints(obj, x[:3], x[3:6], Kx, None)
        J = Jall[:, : 6 + focal].copy()
        if focal:  # d/d(log f) with fx = fy = f
            J[:, 6] = (Jall[:, 6] + Jall[:, 7]) * Kx[0, 0]
        return proj.reshape(-1), J

    x = _soft_l1(project, x0, img, scale_px)
    proj, J = project(x)
    err = np.linalg.norm((proj - img.ravel()).reshape(-1, 2), axis=1)
    rms = float(np.sqrt(np.mean(err**2))) if len(err) else float("inf")
    try:
        cov = np.linalg.inv(J.T @ J) * max(rms, 0.1) ** 2
    except np.linalg.LinAlgError:
        cov = np.full((len(x), len(x)), np.inf)

    def centre(p):
        R, _ = cv2.Rodrigues(p[:3])
        return -R.T @ p[3:6]

    Jc = np.zeros((3, len(x)))
    for k in range(6):
        dp = np.zeros(len(x))
        dp[k] = 1e-6
        Jc[:, k] = (centre(x + dp) - centre(x - dp)) / 2e-6
    finite = np.isfinite(cov).all()
    std_r = np.sqrt(max(np.linalg.eigvalsh(cov[:3, :3]).max(), 0.0)) if finite else float("inf")
    std_c = np.sqrt(max(np.linalg.eigvalsh(Jc @ cov @ Jc.T).max(), 0.0)) if finite else float("inf")
    return Refined(
        rvec=x[:3].copy(),
        tvec=x[3:6].copy(),
        K=unpack(x),
        rms_px=rms,
        std_deg=float(np.degrees(std_r)),
        std_mm=float(std_c * 1000.0),
        focal_std_rel=(float(np.sqrt(max(cov[6, 6], 0.0))) if finite else float("inf")) if focal else None,
    )


def block_jackknife(obj, img, blocks, ref: Refined, focal: bool = False, scale_px: float = 1.0):
    """1-sigma uncertainty of a refined pose (rotation deg, centre mm, focal relative or None) from a
    delete-one-block jackknife: ``blocks`` (N,) labels points whose detection errors may be correlated
    (one episode, a stretch of steps); each block is left out in turn and the pose refined again from
    ``ref``. Unlike the Jacobian's, this spread holds a detector bias that is shared within a block (at
    least 3 blocks; fewer give inf). Cost: one ``refine`` per block."""
    import cv2

    obj, img, blocks = np.asarray(obj), np.asarray(img), np.asarray(blocks)
    labels = np.unique(blocks)
    n = len(labels)
    if n < 3:
        return float("inf"), float("inf"), (float("inf") if focal else None)
    R0, _ = cv2.Rodrigues(ref.rvec)
    c0 = -R0.T @ ref.tvec
    d_rot, d_c, d_f = [], [], []
    for b in labels:
        m = blocks != b
        r = refine(obj[m], img[m], ref.K, ref.rvec, ref.tvec, focal=focal, scale_px=scale_px)
        R, _ = cv2.Rodrigues(r.rvec)
        d_rot.append(cv2.Rodrigues(R @ R0.T)[0].ravel())
        d_c.append(-R.T @ r.tvec - c0)
        d_f.append(np.log(r.K[0, 0] / ref.K[0, 0]))

    def spread(d):
        d = np.atleast_2d(np.asarray(d, dtype=np.float64).reshape(n, -1))
        d = d - d.mean(axis=0)
        cov = (n - 1) / n * d.T @ d
        return float(np.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0)))

    return (
        float(np.degrees(spread(d_rot))),
        spread(d_c) * 1000.0,
        spread(d_f) if focal else None,
    )


def distortion_sensitivity(
    obj, K, rvec, tvec, amplitude_px: float, focal: bool = False, scale_rel: float = 0.0, tracks=None
) -> tuple[float, float]:
    """How far a *systematic* error of the detections could move the camera: the largest rotation (degrees)
    and centre shift (mm) of the least-squares pose (linearised at ``rvec``/``tvec``; focal length free with
    ``focal``) under each affine image field (shift in u, in v, scale, rotation and two shears about the
    detections' centre) whose largest displacement over the detections is ``amplitude_px``, and, with
    ``scale_rel`` (relative, 0.02 = 2 %), under each track scaled by ``scale_rel`` about its own mean
    (``tracks`` (N,) which track each detection is of; None: one track). A detector's error is largely such
    a field (a bias shared by the frames), which the Jacobian's 1-sigma (independent noise, shrinking with
    the number of detections) does not see: with a short or distant track a fraction of a pixel of scale
    error is a large error in depth, and a detector that shrinks every track by a few per cent moves the
    camera along its optical axis."""
    import cv2

    obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
    proj, Jall = cv2.projectPoints(obj, np.ravel(rvec), np.ravel(tvec), K, None)
    J = Jall[:, :6].copy()
    if focal:
        J = np.concatenate([J, (Jall[:, 6] + Jall[:, 7])[:, None] * K[0, 0]], axis=1)
    try:
        A = np.linalg.solve(J.T @ J, J.T)
    except np.linalg.LinAlgError:
        return float("inf"), float("inf")
    x0 = np.concatenate([np.ravel(rvec), np.ravel(tvec)])

    def centre(p):
        R, _ = cv2.Rodrigues(p[:3])
        return -R.T @ p[3:6]

    Jc = np.zeros((3, J.shape[1]))
    for k in range(6):
        dp = np.zeros(6)
        dp[k] = 1e-6
        Jc[:, k] = (centre(x0 + dp) - centre(x0 - dp)) / 2e-6
    uv = proj.reshape(-1, 2)
    d = uv - uv.mean(axis=0)
    one, zero = np.ones(len(uv)), np.zeros(len(uv))
    fields = [
        np.stack([one, zero], 1),
        np.stack([zero, one], 1),
        d,
        np.stack([-d[:, 1], d[:, 0]], 1),
        np.stack([d[:, 0], -d[:, 1]], 1),
        np.stack([d[:, 1], d[:, 0]], 1),
    ]
    gains = [amplitude_px / max(float(np.linalg.norm(f, axis=1).max()), 1e-12) for f in fields]
    if scale_rel:
        fields.append(uv - _track_means(uv, np.zeros(len(uv), int) if tracks is None else tracks))
        gains.append(abs(scale_rel))
    worst_deg = worst_mm = 0.0
    for f, gain in zip(fields, gains):
        if not np.any(f):
            continue
        dx = A @ (f * gain).ravel()
        worst_deg = max(worst_deg, float(np.degrees(np.linalg.norm(dx[:3]))))
        worst_mm = max(worst_mm, float(np.linalg.norm(Jc @ dx) * 1000.0))
    return worst_deg, worst_mm


def _track_means(values, tracks) -> np.ndarray:
    """(N, k) ``values`` replaced by the mean of their track's rows (``tracks`` (N,) which track each is of)."""
    ids = np.unique(np.asarray(tracks), return_inverse=True)[1]
    count = np.bincount(ids).astype(np.float64)
    return np.stack([np.bincount(ids, values[:, j]) / count for j in range(values.shape[1])], 1)[ids]


def track_scale_fit(obj, img, tracks, K, rvec, tvec, scale_px: float = 1.0) -> tuple[float, float]:
    """The scale error of the detections about each track's own mean that the pooled detections themselves
    show: (k, its 1-sigma) of the soft-L1 fit ``img ~ proj + k (proj - mean_track(proj))`` with the pose
    free, from ``rvec``/``tvec`` (``tracks`` (N,) which track each point is of). A shrink shared by every
    track is not a pose: the camera's distance scales the tracks' layout with them, this scales each track
    about its own mean and leaves the layout, so with tracks spread over the image the two part (one track
    alone cannot tell them apart: its 1-sigma is then large). Cost: one ``refine``."""
    import cv2

    obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(img, dtype=np.float64).reshape(-1, 2)

    def model(x):
        proj, J = cv2.projectPoints(obj, x[:3], x[3:6], K, None)
        proj, J = proj.reshape(-1, 2), J[:, :6].reshape(-1, 2, 6)
        Jm = _track_means(J.reshape(-1, 12), tracks).reshape(-1, 2, 6)
        d = proj - _track_means(proj, tracks)
        pred = proj + x[6] * d
        Jx = np.concatenate([J + x[6] * (J - Jm), d[:, :, None]], axis=2).reshape(-1, 7)
        return pred.ravel(), Jx

    x0 = np.concatenate([np.ravel(rvec), np.ravel(tvec), [0.0]])
    x = _soft_l1(model, x0, img, scale_px)
    pred, J = model(x)
    rms = float(np.sqrt(np.mean(np.sum((pred - img.ravel()).reshape(-1, 2) ** 2, axis=1))))
    try:
        var = float(np.linalg.inv(J.T @ J)[6, 6]) * max(rms, 0.1) ** 2
    except np.linalg.LinAlgError:
        var = float("inf")
    return float(x[6]), float(np.sqrt(max(var, 0.0)))
