"""One fixed camera shared by a group of episodes, calibrated by PnP of all their end-effector detections.

A camera that did not move between episodes (one scene, one lab setup) sees many end-effector tracks; one
track is short and often nearly a line, the pooled tracks cover the workspace. Per group and camera:

1. every episode's detections ``uv`` (T,2) px (NaN = none) are paired with the end-effector points (the origin
   of ``T_base_ee``, base frame, metres) and pooled;
2. RANSAC PnP (``pnp.calibrate_fixed``; with ``estimate`` a focal sweep first), then a soft-L1 refinement of
   the inliers (``pnp.refine``; the focal length free with ``estimate``), repeated on the detections within 3
   robust sigmas of the refined pose (``_solve``): RANSAC's threshold lets through wrong detections a few px
   off that a detector makes in some frames;
3. each episode's detections are reprojected through the group's pose: an episode whose median error exceeds
   ``Gates.max_episode_px`` (or with fewer than half its detections within the RANSAC threshold) does not
   belong to the pose (the camera moved, or the detections are wrong) and is set aside; the group is solved
   again from the episodes that agree until none changes side (at most ``MAX_ROUNDS`` times). The set-aside
   episodes are reported one line each and left uncalibrated (they are not split into groups of their own:
   give them one with ``--group-by``). When the group's pose fails a gate, no episode of it is calibrated;
   with ``fit_scale`` (``--fit-track-scale``) the scale error of every track about its own mean that the
   agreeing episodes' detections show (``pnp.track_scale_fit``) is then taken out and the group solved again;
4. the 1-sigma uncertainty: the larger of the Jacobian's (independent pixel noise of the residual RMS) and a
   block jackknife's (``pnp.block_jackknife``: episodes left out in turn, or stretches of steps with fewer than
   ``BLOCKS_MIN`` episodes; and tasks left out in turn where the group holds ``TASK_BLOCKS_MIN`` or more and
   not one episode each), because a detector's error is shared within an episode and within a task, and the
   Jacobian alone then promises far more than the pooled detections hold;
5. the sensitivity to a systematic error (``pnp.distortion_sensitivity``): how far an affine distortion of the
   detections by the error they may share (a detector's held-out median error, at least ``BIAS_MIN_PX``, and
   at least the median reprojection error of the group's own inliers: a detector is often worse on a scene
   it never saw than on its held-out episodes) would move the camera, and how far every episode's track
   scaled about its own middle would: by the detector's held-out track scale error, or by the one the
   group's detections show (``pnp.track_scale_fit``, beyond ``SCALE_SIGMAS`` of its 1-sigma), where larger.
   The 1-sigma of 4. shrinks with every detection added; a detector's bias does not, and on a short or
   distant track it dominates;
6. the gates of ``gates.py`` on the pooled result (count, track spread, inlier share, reprojection RMS, 1-sigma
   uncertainty of rotation and position, the distortion sensitivity, the focal length: well determined when
   estimated, not contradicted by the detections when taken as known), then per episode whether the
   end-effector projects into the image.

Output: T_base_cam (camera -> base, OpenCV axes, metres) and K (px) per group, applied to every agreeing
episode. Episodes are identified by their store index.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import geometry
from . import gates, pnp
from .gates import Gates

METHOD_POOLED = "pooled pnp of end-effector detections"
MAX_ROUNDS = 4
BIAS_MIN_PX = 0.25  # smallest systematic detection error assumed by the distortion gate
SCALE_SIGMAS = 2.0  # the group's own track scale error counts beyond this many of its 1-sigma
FIT_SCALE_MAX_STD = 0.01  # ``fit_scale`` takes the fitted scale out only when determined to this 1-sigma
TASK_BLOCKS_MIN = 3  # tasks in a group for the jackknife to leave out one task at a time as well
BLOCKS_MIN = 8  # jackknife blocks: episodes when there are this many, else stretches of steps
ROBUST_ROUNDS = 2  # refinements on the detections near the previous pose (``_solve``)
INLIER_SIGMAS = 3.0  # their threshold, in robust sigmas of the reprojection error ...
MIN_INLIER_PX = 1.0  # ... and at least this many px
MEDIAN_PER_SIGMA = 1.1774  # median length of a 2D isotropic Gaussian error, in sigmas: sqrt(2 ln 2)


@dataclass
class Track:
    """One episode's detections in the camera: ``p_base`` (T,3) m, ``uv`` (T,2) px (NaN = not detected);
    ``task`` the episode's task (its instruction where the source names none)."""

    episode: int
    p_base: np.ndarray
    uv: np.ndarray
    task: str = ""

    @property
    def ok(self) -> np.ndarray:
        return np.isfinite(self.uv).all(axis=1) & np.isfinite(self.p_base).all(axis=1)


