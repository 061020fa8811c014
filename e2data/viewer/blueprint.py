"""Default rerun layouts, so a recording opens arranged without the user placing panels.

Episode: left, the 3D base-frame view (cameras as frustums with their images, end-effector axes, paths)
over the episode text; right, one 2D view per camera (image + projected end-effector and decoded targets),
tabs of plots (gripper, each camera's targets, how much of the horizon is in view) and the per-step checks.
"""

from __future__ import annotations

import numpy as np
import rerun.blueprint as rrb

from . import paths


def scene_eye(ep, cameras) -> tuple[np.ndarray, np.ndarray]:
    """A 3D eye (position, look target; base frame, metres) that sees the end-effector path and the fixed
    cameras: it looks at their centre from behind the fixed cameras, raised, far enough for all of them."""
    pos = np.asarray(ep.ee_pose)[:, :3, 3]
    fixed = [np.asarray(ep.cameras[c].pose)[0, :3, 3] for c in cameras if not ep.cameras[c].wrist]
    pts = np.concatenate([pos] + ([np.stack(fixed)] if fixed else []))
    target = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    d = np.mean(np.stack(fixed), axis=0) - target if fixed else np.array([1.0, -1.0, 0.0])
    d[2] = 0.0
    d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else np.array([1.0, 0.0, 0.0])
    d = d + np.array([0.0, 0.0, 0.6])
    radius = max(float(np.max(np.linalg.norm(pts - target, axis=1))), 0.2)
    return target + d / np.linalg.norm(d) * 2.2 * radius, target


def episode_blueprint(cameras: list[str], has_targets: bool = True, eye=None) -> rrb.Blueprint:
    """``eye``: (position, look target) of the 3D view, e.g. from ``scene_eye``; None lets rerun choose."""
    cams = [rrb.Spatial2DView(origin=paths.camera(c), name=c) for c in cameras]
    plots = [rrb.TimeSeriesView(origin=f"{paths.PLOTS}/gripper", name="gripper openness (0 closed, 1 open)")]
    if has_targets:
        for c in cameras:
            plots.append(
                rrb.Vertical(
                    rrb.TimeSeriesView(
                        origin=paths.targets_plot(c, "translation"), name=f"{c}: target t (m, camera axes)"
                    ),
                    rrb.TimeSeriesView(
                        contents=[paths.targets_plot(c, "rotation"), paths.targets_plot(c, "gripper")],
                        name=f"{c}: target rot6d, gripper",
                    ),
                    name=f"targets {c}",
                )
            )
    plots.append(rrb.TimeSeriesView(origin=f"{paths.PLOTS}/visible", name="in view (EE 0/1, fraction of targets)"))
    plots.append(rrb.TimeSeriesView(origin=f"{paths.PLOTS}/checks", name="failing checks per step"))
    left = rrb.Vertical(
        rrb.Spatial3DView(
            origin=paths.WORLD,
            name="3D (base frame)",
            eye_controls=None
            if eye is None
            else rrb.EyeControls3D(
                position=[float(x) for x in eye[0]], look_target=[float(x) for x in eye[1]], eye_up=[0.0, 0.0, 1.0]
            ),
        ),
        rrb.TextDocumentView(origin=paths.INFO, name="episode"),
        row_shares=[3, 1],
    )
    right = rrb.Vertical(
        rrb.Grid(*cams, name="cameras") if len(cams) > 1 else cams[0],
        rrb.Tabs(*plots, name="plots"),
        rrb.StateTimelineView(origin=paths.CHECKS, name="checks (per step)"),
        row_shares=[3, 2, 1.2],
    )
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1, 1.2]), *_panels("step"))


def store_blueprint(cameras: list[str]) -> rrb.Blueprint:
    cams = [rrb.Spatial2DView(origin=paths.camera(c), name=f"{c} (step 0)") for c in cameras]
    left = rrb.Vertical(
        rrb.Spatial3DView(origin=paths.WORLD, name="3D: cameras and paths per episode"),
        rrb.TextDocumentView(origin="store_info", name="store"),
        row_shares=[3, 1],
    )
    right = rrb.Vertical(
        *([rrb.Grid(*cams, name="cameras")] if cams else []),
        rrb.TimeSeriesView(origin=paths.STORE_PLOTS, name="per episode"),
        rrb.TextDocumentView(origin=paths.INFO, name="episode"),
        row_shares=[3, 2, 1] if cams else [2, 1],
    )
    return rrb.Blueprint(rrb.Horizontal(left, right), *_panels("episode"))


def _panels(timeline: str) -> list:
    """Room for the views: the blueprint tree and the selection panel start collapsed, the time panel shows
    its play bar on ``timeline``."""
    return [
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=timeline, play_state="paused"),
    ]
