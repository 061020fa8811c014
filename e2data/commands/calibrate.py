"""`e2data calibrate run|list|activate`: metric camera extrinsics (and focal lengths) from the images and the
robot's poses, stored as calibration versions that can be listed and switched."""

from __future__ import annotations

from typing import Annotated

import typer

from . import calibrate_detector
from . import calibrate_run as runs
from .common import JsonOpt, StoreOpt, console, fail, out, print_json, split_list, tagged, user_errors
from .flags import refusal
from .selection import EpisodeListOpt, WhereOpt, selected

app = typer.Typer(
    name="calibrate",
    help="Recover camera extrinsics (and focal lengths) from an episode's images and end-effector poses, and manage "
    "the calibration versions a store keeps.\n\n"
    "Example: e2data calibrate run --store store.zarr --episodes 12 --wrist wrist_cam --fixed front,side --write",
    no_args_is_help=True,
    context_settings={"help_option_names": ["-h", "--help"]},
)


app.add_typer(calibrate_detector.app, name="detector")


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="calibrate")


@app.command(
    "run",
    epilog="Example: e2data calibrate run --store store.zarr --episodes 12 --wrist wrist_cam "
    "--fixed front,side --write  (then `e2data info` shows the calibration in force and `e2data validate` checks it)",
)
@user_errors
def run(
    store: StoreOpt = None,
    episodes: EpisodeListOpt = None,
    where: WhereOpt = None,
    wrist: Annotated[
        str | None,
        typer.Option(
            "--wrist",
            help="The wrist camera (moves with the hand): its mount T_ee_cam is estimated.",
            show_default=False,
        ),
    ] = None,
    fixed: Annotated[
        str | None,
        typer.Option(
            "--fixed",
            help="Fixed cameras, comma-separated: T_base_cam from the joint reconstruction with the wrist frames "
            "(or PnP of --detections / --detector).",
            show_default=False,
        ),
    ] = None,
    intrinsics: Annotated[
        str,
        typer.Option(
            "--intrinsics", help="known: use the store's K; estimate: estimate focal lengths (principal point kept)."
        ),
    ] = "known",
    wrist_mount: Annotated[
        str,
        typer.Option(
            "--wrist-mount",
            help="estimate: solve the wrist mount; known: trust the stored wrist poses and calibrate only "
            "--fixed cameras.",
        ),
    ] = "estimate",
    frames: Annotated[
        int,
        typer.Option("--frames", min=3, help="Wrist frames per episode, spaced along the motion (rotation weighted)."),
    ] = 40,
    fixed_frames: Annotated[
        int,
        typer.Option("--fixed-frames", min=1, max=5, help="Frames of each fixed camera put into the reconstruction."),
    ] = 2,
    detections: Annotated[
        str | None,
        typer.Option(
            "--detections",
            help="An .npz of 2D end-effector tracks, arrays '<camera>' or '<episode>/<camera>' of shape (T,2) px "
            "(NaN = unseen), for PnP of fixed cameras.",
            show_default=False,
        ),
    ] = None,
    detector: Annotated[
        str | None,
        typer.Option(
            "--detector",
            help="An end-effector detector (e2data calibrate detector train) that finds the end-effector in every "
            "frame of the --fixed cameras, for PnP.",
            show_default=False,
        ),
    ] = None,
    min_confidence: Annotated[
        float,
        typer.Option(
            "--min-confidence", min=0.0, max=1.0, help="With --detector: drop detections less confident than this."
        ),
    ] = 0.5,
    group_by: Annotated[
        str | None,
        typer.Option(
            "--group-by",
            help="SQL expression over the episode table (see `e2data episodes --help`), e.g. meta_scene: the "
            "episodes with one value share each fixed camera, solved once from all their detections "
            "\\[default: each episode alone].",
            show_default=False,
        ),
    ] = None,
    fit_track_scale: Annotated[
        bool,
        typer.Option(
            "--fit-track-scale",
            help="Pooled PnP: fit one scale of every episode's detected track about its own middle beside the pose "
            "and take it out (a detector that reads an unseen arm's tracks a few per cent small places the "
            "camera too far back; see docs/calibrate.md for where it helps).",
        ),
    ] = False,
    write: Annotated[
        bool,
        typer.Option(
            "--write",
            help="Store the result as a new calibration version (the previous one is kept) and recompute targets.",
        ),
    ] = False,
    compare: Annotated[
        bool, typer.Option("--compare", help="Report the error against the calibration in force in the store.")
    ] = False,
    seed: Annotated[
        int, typer.Option("--seed", help="Random seed of the reconstruction (retries use seed+1, seed+2).")
    ] = 0,
    max_residual_deg: Annotated[
        float, typer.Option("--max-residual-deg", min=0, help="Gate: hand-eye rotation residual RMS (degrees).")
    ] = 0.5,
    max_residual_mm: Annotated[
        float, typer.Option("--max-residual-mm", min=0, help="Gate: hand-eye translation residual RMS (millimetres).")
    ] = 5.0,
    max_std_deg: Annotated[
        float,
        typer.Option(
            "--max-std-deg",
            min=0,
            help="Gate: 1-sigma uncertainty of a fixed camera's rotation from PnP (degrees); a systematic "
            "detection error may move it twice as far.",
        ),
    ] = 0.5,
    max_std_mm: Annotated[
        float,
        typer.Option(
            "--max-std-mm", min=0, help="Gate: 1-sigma uncertainty of a fixed camera's position from PnP (mm)."
        ),
    ] = 10.0,
    as_json: JsonOpt = False,
    retired_episode: refusal("calibrate run", "--episode") = None,
):
    """Recover metric camera extrinsics from an episode's images and the end-effector poses: one COLMAP
    reconstruction per selected episode (wrist frames plus a few frames of each fixed camera), then a scale-aware
    hand-eye solve for the wrist mount T_ee_cam, the SfM-to-base transform and the metric scale; fixed
    cameras follow as T_base_cam. Quality gates reject broken models, wrong focal lengths and degenerate
    (pure translation) trajectories; rejected cameras are reported and never written. With --write the
    calibrated cameras' targets are recomputed from the new poses and become valid (an uncalibrated camera's
    targets are masked until then; `e2data validate` counts the cameras still uncalibrated).

    Fixed cameras without --wrist are solved by PnP of end-effector detections (--detections, or --detector
    on every frame) pooled over each --group-by group: RANSAC, a robust refinement, the gates; episodes whose
    detections disagree with their group's pose (a camera that moved) are reported and left uncalibrated.

    Exit status: 0 all requested cameras calibrated; 3 some failed (the rest written with --write); 1 none.
    """
    from dataclasses import replace

    from ..calibration.episode import Options, provenance
    from ..calibration.gates import Gates
    from ..errors import E2DataError
    from ..store import calibrations
    from ..store.reader import default_store_path, open_store

    path = default_store_path(store)
    if episodes is None and where is None:
        raise E2DataError("give --episodes 12 (or 0:100: each episode is calibrated separately) and/or --where SQL")
    fixed_cams = tuple(split_list(fixed))
    if not wrist and not fixed_cams:
        raise E2DataError("nothing to calibrate: give --wrist <camera> and/or --fixed <camera,...>")
    if intrinsics not in ("known", "estimate"):
        raise E2DataError(f"--intrinsics {intrinsics!r}: expected known or estimate")
    if wrist_mount not in ("known", "estimate"):
        raise E2DataError(f"--wrist-mount {wrist_mount!r}: expected known or estimate")
    if detector and detections:
        raise E2DataError("give --detections (given tracks) or --detector (detect them), not both")
    if group_by and wrist:
        raise E2DataError("--group-by pools fixed-camera detections; calibrate --wrist episodes one at a time")
    if (detector or group_by or fit_track_scale) and not fixed_cams:
        raise E2DataError(
            "--detector, --group-by and --fit-track-scale calibrate --fixed cameras: name them with --fixed"
        )
    if fit_track_scale and wrist:
        raise E2DataError("--fit-track-scale is for pooled fixed cameras; calibrate --wrist episodes without it")
    det = None
    if detector:
        from ..calibration import detector as det_mod

        det = det_mod.load(detector)
    s = open_store(path)
    idx = selected(s, where, episodes)  # the shared selection (e2data episodes --where / --episodes)
    if not idx:
        raise E2DataError(f"--episodes {episodes!r} / --where {where!r} selects no episode of the {len(s)} in {path}")
    base = Options(
        wrist=wrist,
        fixed=fixed_cams,
        intrinsics=intrinsics,
        wrist_mount=wrist_mount,
        frames=frames,
        fixed_frames=fixed_frames,
        seed=seed,
        gates=replace(
            Gates(),
            max_rot_deg=max_residual_deg,
            max_trans_mm=max_residual_mm,
            max_pnp_std_deg=max_std_deg,
            max_pnp_std_mm=max_std_mm,
        ),
        group_by=group_by,
        fit_track_scale=fit_track_scale,
        detector=detector,
        min_confidence=min_confidence if detector else None,
    )
    if wrist:
        dets = runs.load_detections(detections)
        if det is not None:
            dets.update(runs.detect(s, idx, fixed_cams, det, min_confidence))
        results, to_write, failures, n_skipped = runs.run_episodes(s, idx, base, dets)
    else:
        from ..calibration.groups import tracks_source

        tracks = tracks_source(runs.load_detections(detections), det, min_confidence)
        results, to_write, failures, n_skipped = runs.run_groups(
            s, idx, base, runs.group_episodes(s, idx, group_by), tracks, det.systematic if det is not None else None
        )
    report = runs.report(results, compare)
    version = None
    if write and to_write:
        prov = {
            **provenance(base),
            "method": "e2data calibrate (COLMAP SfM + scale-aware hand-eye; PnP fallback)"
            if wrist
            else "e2data calibrate (pooled PnP of end-effector detections)",
            "results": report,
        }
        version = calibrations.write_version(path, to_write, prov)
    if as_json:
        print_json({"store": path, "written": version, "results": report})
    else:
        out.print(runs.table(path, report))
    for f in failures:
        tagged("rejected", "yellow", f)
    say = console if as_json else out  # keep stdout pure JSON with --json
    if version:
        say.print(
            f"{path}: wrote calibration {version} ({sum(len(g) for _, g in to_write)} camera(s) in "
            f"{len(to_write)} episode(s)); it is now in force"
        )
    elif write:
        say.print(f"{path}: nothing written (no camera passed the quality gates)")
    n_cams = sum(len(r.cameras) for _, r in results) + n_skipped
    n_ok = sum(c.ok for _, r in results for c in r.cameras.values())
    if n_ok == 0:
        fail(f"no camera could be calibrated ({n_cams} rejected, listed above)")
    if failures:
        console.print(
            f"{n_cams - n_ok} of {n_cams} camera calibrations rejected (listed above); the rest "
            + ("were written." if write else "passed.")
        )
        raise typer.Exit(3)