@dataclass
class EpisodeFit:
    detections: int
    median_px: float
    inlier_fraction: float
    agrees: bool


@dataclass
class GroupResult:
    """The pooled calibration of one camera in one group. ``message`` says why it failed (``ok`` False);
    ``fits`` has every episode with detections, ``outliers`` the ones set aside (not calibrated)."""

    group: str
    ok: bool
    message: str = ""
    T_base_cam: np.ndarray | None = None
    K: np.ndarray | None = None
    rms_px: float | None = None
    std_deg: float | None = None
    std_mm: float | None = None
    bias_deg: float | None = None
    bias_mm: float | None = None
    systematic_px: float | None = None
    systematic_scale: float | None = None
    track_scale: float | None = None  # the within-track scale error the group's detections show ...
    track_scale_std: float | None = None  # ... and its 1-sigma (``pnp.track_scale_fit``)
    track_scale_removed: float | None = None  # ``fit_scale``: the scale error taken out before that
    focal_std_rel: float | None = None
    focal_check: dict | None = None
    jackknife: list[str] = field(default_factory=list)  # what its blocks left out in turn: episodes, tasks
    inliers: int = 0
    detections: int = 0
    track_spread_m: float = 0.0
    fits: dict[int, EpisodeFit] = field(default_factory=dict)
    outliers: list[int] = field(default_factory=list)
    rounds: int = 0

    def record(self) -> dict:
        """The group's part of each episode's provenance."""
        return {
            "group": self.group,
            "group_episodes": len(self.fits) - len(self.outliers),
            "set_aside": list(self.outliers),
            "inliers": self.inliers,
            "detections": self.detections,
            "track_spread_m": self.track_spread_m,
            "std_deg": self.std_deg,
            "std_mm": self.std_mm,
            "bias_deg": self.bias_deg,
            "bias_mm": self.bias_mm,
            "systematic_px": self.systematic_px,
            "systematic_scale": self.systematic_scale,
            "track_scale": self.track_scale,
            "track_scale_std": self.track_scale_std,
            "track_scale_removed": self.track_scale_removed,
            "focal_std_rel": self.focal_std_rel,
            "focal_check": self.focal_check,
            "jackknife": list(self.jackknife),
        }


def _pooled(tracks: list[Track]):
    obj = np.concatenate([t.p_base[t.ok] for t in tracks]) if tracks else np.zeros((0, 3))
    img = np.concatenate([t.uv[t.ok] for t in tracks]) if tracks else np.zeros((0, 2))
    return obj.astype(np.float64), img.astype(np.float64)


def _solve(tracks: list[Track], K, width, height, estimate: bool, reproj_px: float):
    """RANSAC PnP and the robust refinement of the pooled tracks: (Refined, inlier mask over ``_pooled``'s
    points) or None. The refinement runs ``ROBUST_ROUNDS`` times, each on the detections within
    ``INLIER_SIGMAS`` robust sigmas (at least ``MIN_INLIER_PX``) of the previous pose, with that sigma as the
    soft-L1 scale: a detector's wrong detections (a few px off: another part of the arm, the object in the
    hand) pass RANSAC's threshold, which must allow for the pose of a first, rough solve."""
    import cv2

    obj, img = _pooled(tracks)
    r = pnp.calibrate_fixed(obj, img, None if estimate else K, width, height, reproj_px=reproj_px)
    if r is None or not (np.isfinite(r.K).all() and r.K[0, 0] > 0 and np.isfinite(r.T_base_cam).all()):
        return None  # no pose, or a focal estimate that is no focal length
    T_cam_base = geometry.inv(r.T_base_cam)
    rvec, _ = cv2.Rodrigues(T_cam_base[:3, :3])
    err = _errors(obj, img, r.K, r.T_base_cam)
    inl = err < reproj_px
    if inl.sum() < 6:
        return None
    ref = pnp.refine(obj[inl], img[inl], r.K, rvec, T_cam_base[:3, 3], focal=estimate, scale_px=max(r.rms_px, 0.5))
    for _ in range(ROBUST_ROUNDS):
        err = _errors(obj, img, ref.K, _pose(ref))
        sigma = max(float(np.median(err[inl])) / MEDIAN_PER_SIGMA, 0.05)
        new = err < max(INLIER_SIGMAS * sigma, MIN_INLIER_PX)
        if new.sum() < 6:
            break
        inl = new
        ref = pnp.refine(obj[inl], img[inl], ref.K, ref.rvec, ref.tvec, focal=estimate, scale_px=sigma)
    return ref, inl


