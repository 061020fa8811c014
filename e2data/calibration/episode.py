"""Calibrate the cameras of one stored episode: frames -> SfM -> hand-eye -> gates -> per-camera results.

Outputs are metric and in the robot's base frame: the wrist camera's mount ``T_ee_cam`` (so per-step poses
``T_base_cam(t) = T_base_ee(t) T_ee_cam`` follow the hand) and each fixed camera's ``T_base_cam``, OpenCV
axes, metres; K in pixels at the stored resolution (e2data's pixel-centre convention). A camera whose
checks fail gets ``ok=False`` and one sentence saying why; nothing of it is written.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import geometry
from .._version import __version__
from ..errors import E2DataError, EpisodeError
from . import frames, gates, handeye
from .gates import Gates

METHOD_SFM = "colmap-sfm + scale-aware hand-eye"
METHOD_SFM_KNOWN = "colmap-sfm + stored wrist poses"
METHOD_PNP = "pnp of end-effector detections"
BROKEN_ROT_DEG = 5.0  # hand-eye residual of broken models: 19-32 deg measured; wrong focal lengths: 1-4 deg


@dataclass
class Options:
    """``wrist``: the wrist camera (its mount is estimated unless ``wrist_mount='known'``, then its stored
    poses are the reference); ``fixed``: fixed cameras; ``intrinsics``: 'known' (the store's K, held
    fixed) or 'estimate' (focal lengths estimated, principal point kept); ``frames``: wrist frames used;
    ``detections``: camera -> (T,2) px of the end-effector point for the PnP fallback (NaN = unseen);
    ``group_by``, ``detector``, ``min_confidence``: how pooled fixed-camera runs grouped episodes and found
    the end-effector (``pool.py``), kept for the provenance; ``fit_track_scale``: pooled PnP takes the
    group's within-track scale error out first (``pool.calibrate_group``'s ``fit_scale``)."""

    wrist: str | None = None
    fixed: tuple[str, ...] = ()
    intrinsics: str = "known"
    wrist_mount: str = "estimate"
    frames: int = 40
    fixed_frames: int = 2
    seed: int = 0
    gates: Gates = field(default_factory=Gates)
    detections: dict[str, np.ndarray] = field(default_factory=dict)
    workdir: str | None = None
    group_by: str | None = None
    detector: str | None = None
    min_confidence: float | None = None
    fit_track_scale: bool = False

    def as_dict(self) -> dict:
        return {
            "wrist": self.wrist,
            "fixed": list(self.fixed),
            "intrinsics": self.intrinsics,
            "wrist_mount": self.wrist_mount,
            "frames": self.frames,
            "fixed_frames": self.fixed_frames,
            "seed": self.seed,
            "gates": dict(self.gates.__dict__),
            "detections": sorted(self.detections),
            **({"group_by": self.group_by} if self.group_by else {}),
            **({"detector": self.detector, "min_confidence": self.min_confidence} if self.detector else {}),
            **({"fit_track_scale": True} if self.fit_track_scale else {}),
        }


@dataclass
class CameraCalibration:
    """One camera's result. ``T``: T_ee_cam (wrist) or T_base_cam (fixed), metres."""

    camera: str
    wrist: bool
    ok: bool
    message: str = ""
    T: np.ndarray | None = None
    K: np.ndarray | None = None
    focal_estimated: bool = False
    method: str = ""
    residual_rot_deg: float | None = None
    residual_trans_mm: float | None = None
    reproj_px: float | None = None
    frames: list[int] = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def poses(self, T_base_ee: np.ndarray) -> np.ndarray:
        """(T,4,4) T_base_cam for every step of the episode."""
        if self.wrist:
            return np.asarray(T_base_ee, dtype=np.float64) @ self.T
        return np.broadcast_to(self.T, (len(T_base_ee), 4, 4)).copy()

    def record(self) -> dict:
        """JSON provenance stored with the calibration."""
        r = {
            "ok": self.ok,
            "method": self.method,
            "wrist": self.wrist,
            "focal_estimated": self.focal_estimated,
            "residual_rot_deg": self.residual_rot_deg,
            "residual_trans_mm": self.residual_trans_mm,
            "reproj_px": self.reproj_px,
            "frames": [int(f) for f in self.frames],
            **self.extra,
        }
        if self.T is not None:
            r["T_ee_cam" if self.wrist else "T_base_cam"] = np.round(self.T, 10).tolist()
        if self.K is not None:
            r["K"] = np.round(self.K, 6).tolist()
            r["focal_px"] = float(self.K[0, 0])
        if not self.ok:
            r["message"] = self.message
        return r


