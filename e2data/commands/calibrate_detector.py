"""`e2data calibrate detector train`: learn an end-effector detector from calibrated stores, for
`calibrate run --fixed ... --detector` (its sub-app is added to `calibrate` by ``commands/calibrate.py``)."""

from __future__ import annotations

from typing import Annotated

import typer

from ..calibration.detector_train import COORD_WEIGHT
from .common import JsonOpt, out, print_json, progress_bar, split_list, user_errors
from .selection import WhereOpt, selected

app = typer.Typer(
    name="detector",
    help="Train an end-effector detector on calibrated stores, for `calibrate run --fixed ... --detector`.\n\n"
    "Example: e2data calibrate detector train --store sim.zarr --out det.pt",
    no_args_is_help=True,
    context_settings={"help_option_names": ["-h", "--help"]},
)


@app.command(
    "train",
    epilog="Example: e2data calibrate detector train --store a.zarr --store b.zarr --out det.pt  (then e2data "
    "calibrate run --store c.zarr --episodes 0:20 --fixed front --detector det.pt --group-by task --write)",
)
@user_errors
def detector_train(
    stores: Annotated[
        list[str],
        typer.Option(
            "--store", "-s", help="A calibrated store to learn from (repeat for several).", show_default=False
        ),
    ],
    out_path: Annotated[str, typer.Option("--out", "-o", help="Checkpoint to write (weights + JSON config).")],
    cameras: Annotated[
        str | None,
        typer.Option(
            "--cameras", help="Fixed cameras to learn from, comma-separated \\[default: every fixed, calibrated one]."
        ),
    ] = None,
    where: WhereOpt = None,
    size: Annotated[
        int, typer.Option("--image-size", min=32, max=512, help="Network input size (px, a multiple of 16).")
    ] = 96,
    steps: Annotated[int, typer.Option("--steps", min=1, help="Training steps (batches).")] = 1500,
    batch_size: Annotated[int, typer.Option("--batch-size", min=1, help="Frames per batch.")] = 32,
    frames_per_episode: Annotated[
        int, typer.Option("--frames-per-episode", min=1, help="Frames per episode and camera, evenly spaced.")
    ] = 60,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the initialisation, batches and augmentation.")] = 0,
    coord_weight: Annotated[
        float,
        typer.Option(
            "--coord-weight",
            min=0.0,
            help="Weight of the L1 loss on the refined peak (input px) next to the heatmap's cross-entropy "
            "(0.5 gave lower pose errors at 128 and 192 px on Meta-world: docs/calibrate.md).",
        ),
    ] = COORD_WEIGHT,
    threads: Annotated[
        int | None, typer.Option("--threads", min=1, help="torch CPU threads \\[default: torch's].", show_default=False)
    ] = None,
    as_json: JsonOpt = False,
):
    """Learn to find the end-effector point in fixed-camera images from calibrated stores: labels are the stored
    end-effector position projected through each frame's stored K and T_base_cam (only where it is in front of
    the camera, inside the image and, where a robot mask is stored, not occluded). A check refuses a camera whose
    stored calibration puts the labels where the images do not show the end-effector. A small heatmap network
    is trained with colour, blur, noise and framing augmentation; every 6th episode is held out and its pixel
    error reported. The checkpoint holds weights and a JSON config only (loaded weights-only)."""
    from ..calibration import detector as det_mod
    from ..calibration.detector_train import TrainOptions, train
    from ..errors import E2DataError
    from ..store.reader import open_store

    if size % 16:
        raise E2DataError(f"--image-size {size}: expected a multiple of 16")
    for p in stores:
        open_store(p)  # a missing or unreadable store is one line before any work
    opts = TrainOptions(
        stores=list(stores),
        cameras=split_list(cameras) or None,
        size=size,
        steps=steps,
        batch=batch_size,
        seed=seed,
        frames_per_episode=frames_per_episode,
        threads=threads,
        coord_weight=coord_weight,
        where=where,
    )
    with progress_bar() as bar:
        task = bar.add_task("gathering labelled frames", total=steps)
        det, summary = train(
            opts,
            lambda n, text: bar.update(task, advance=n, description=text),
            (lambda st: selected(st, where)) if where else None,
        )
    det_mod.save(out_path, det.cfg, det.model)
    summary["out"] = out_path
    if as_json:
        print_json(summary)
        return
    from rich.table import Table

    t = Table(title=f"end-effector detector {out_path}")
    for col in ("store", "camera", "episodes", "label check"):
        t.add_column(col)
    for c in summary["label_checks"]:
        t.add_row(
            c["store"], c["camera"], str(c["episodes"]), f"{c['method']}: {c['score']:.0%} (chance {c['chance']:.0%})"
        )
    out.print(t)
    v = summary["validation"]
    held = (
        f"held-out episodes: median {v['median_px']:.2f} px, 90th percentile {v['p90_px']:.2f} px over "
        f"{v['visible']} frames"
        + (f", track scale {v['track_scale']:+.1%}" if v.get("track_scale") is not None else "")
        if v.get("median_px") is not None
        else "no held-out episodes (fewer than 6)"
    )
    out.print(f"{out_path}: {summary['train_frames']} training frames, {steps} steps; {held}")
