"""Quality gates: a calibration is written only when every check of its camera passes.

SfM can return a broken model that still has sub-pixel reprojection error (every image registered, a
mirrored or collapsed scale); only the robot's poses expose it. So each camera is judged by what the robot
sees: the hand-eye residuals (degrees, millimetres), a positive scale, the fraction of wrist frames
registered, the observability of the mount (rotation about two axes), and for fixed cameras the
agreement of their frames, the 3D points they see and whether the end-effector projects into them.

Pooled PnP of a fixed camera over many episodes (``pool.py``) adds: a systematic error of the detections
cannot move the camera much, every episode's detections agree with the group's pose (a camera that moved
shows there), the estimated focal length is well determined, and a focal length taken as known is not
contradicted by the detections.

Each check returns ``None`` (pass) or one sentence saying what was measured and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Gates:
    """Thresholds. Defaults suit simulation and well-synchronised real data with known intrinsics;
    loosen ``max_rot_deg``/``max_trans_mm`` for real data with timing jitter."""

    min_registered: float = 0.8  # fraction of selected wrist frames in the model
    max_rot_deg: float = 0.5  # hand-eye residual RMS, degrees
    max_trans_mm: float = 5.0  # hand-eye residual RMS, millimetres
    min_rotation_deg: float = 3.0  # second-axis RMS spread of the end-effector orientation
    max_mount_std_mm: float = 5.0  # 1-sigma uncertainty of the mount translation
    min_fixed_points: int = 30  # 3D points a fixed view must see
    max_fixed_spread_deg: float = 0.5  # disagreement between frames of one fixed camera
    max_fixed_spread_mm: float = 10.0
    min_visible: float = 0.5  # fraction of steps the end-effector projects inside a fixed camera
    max_pnp_px: float = 3.0  # PnP reprojection RMS, pixels
    min_pnp_points: int = 12
    min_track_spread_m: float = 0.01  # second-axis RMS spread of the end-effector track for PnP
    max_pnp_std_deg: float = 0.5  # 1-sigma PnP uncertainty of the camera rotation
    max_pnp_std_mm: float = 10.0  # 1-sigma PnP uncertainty of the camera position
    max_bias: float = 2.0  # pooled PnP: an affine distortion of the detections may move the camera this many
    # times the 1-sigma allowed (max_pnp_std_deg / max_pnp_std_mm)
    max_episode_px: float = 3.0  # pooled PnP: median reprojection error of one episode's detections
    max_focal_std: float = 0.02  # estimated focal length: relative 1-sigma uncertainty
    max_focal_disagree: float = 0.02  # known K: the focal length the detections prefer may differ this much


def trajectory(rot_spread_deg: tuple[float, float], gates: Gates) -> str | None:
    """Hand-eye needs rotation about two non-parallel axes (pure translation leaves the mount unobservable)."""
    if rot_spread_deg[1] < gates.min_rotation_deg:
        return (
            f"degenerate trajectory: the end-effector orientation spreads {rot_spread_deg[0]:.1f} and "
            f"{rot_spread_deg[1]:.1f} deg (RMS) about its two main axes; the wrist mount needs >= "
            f"{gates.min_rotation_deg:g} deg about two non-parallel axes (pure translation cannot "
            "calibrate it: use an episode with rotation, or --wrist-mount known)"
        )
    return None


def registered(n_reg: int, n_sel: int, gates: Gates) -> str | None:
    if n_sel == 0 or n_reg / n_sel < gates.min_registered:
        return (
            f"only {n_reg} of {n_sel} wrist frames registered in the SfM model, expected >= "
            f"{gates.min_registered:.0%} (weak texture, motion blur or too little overlap between frames)"
        )
    return None


def handeye(he, gates: Gates, mount_estimated: bool = True) -> str | None:
    if not np.isfinite(he.scale) or he.scale <= 0:
        return (
            f"the SfM model is broken (scale {he.scale:.3g} m/unit, expected > 0): a mirrored or collapsed "
            "reconstruction"
        )
    if he.rot_rms_deg > gates.max_rot_deg or he.trans_rms_mm > gates.max_trans_mm:
        return (
            f"hand-eye residual {he.rot_rms_deg:.2f} deg / {he.trans_rms_mm:.1f} mm RMS, expected <= "
            f"{gates.max_rot_deg:g} deg / {gates.max_trans_mm:g} mm (wrong intrinsics, a broken model, "
            "or images out of sync with the robot poses)"
        )
    if mount_estimated and not he.t_X_std_mm <= gates.max_mount_std_mm:
        return (
            f"the wrist mount is poorly observable (translation 1-sigma {he.t_X_std_mm:.1f} mm, expected <= "
            f"{gates.max_mount_std_mm:g} mm): the trajectory needs more rotation about two axes"
        )
    return None


def fixed_views(
    n_views: int, n_frames: int, points: int, spread_deg: float, spread_mm: float, gates: Gates
) -> str | None:
    if n_views == 0:
        return (
            f"shares no view with the wrist camera: none of its {n_frames} frames registered in the wrist "
            "reconstruction (give 2D end-effector detections with --detections to calibrate it by PnP)"
        )
    if points < gates.min_fixed_points:
        return f"its frames see only {points} reconstructed points, expected >= {gates.min_fixed_points}"
    if spread_deg > gates.max_fixed_spread_deg or spread_mm > gates.max_fixed_spread_mm:
        return (
            f"its {n_views} frames disagree by {spread_deg:.2f} deg / {spread_mm:.1f} mm, expected <= "
            f"{gates.max_fixed_spread_deg:g} deg / {gates.max_fixed_spread_mm:g} mm (is the camera really fixed?)"
        )
    return None


def visible(frac: float, gates: Gates) -> str | None:
    if frac < gates.min_visible:
        return (
            f"with the recovered pose the end-effector projects inside the image in {frac:.0%} of steps, "
            f"expected >= {gates.min_visible:.0%}"
        )
    return None


def pnp(
    n_inliers: int,
    n_detections: int,
    rms_px: float,
    track_spread_m: float,
    gates: Gates,
    std_deg: float = 0.0,
    std_mm: float = 0.0,
) -> str | None:
    if n_detections < gates.min_pnp_points:
        return f"only {n_detections} end-effector detections, expected >= {gates.min_pnp_points}"
    if track_spread_m < gates.min_track_spread_m:
        return (
            f"the end-effector track is nearly a line ({track_spread_m * 100:.1f} cm RMS off its main axis, "
            f"expected >= {gates.min_track_spread_m * 100:g} cm): the camera's rotation about it is unobservable"
        )
    if n_inliers < max(gates.min_pnp_points, n_detections // 2):
        return f"PnP kept {n_inliers} of {n_detections} detections as inliers, expected at least half"
    if rms_px > gates.max_pnp_px:
        return f"PnP reprojection error {rms_px:.2f} px RMS, expected <= {gates.max_pnp_px:g} px"
    if not (std_deg <= gates.max_pnp_std_deg and std_mm <= gates.max_pnp_std_mm):
        return (
            f"PnP is poorly conditioned: 1-sigma uncertainty {std_deg:.2f} deg / {std_mm:.0f} mm, expected <= "
            f"{gates.max_pnp_std_deg:g} deg / {gates.max_pnp_std_mm:g} mm (the end-effector track covers too "
            "little of the image or of the depth range: use a longer, wider track or a higher image resolution)"
        )
    return None


def distortion(
    bias_deg: float, bias_mm: float, amplitude_px: float, g: Gates, scale: float | None = None
) -> str | None:
    """Pooled PnP: a systematic (affine) error of ``amplitude_px`` in the detections (their scale about the
    track's centre off by ``scale``, relative, where larger) must not move the camera by more than
    ``max_bias`` times the 1-sigma gate."""
    lim_deg, lim_mm = g.max_bias * g.max_pnp_std_deg, g.max_bias * g.max_pnp_std_mm
    if bias_deg <= lim_deg and bias_mm <= lim_mm:
        return None
    also = f", or a {scale:.1%} scale error of each track" if scale else ""
    return (
        f"a systematic error of {amplitude_px:.2f} px in the detections (a shift, scale or shear of the track, as "
        f"large as the detector's measured error{also}) would move the camera by up to {bias_deg:.2f} deg / "
        f"{bias_mm:.0f} mm, expected <= {lim_deg:g} deg / {lim_mm:g} mm (the pooled track covers too little of "
        "the image: more varied episodes, or a higher image resolution)"
    )


def episode_agrees(median_px: float, inlier_fraction: float, n: int, group: str, n_episodes: int, g: Gates):
    """One episode of a pooled group: its detections must reproject close to the group's pose."""
    if median_px <= g.max_episode_px and inlier_fraction >= 0.5:
        return None
    return (
        f"its {n} detections reproject {median_px:.1f} px (median) from the pose of its group {group!r} "
        f"({n_episodes} episodes), expected <= {g.max_episode_px:g} px: did the camera move? Left uncalibrated "
        "(give it a group of its own with --group-by)"
    )


def focal_estimated(focal_px: float, width: int, std_rel: float | None, g: Gates) -> str | None:
    """An estimated focal length: a plausible field of view, and determined to ``max_focal_std``."""
    hfov = float(np.degrees(2 * np.arctan2(width / 2.0, focal_px)))
    if not 10.0 <= hfov <= 160.0:
        return f"the estimated focal length {focal_px:.3g} px means a {hfov:.1f} deg field of view, expected 10-160 deg"
    if std_rel is not None and not std_rel <= g.max_focal_std:
        return (
            f"the focal length is poorly determined ({focal_px:.1f} px, 1-sigma {std_rel:.1%}, expected <= "
            f"{g.max_focal_std:.0%}): the detections need a wider spread in depth"
        )
    return None


def focal_agrees(f_store: float, f_free: float, std_rel: float, g: Gates) -> str | None:
    """``--intrinsics known``: the focal length the detections prefer (``f_free``, 1-sigma ``std_rel``) must
    not contradict the store's: a difference beyond ``max_focal_disagree`` and 3 sigma refuses the camera."""
    dev = f_free / f_store - 1.0
    if abs(dev) > g.max_focal_disagree and abs(dev) > 3.0 * std_rel:
        return (
            f"the detections contradict the store's focal length: they fit {f_free:.1f} px ({dev:+.1%}, 1-sigma "
            f"{std_rel:.1%}) where K says {f_store:.1f} px (use --intrinsics estimate, or fix K)"
        )
    return None