@dataclass
class EpisodeCalibration:
    episode: int
    source_id: str
    cameras: dict[str, CameraCalibration]
    scale: float | None = None
    attempts: list[dict] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0
    # the reconstruction the result came from: (camera, step) -> T_cam_world (SfM units), for measurements
    sfm_poses: dict[tuple[str, int], np.ndarray] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.cameras.values())

    def failures(self) -> list[str]:
        return [
            str(EpisodeError(f"{self.episode} ({self.source_id})", n, c.message))
            for n, c in self.cameras.items()
            if not c.ok
        ]


def _constant_K(ep, cam: str) -> np.ndarray:
    K = np.asarray(ep.cameras[cam].K, dtype=np.float64)
    if np.abs(K - K[0]).max() > 1e-6:
        raise EpisodeError(
            f"{ep.index} ({ep.source_id})",
            f"cameras/{cam}/K",
            "constant intrinsics over the episode (a zooming camera cannot be calibrated here)",
        )
    return K[0]


def _initial_K(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Start for an unknown focal length: the store's K if sane, else f = 1.2 max(W, H) at the centre."""
    K = np.array(K, dtype=np.float64, copy=True)
    if not (np.isfinite(K).all() and K[0, 0] > 0 and geometry.in_image(K[:2, 2], width, height)):
        K = np.array(
            [
                [1.2 * max(width, height), 0, (width - 1) / 2.0],
                [0, 1.2 * max(width, height), (height - 1) / 2.0],
                [0, 0, 1.0],
            ]
        )
    K[1, 1] = K[0, 0]
    return K


def visible_fraction(K, T_base_cam, p_base, width, height) -> float:
    """Fraction of base-frame points (N,3) in front of the camera and inside the image (``geometry.visible``)."""
    return float(geometry.visible(K, T_base_cam, p_base, width, height).mean())


def _mean_pose(Ts: list[np.ndarray]) -> tuple[np.ndarray, float, float]:
    """Chordal mean of rigid poses and the largest deviation from it (degrees, millimetres)."""
    Ts = np.stack(Ts)
    R = handeye.project_so3(Ts[:, :3, :3].sum(axis=0))
    t = Ts[:, :3, 3].mean(axis=0)
    dev_deg = float(np.degrees(geometry.rotation_angle(np.broadcast_to(R, Ts[:, :3, :3].shape), Ts[:, :3, :3])).max())
    dev_mm = float(np.linalg.norm(Ts[:, :3, 3] - t, axis=1).max() * 1000.0)
    return geometry.make_pose(R, t), dev_deg, dev_mm


def calibrate_episode(ep, opts: Options, log: Callable[[str], None] | None = None) -> EpisodeCalibration:
    """Calibrate ``opts.wrist`` and ``opts.fixed`` cameras of one EpisodeView (see the module docstring)."""
    t_start = time.perf_counter()
    say = log or (lambda msg: None)
    eid = f"{ep.index} ({ep.source_id})"
    names = list(ep.cameras)
    for c in ([opts.wrist] if opts.wrist else []) + list(opts.fixed):
        if c not in names:
            raise E2DataError(f"episode {eid}: no camera {c!r}; cameras: {', '.join(names)}")
    if opts.wrist and opts.wrist in opts.fixed:
        raise E2DataError(f"camera {opts.wrist!r} is given both as --wrist and as --fixed")
    if opts.intrinsics not in ("known", "estimate"):
        raise E2DataError(f"--intrinsics {opts.intrinsics!r}: expected known or estimate")
    if opts.wrist_mount not in ("known", "estimate"):
        raise E2DataError(f"--wrist-mount {opts.wrist_mount!r}: expected known or estimate")
    g = opts.gates
    ee = np.asarray(ep.ee_pose, dtype=np.float64)
    estimate = opts.intrinsics == "estimate"
    out = EpisodeCalibration(ep.index, ep.source_id, {})
    Ks = {c: _constant_K(ep, c) for c in ([opts.wrist] if opts.wrist else []) + list(opts.fixed)}
    he, model, wrist_fail = None, None, None
    mount_known = opts.wrist_mount == "known"

    if opts.wrist:
        wcam = ep.cameras[opts.wrist]
        sel = frames.select_wrist(ee, opts.frames)
        if mount_known and not wcam.calibrated:
            wrist_fail = (
                "--wrist-mount known needs a calibrated wrist camera in the store (its calibrated flag is False)"
            )
        elif not mount_known:
            spread = handeye.rotation_diversity_deg(ee[sel])
            wrist_fail = gates.trajectory(spread, g)
        if wrist_fail is None:
            he, model, wrist_fail = _reconstruct(ep, opts, sel, Ks, out, say)
            out.sfm_poses = {} if model is None else dict(model.T_cam_world)
        if not mount_known:
            if wrist_fail is None:
                steps = sorted(s for c, s in model.T_cam_world if c == opts.wrist)
                out.cameras[opts.wrist] = CameraCalibration(
                    opts.wrist,
                    True,
                    True,
                    T=he.X,
                    K=model.K[opts.wrist],
                    focal_estimated=estimate,
                    method=METHOD_SFM,
                    residual_rot_deg=he.rot_rms_deg,
                    residual_trans_mm=he.trans_rms_mm,
                    reproj_px=model.reproj_px,
                    frames=steps,
                    extra={
                        "scale_m_per_unit": he.scale,
                        "mount_std_mm": he.t_X_std_mm,
                        "registered": f"{len(steps)}/{len(sel)}",
                        "seed": model.seed,
                    },
                )
            else:
                out.cameras[opts.wrist] = CameraCalibration(opts.wrist, True, False, wrist_fail, method=METHOD_SFM)
        out.scale = None if he is None else he.scale

    for c in opts.fixed:
        cam = ep.cameras[c]
        res = None
        if opts.wrist:
            if wrist_fail is None:
                res = _fixed_from_model(c, cam, model, he, Ks[c], ee, estimate, mount_known, opts)
            else:
                res = CameraCalibration(c, False, False, f"needs the wrist reconstruction, which failed: {wrist_fail}")
        if (res is None or not res.ok) and c in opts.detections:
            say(f"{c}: PnP of the end-effector detections")
            res = _fixed_from_pnp(c, cam, Ks[c], ee, np.asarray(opts.detections[c], dtype=np.float64), estimate, g, eid)
        if res is None:
            res = CameraCalibration(
                c,
                False,
                False,
                "a fixed camera needs --wrist (joint reconstruction) or "
                "2D end-effector detections (--detections or --detector) to be calibrated",
            )
        out.cameras[c] = res
    out.seconds = time.perf_counter() - t_start
    return out


def _reconstruct(ep, opts: Options, sel, Ks, out: EpisodeCalibration, say):
    """Database, mapping (with retries, or the focal sweep) and the hand-eye solve. Returns (he, model, failure)."""
    from . import focal, sfm

    g = opts.gates
    estimate = opts.intrinsics == "estimate"
    mount_known = opts.wrist_mount == "known"
    wrist = opts.wrist
    wcam = ep.cameras[wrist]
    ee = np.asarray(ep.ee_pose, dtype=np.float64)
    T = len(ee)
    t0 = time.perf_counter()
    wimgs = [wcam.frame(int(s)) for s in sel]
    mask = sfm.static_mask(np.stack(wimgs))
    Kw = _initial_K(Ks[wrist], wcam.width, wcam.height) if estimate else Ks[wrist]
    cameras = {wrist: sfm.SfmCamera(wrist, Kw, wcam.width, wcam.height, wrist=True, mask=mask, known=not estimate)}
    views = [sfm.SfmView(wrist, int(s), im) for s, im in zip(sel, wimgs)]
    for c in opts.fixed:
        cam = ep.cameras[c]
        Kc = _initial_K(Ks[c], cam.width, cam.height) if estimate else Ks[c]
        cameras[c] = sfm.SfmCamera(c, Kc, cam.width, cam.height, known=not estimate)
        views += [sfm.SfmView(c, int(s), cam.frame(int(s))) for s in frames.select_fixed(T, opts.fixed_frames)]
    out.timings["read"] = time.perf_counter() - t0

    def evaluate(model):
        if model is None:
            return None
        steps = sorted(s for c, s in model.T_cam_world if c == wrist)
        if len(steps) < 3:
            return None
        Tcw = np.stack([model.T_cam_world[(wrist, s)] for s in steps])
        if mount_known:
            return handeye.known_mount(np.asarray(wcam.pose, dtype=np.float64)[steps], Tcw)
        return handeye.solve(ee[steps], Tcw)

    def judge(model, he):
        if model is None or he is None:
            return "SfM reconstructed nothing usable (too few matches between the wrist frames)"
        n_reg = sum(1 for c, _ in model.T_cam_world if c == wrist)
        return gates.registered(n_reg, len(sel), g) or gates.handeye(he, g, mount_estimated=not mount_known)

    with tempfile.TemporaryDirectory(prefix="e2data-calib-", dir=opts.workdir) as tmp:
        say(f"features and matches ({len(views)} images)")
        db = sfm.Database(tmp, cameras, views)
        out.timings.update(db.timings)
        t0 = time.perf_counter()
        best = None
        refine_fixed = tuple(opts.fixed) if estimate else ()
        if estimate:
            say("focal sweep")
            fe = focal.estimate(
                db, wrist, wcam.width, evaluate, seed=opts.seed, refine_others=refine_fixed, progress=say
            )
            fail = judge(fe.model, fe.handeye)
            out.attempts.append(
                {
                    "seed": opts.seed,
                    "focal_sweep": [[round(f, 2), s] for f, s in fe.sweep],
                    "focal_px": fe.focal,
                    "failure": fail,
                }
            )
            best = (fe.model, fe.handeye, fail)
        else:
            for seed, angle in ((opts.seed, 16.0), (opts.seed + 1, 16.0), (opts.seed + 2, 8.0)):
                say(f"mapping (seed {seed}, init angle {angle:g})")
                model = db.map(seed=seed, init_min_tri_angle=angle, refine=refine_fixed)
                he = evaluate(model)
                fail = judge(model, he)
                out.attempts.append(
                    {
                        "seed": seed,
                        "init_min_tri_angle": angle,
                        "failure": fail,
                        "score": None if he is None else he.score(),
                        "registered": 0 if model is None else len(model.T_cam_world),
                    }
                )
                if best is None or (he is not None and (best[1] is None or he.score() < best[1].score())):
                    best = (model, he, fail)
                if fail is None:
                    best = (model, he, fail)
                    break
                if not _broken(model, he, len(sel), wrist, g):
                    break  # a consistent model with a too-large residual: another seed gives the same
        out.timings["map"] = time.perf_counter() - t0
    model, he, fail = best
    return he, model, fail


def _broken(model, he, n_sel: int, wrist: str, g: Gates) -> bool:
    """The failure signature of a broken reconstruction (worth a retry with another seed): nothing or too
    little registered, a non-positive scale, or a residual far beyond any systematic error."""
    if model is None or he is None:
        return True
    n_reg = sum(1 for c, _ in model.T_cam_world if c == wrist)
    return n_reg < g.min_registered * n_sel or not he.scale > 0 or he.rot_rms_deg > BROKEN_ROT_DEG


def _fixed_from_model(c, cam, model, he, K_store, ee, estimate, mount_known, opts: Options) -> CameraCalibration:
    g = opts.gates
    views = sorted((s, Tcw) for (cc, s), Tcw in model.T_cam_world.items() if cc == c)
    n_frames = len(frames.select_fixed(len(ee), opts.fixed_frames))
    if not views:
        return CameraCalibration(c, False, False, gates.fixed_views(0, n_frames, 0, 0, 0, g))
    T_mean, dev_deg, dev_mm = _mean_pose([he.T_base_cam(Tcw) for _, Tcw in views])
    points = min(model.observations[(c, s)] for s, _ in views)
    fail = gates.fixed_views(len(views), n_frames, points, dev_deg, dev_mm, g)
    K = model.K.get(c, K_store)
    if fail is None:
        fail = gates.visible(visible_fraction(K, T_mean, ee[:, :3, 3], cam.width, cam.height), g)
    return CameraCalibration(
        c,
        False,
        fail is None,
        fail or "",
        T=T_mean,
        K=K,
        focal_estimated=estimate,
        method=METHOD_SFM_KNOWN if mount_known else METHOD_SFM,
        residual_rot_deg=he.rot_rms_deg,
        residual_trans_mm=he.trans_rms_mm,
        reproj_px=model.reproj_px,
        frames=[s for s, _ in views],
        extra={"frame_spread_deg": dev_deg, "frame_spread_mm": dev_mm, "points": points},
    )


def _fixed_from_pnp(c, cam, K_store, ee, uv, estimate, g: Gates, eid) -> CameraCalibration:
    from . import pnp

    if uv.shape != (len(ee), 2):
        raise EpisodeError(
            eid, f"detections/{c}", f"shape ({len(ee)}, 2) (one end-effector pixel per step), got {uv.shape}"
        )
    r = pnp.calibrate_fixed(
        ee[:, :3, 3], uv, None if estimate else K_store, cam.width, cam.height, reproj_px=max(2.0, 2 * g.max_pnp_px)
    )
    n_det = int(np.isfinite(uv).all(axis=1).sum())
    if r is None:
        fail = (
            gates.pnp(0, n_det, float("inf"), pnp.track_spread(ee[np.isfinite(uv).all(axis=1), :3, 3]), g)
            or "PnP found no pose consistent with the detections"
        )
        return CameraCalibration(c, False, False, fail, method=METHOD_PNP)
    fail = gates.pnp(r.inliers, r.detections, r.rms_px, r.track_spread_m, g, r.std_deg, r.std_mm)
    if fail is None and estimate:
        fail = gates.focal_estimated(float(r.K[0, 0]), cam.width, None, g)
    if fail is None:
        fail = gates.visible(visible_fraction(r.K, r.T_base_cam, ee[:, :3, 3], cam.width, cam.height), g)
    return CameraCalibration(
        c,
        False,
        fail is None,
        fail or "",
        T=r.T_base_cam,
        K=r.K,
        focal_estimated=estimate,
        method=METHOD_PNP,
        reproj_px=r.rms_px,
        frames=r.steps,
        extra={
            "inliers": r.inliers,
            "detections": r.detections,
            "track_spread_m": r.track_spread_m,
            "std_deg": r.std_deg,
            "std_mm": r.std_mm,
        },
    )


def provenance(opts: Options) -> dict:
    return {"e2data_version": __version__, "options": opts.as_dict(), "seed": opts.seed}