def _blocks(tracks: list[Track]) -> np.ndarray:
    """Jackknife blocks of the pooled detections (in ``_pooled`` order): each episode with ``BLOCKS_MIN`` or
    more episodes (a detector's error is shared within an episode), else stretches of consecutive steps,
    about ``BLOCKS_MIN`` in all."""
    n = len(tracks)
    out, k = [], 0
    for t in tracks:
        m = int(t.ok.sum())
        parts = 1 if n >= BLOCKS_MIN else max(1, int(np.ceil(BLOCKS_MIN / n)))
        out.append(k + (np.arange(m) * parts // max(m, 1)))
        k += parts
    return np.concatenate(out) if out else np.zeros(0, int)


def _block_sets(tracks: list[Track]) -> list[np.ndarray]:
    """The jackknife's blockings of the pooled detections (``_pooled`` order): by episode (``_blocks``) and,
    where the group holds ``TASK_BLOCKS_MIN`` or more tasks and some task more than one episode, by task. A
    detector errs alike on the episodes of one task (the same motions, the hand seen alike in the same
    place), which leaving out one episode at a time does not show."""
    sets = [_blocks(tracks)]
    names = sorted({t.task for t in tracks})
    if TASK_BLOCKS_MIN <= len(names) < len(tracks):
        sets.append(np.concatenate([np.full(int(t.ok.sum()), names.index(t.task)) for t in tracks]))
    return sets


def _jackknife(obj, img, sets: list[np.ndarray], ref: pnp.Refined, focal: bool, scale: float):
    """The largest ``pnp.block_jackknife`` 1-sigma over the blockings ``sets`` (rotation deg, centre mm,
    focal relative or None)."""
    out = [pnp.block_jackknife(obj, img, b, ref, focal, scale) for b in sets]
    return max(o[0] for o in out), max(o[1] for o in out), (max(o[2] for o in out) if focal else None)


def _rescaled(t: Track, factor: float) -> Track:
    """``t`` with its detections scaled by ``factor`` about their mean."""
    m = t.uv[t.ok].mean(axis=0)
    return Track(t.episode, t.p_base, m + (t.uv - m) * factor, t.task)


def _errors(obj, img, K, T_base_cam) -> np.ndarray:
    uv, z = geometry.project(K, T_base_cam, obj)
    err = np.linalg.norm(uv - img, axis=1)
    return np.where(z > 0, err, np.inf)


def _pose(ref: pnp.Refined) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(ref.rvec)
    return geometry.inv(geometry.make_pose(R, ref.tvec))


def calibrate_group(
    tracks: list[Track],
    K: np.ndarray,
    width: int,
    height: int,
    estimate: bool,
    g: Gates,
    group: str,
    systematic_px: float | None = None,
    systematic_scale: float | None = None,
    fit_scale: bool = False,
) -> GroupResult:
    """Pooled PnP of one camera over the ``tracks`` of one group (see the module docstring). ``K`` (3,3) px:
    the store's (held with ``estimate`` False; its principal point is not used with ``estimate``, which puts
    it at the image centre). ``systematic_px``: the error the detections may share (a detector's measured
    median error), at least ``BIAS_MIN_PX``; ``systematic_scale``: the relative scale error every episode's
    track may share about its own middle (a detector's measured track scale error; at least what the group's
    detections show beyond ``SCALE_SIGMAS`` of its noise, ``pnp.track_scale_fit``). ``fit_scale``: take
    that shown scale error out of every track (each scaled back about its own mean) and solve again, before
    the uncertainty and the gates (``track_scale_removed``), when it is determined to ``FIT_SCALE_MAX_STD``
    (one short track is not: its scale about its own mean is its distance)."""
    reproj_px = max(2.0, 2 * g.max_pnp_px)
    out = GroupResult(group, False)
    tracks = [t for t in tracks if t.ok.any()]
    kept = [t.episode for t in tracks]
    by_ep = {t.episode: t for t in tracks}
    sol = None
    for rnd in range(MAX_ROUNDS):
        out.rounds = rnd + 1
        obj, img = _pooled([by_ep[e] for e in kept])
        spread = pnp.track_spread(obj)
        solved = list(kept)
        sol = _solve([by_ep[e] for e in kept], K, width, height, estimate, reproj_px) if len(obj) >= 6 else None
        if sol is None:
            out.message = (
                gates.pnp(0, len(obj), float("inf"), spread, g) or "PnP found no pose consistent with the detections"
            )
            out.detections, out.track_spread_m = len(obj), spread
            return out
        T = _pose(sol[0])
        fits = {}
        for t in tracks:
            e = _errors(t.p_base[t.ok], t.uv[t.ok], sol[0].K, T)
            fits[t.episode] = EpisodeFit(int(len(e)), float(np.median(e)), float(np.mean(e < reproj_px)), True)
        n_kept = len(kept)
        for f in fits.values():
            f.agrees = gates.episode_agrees(f.median_px, f.inlier_fraction, f.detections, group, n_kept, g) is None
        new = [t.episode for t in tracks if fits[t.episode].agrees]  # set-aside episodes may come back
        out.fits = fits
        if new == kept or not new:
            break
        kept = new
    kept = [e for e in kept if out.fits[e].agrees]
    out.outliers = [e for e in out.fits if e not in kept]
    if not kept:
        out.message = f"no episode of group {group!r} agrees with a common camera pose (every one set aside)"
        return out
    if kept != solved:  # the rounds ran out with the set still changing: solve the final set
        sol = _solve([by_ep[e] for e in kept], K, width, height, estimate, reproj_px)
        if sol is None:
            out.message = "PnP found no pose consistent with the detections"
            return out
    ref, inl = sol
    episode_of = np.concatenate([np.full(int(by_ep[e].ok.sum()), e) for e in kept])  # of each pooled detection
    if fit_scale:
        obj, img = _pooled([by_ep[e] for e in kept])
        args = (obj[inl], img[inl], episode_of[inl], ref.K, ref.rvec, ref.tvec, max(ref.rms_px, 0.5))
        k0, k0_std = pnp.track_scale_fit(*args)
        if k0_std <= FIT_SCALE_MAX_STD:  # else the tracks cannot tell it from the camera's distance
            for e in kept:
                by_ep[e] = _rescaled(by_ep[e], 1.0 / (1.0 + k0))  # NaN stays NaN: episode_of holds
            sol = _solve([by_ep[e] for e in kept], K, width, height, estimate, reproj_px)
            if sol is None:
                out.message = "PnP found no pose consistent with the detections"
                return out
            ref, inl = sol
            out.track_scale_removed = k0
    n_inl = int(inl.sum())
    obj, img = _pooled([by_ep[e] for e in kept])
    out.T_base_cam, out.K, out.rms_px = _pose(ref), ref.K, ref.rms_px
    sets = [b[inl] for b in _block_sets([by_ep[e] for e in kept])]
    out.jackknife = ["episodes", "tasks"][: len(sets)]
    jk = _jackknife(obj[inl], img[inl], sets, ref, estimate, max(ref.rms_px, 0.5))
    out.std_deg, out.std_mm = max(ref.std_deg, jk[0]), max(ref.std_mm, jk[1])
    out.focal_std_rel = None if not estimate else max(ref.focal_std_rel, jk[2])
    resid = float(np.median(_errors(obj[inl], img[inl], ref.K, out.T_base_cam)))
    amp = out.systematic_px = max(systematic_px or 0.0, BIAS_MIN_PX, resid)  # this group's error, if larger
    k, k_std = pnp.track_scale_fit(obj[inl], img[inl], episode_of[inl], ref.K, ref.rvec, ref.tvec, max(ref.rms_px, 0.5))
    out.track_scale, out.track_scale_std = k, k_std
    shown = abs(k) - SCALE_SIGMAS * k_std if np.isfinite(k_std) else 0.0  # the shrink the group shows, beyond noise
    out.systematic_scale = max(abs(systematic_scale or 0.0), shown, 0.0) or None
    out.bias_deg, out.bias_mm = pnp.distortion_sensitivity(
        obj[inl], ref.K, ref.rvec, ref.tvec, amp, estimate, out.systematic_scale or 0.0, episode_of[inl]
    )
    out.inliers, out.detections, out.track_spread_m = n_inl, len(obj), pnp.track_spread(obj)
    fail = gates.pnp(n_inl, len(obj), ref.rms_px, out.track_spread_m, g, out.std_deg, out.std_mm)
    if fail is None:
        fail = gates.distortion(out.bias_deg, out.bias_mm, amp, g, out.systematic_scale)
    if fail is None and estimate:
        fail = gates.focal_estimated(float(ref.K[0, 0]), width, out.focal_std_rel, g)
    if fail is None and not estimate:
        fail = _focal_check(out, obj[inl], img[inl], sets, ref, g)
    out.ok, out.message = fail is None, fail or ""
    return out


def _focal_check(out: GroupResult, obj, img, sets, ref: pnp.Refined, g: Gates) -> str | None:
    """With K known: refine the inliers ``obj``/``img`` once more with the focal length free and compare
    (``gates.focal_agrees``), its 1-sigma the larger of the Jacobian's and the block jackknife's (blockings
    ``sets`` as ``_block_sets``): a detector's error shared within an episode or a task moves the preferred
    focal length further than independent noise would."""
    scale = max(ref.rms_px, 0.5)
    free = pnp.refine(obj, img, ref.K, ref.rvec, ref.tvec, focal=True, scale_px=scale)
    std = max(free.focal_std_rel, _jackknife(obj, img, sets, free, True, scale)[2])
    f0, f1 = float(ref.K[0, 0]), float(free.K[0, 0])
    out.focal_check = {"store_px": f0, "detections_px": f1, "std_rel": std}
    return gates.focal_agrees(f0, f1, std, g)