@app.command("list", epilog="Example: e2data calibrate list --store store.zarr --json")
@user_errors
def list_versions(store: StoreOpt = None, as_json: JsonOpt = False):
    """List the store's calibration versions (none is ever deleted) and which one is in force."""
    from rich.table import Table

    from ..store import calibrations
    from ..store.layout import open_root
    from ..store.reader import default_store_path

    path = default_store_path(store)
    rows = calibrations.list_versions(open_root(path))
    if as_json:
        print_json(rows)
        return
    if not rows:
        out.print(f"{path}: no calibration versions (the source calibration is in force)")
        return
    t = Table(title=f"calibration versions of {path}")
    for col in ("version", "created", "parent", "episodes", "cameras", "in force"):
        t.add_column(col)
    for r in rows:
        t.add_row(
            r["name"],
            str(r["created"]),
            str(r["parent"] or "source"),
            str(r["episodes"]),
            ", ".join(r["cameras"]),
            "yes" if r["in_force"] else "",
        )
    out.print(t)


@app.command("activate", epilog="Example: e2data calibrate activate v001 --store store.zarr  (or `activate source`)")
@user_errors
def activate(
    version: Annotated[
        str,
        typer.Argument(
            help="A version listed by `e2data calibrate list` (e.g. v001), or 'source' for the converter's "
            "calibration.",
            show_default=False,
        ),
    ],
    store: StoreOpt = None,
    as_json: JsonOpt = False,
):
    """Put a stored calibration version (or 'source') in force; the store serves its poses, K and targets."""
    from ..store import calibrations
    from ..store.reader import default_store_path

    path = default_store_path(store)
    calibrations.set_in_force(path, version)
    if as_json:
        print_json({"store": path, "in_force": version})
    else:
        out.print(f"{path}: calibration in force: {version}")
