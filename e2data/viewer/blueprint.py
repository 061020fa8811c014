"""Default rerun layouts, so a recording opens arranged without the user placing panels.

Episode: left, the 3D base-frame view (cameras as frustums with their images, end-effector axes, paths)
over the episode text; right, one 2D view per camera (image + projected end-effector and decoded targets),
tabs of plots (gripper, each camera's targets, how much of the horizon is in view) and the per-step checks.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from . import paths as P


def episode_blueprint(cameras: list[str], has_targets: bool = True) -> rrb.Blueprint:
    cams = [rrb.Spatial2DView(origin=P.camera(c), name=c) for c in cameras]
    plots = [rrb.TimeSeriesView(origin=f"{P.PLOTS}/gripper", name="gripper openness (0 closed, 1 open)")]
    if has_targets:
        for c in cameras:
            plots.append(rrb.Vertical(
                rrb.TimeSeriesView(origin=P.targets_plot(c, "translation"), name=f"{c}: target t (m, camera axes)"),
                rrb.TimeSeriesView(contents=[P.targets_plot(c, "rotation"), P.targets_plot(c, "gripper")],
                                   name=f"{c}: target rot6d, gripper"),
                name=f"targets {c}"))
    plots.append(rrb.TimeSeriesView(origin=f"{P.PLOTS}/visible", name="in view (EE 0/1, fraction of targets)"))
    plots.append(rrb.TimeSeriesView(origin=f"{P.PLOTS}/checks", name="failing checks per step"))
    left = rrb.Vertical(
        rrb.Spatial3DView(origin=P.WORLD, name="3D (base frame)"),
        rrb.TextDocumentView(origin=P.INFO, name="episode"),
        row_shares=[3, 1])
    right = rrb.Vertical(
        rrb.Grid(*cams, name="cameras") if len(cams) > 1 else cams[0],
        rrb.Tabs(*plots, name="plots"),
        rrb.StateTimelineView(origin=P.CHECKS, name="checks (per step)"),
        row_shares=[3, 2, 1.2])
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1, 1.2]), collapse_panels=False)


def store_blueprint(cameras: list[str]) -> rrb.Blueprint:
    cams = [rrb.Spatial2DView(origin=P.camera(c), name=f"{c} (step 0)") for c in cameras]
    left = rrb.Vertical(
        rrb.Spatial3DView(origin=P.WORLD, name="3D: cameras and paths per episode"),
        rrb.TextDocumentView(origin="store_info", name="store"),
        row_shares=[3, 1])
    right = rrb.Vertical(
        *([rrb.Grid(*cams, name="cameras")] if cams else []),
        rrb.TimeSeriesView(origin=P.STORE_PLOTS, name="per episode"),
        rrb.TextDocumentView(origin=P.INFO, name="episode"),
        row_shares=[3, 2, 1] if cams else [2, 1])
    return rrb.Blueprint(rrb.Horizontal(left, right), collapse_panels=False)
