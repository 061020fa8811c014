"""Quality gates: a calibration is written only when every check of its camera passes.

SfM can return a broken model that still has sub-pixel reprojection error (every image registered, a
mirrored or collapsed scale); only the robot's poses expose it. So each camera is judged by what the robot
sees: the hand-eye residuals (degrees, millimetres), a positive scale, the fraction of wrist frames
registered, the observability of the mount (rotation about two axes), and for fixed cameras the
agreement of their frames, the 3D points they see and whether the end-effector projects into them.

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
