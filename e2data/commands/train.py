"""`e2data train`: train the camera-relative diffusion policy on one or more stores."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import json_option, out, progress_callback, split_list, user_errors
from .flags import refusal
from .selection import WhereOpt

EXAMPLE = (
    "Example: e2data train --store store.zarr --out runs/reach --steps 3000 --batch-size 32 "
    "--cameras corner,corner2,gripperPOV --action-space ours --loader-workers 2 | "
    "e2data train --store s.zarr --out runs/reach-tuned --init runs/reach --steps 500 "
    "--cameras corner,corner2,gripperPOV "
    "(fine-tune the first run on another store)"
)


def register(app: typer.Typer) -> None:
    app.command("train", epilog=EXAMPLE)(train)


@user_errors
def train(
    store: Annotated[
        list[str] | None,
        typer.Option(
            "--store",
            "-s",
            help="Store path (repeat, or comma-separate, for a mixture) \\[default: $E2DATA_STORE, then ./store.zarr].",
            show_default=False,
        ),
    ] = None,
    out_dir: Annotated[
        str, typer.Option("--out", "-o", help="Run directory (checkpoint last.pt, metrics.csv, config.json).")
    ] = "runs/policy",
    weights: Annotated[
        str | None,
        typer.Option(
            "--weights", help="Mixture weights, one per store, e.g. 10,1,1 \\[default: equal].", show_default=False
        ),
    ] = None,
    steps: Annotated[
        int, typer.Option("--steps", min=1, help="Total optimiser steps (with --resume: the new total).")
    ] = 2000,
    batch_size: Annotated[int, typer.Option("--batch-size", min=1, help="Samples per step.")] = 32,
    lr: Annotated[float, typer.Option("--lr", min=0.0, help="AdamW learning rate (after warm-up).")] = 3e-4,
    warmup: Annotated[int, typer.Option("--warmup", min=0, help="Linear learning-rate warm-up steps.")] = 200,
    lr_schedule: Annotated[
        str, typer.Option("--lr-schedule", help="After warm-up: constant | cosine (down to 0 at --steps).")
    ] = "constant",
    horizon: Annotated[int, typer.Option("--horizon", min=1, help="Future steps predicted per chunk.")] = 16,
    cameras: Annotated[
        str | None,
        typer.Option(
            "--cameras",
            help="Comma-separated camera names, in order \\[default: every camera of the first episode].",
            show_default=False,
        ),
    ] = None,
    max_cameras: Annotated[
        int,
        typer.Option(
            "--max-cameras", min=1, help="Cameras per sample when --cameras is not given (padded with masks)."
        ),
    ] = 3,
    image_size: Annotated[
        int, typer.Option("--image-size", min=16, help="Images are resized (aspect kept, padded) to this square size.")
    ] = 96,
    action_space: Annotated[
        str,
        typer.Option(
            "--action-space", help="ours (camera-relative, decoded with D_r) | ee | be | ce (the paper's baselines)."
        ),
    ] = "ours",
    resume: Annotated[
        bool,
        typer.Option(
            "--resume", help="Continue the run in --out from its last checkpoint (the same run, up to --steps)."
        ),
    ] = False,
    init: Annotated[
        str | None,
        typer.Option(
            "--init",
            help="Start a new run in --out from the weights of this run directory (or checkpoint), with a fresh "
            "optimiser and schedule and that run's target normalisation; its image size, cameras per sample, "
            "horizon, action space and --mask-robot must be this run's (fine-tuning a pretrained run).",
            show_default=False,
        ),
    ] = None,
    mask_robot: Annotated[
        str,
        typer.Option(
            "--mask-robot",
            help="Fill the robot's pixels of every image with mid grey, from each camera's stored robot_mask "
            "(before any resize): none | arm (links, mount, base; the gripper stays visible) | robot (arm and "
            "gripper). Every training camera needs masks (convert with --robot-mask); eval renders them live.",
        ),
    ] = "none",
    device: Annotated[str, typer.Option("--device", help="cpu or cuda.")] = "cpu",
    workers: Annotated[
        int, typer.Option("--loader-workers", min=0, help="Data-loading worker processes (0 = in this process).")
    ] = 0,
    steps_per_episode: Annotated[
        int,
        typer.Option(
            "--steps-per-episode",
            min=1,
            help="Draw this many consecutive training samples from one episode (each step stays equally likely; "
            "a loader worker reads one episode per that many samples: for stores much larger than its "
            "128-episode cache).",
        ),
    ] = 1,
    threads: Annotated[int, typer.Option("--threads", min=0, help="Torch CPU threads (0 = torch's default).")] = 0,
    precision: Annotated[
        str, typer.Option("--precision", help="auto (bf16/fp16 on CUDA, fp32 on CPU) | fp32 | bf16 | fp16.")
    ] = "auto",
    hidden: Annotated[int, typer.Option("--hidden", min=8, help="Model width.")] = 128,
    val_fraction: Annotated[
        float, typer.Option("--val-fraction", help="Fraction of episodes held out for validation.")
    ] = 0.1,
    val_every: Annotated[int, typer.Option("--val-every", min=1, help="Validate every N steps.")] = 250,
    checkpoint_every: Annotated[
        int, typer.Option("--checkpoint-every", min=1, help="Write last.pt every N steps.")
    ] = 500,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the split, the sampler and the noise.")] = 0,
    encoder_checkpoint: Annotated[
        str | None,
        typer.Option(
            "--encoder-checkpoint",
            help="Local file with pretrained image-encoder weights (an e2data checkpoint or a state dict).",
            show_default=False,
        ),
    ] = None,
    freeze_encoder: Annotated[bool, typer.Option("--freeze-encoder", help="Do not train the image encoder.")] = False,
    success_only: Annotated[bool, typer.Option("--success-only", help="Train only on successful episodes.")] = False,
    where: WhereOpt = None,
    include_uncalibrated: Annotated[
        bool,
        typer.Option(
            "--include-uncalibrated",
            help="Also train on uncalibrated cameras, with their placeholder poses (the identity: targets in the "
            "base frame, not the camera frame) \\[default: skip them].",
        ),
    ] = False,
    split: Annotated[
        str | None,
        typer.Option(
            "--split",
            help="Train on this part (train, val or test) of the store's named split (`e2data split`) and "
            "validate on its val part, instead of --val-fraction.",
            show_default=False,
        ),
    ] = None,
    as_json: json_option("Print the summary as JSON.") = False,
    retired_workers: refusal("train", "--workers") = None,
):
    """Train a small camera-relative diffusion policy (CNN + transformer, DDPM 100 / DDIM 20) on the store.

    Targets are the store's camera-frame chunks (\\[t, rot6d, gripper], reference camera random per sample);
    --action-space ee/be/ce trains the paper's baselines from the same poses. Uncalibrated cameras are
    skipped (the summary counts them) unless --include-uncalibrated. Targets are standardised with
    the store's stored statistics (`e2data stats`) when they describe exactly the training episodes and
    options (the summary says which), else with statistics computed from training draws. Writes runs/x/last.pt, which
    `e2data eval metaworld --checkpoint runs/x` evaluates, and runs/x/metrics.csv for plots. --init runs/pre
    fine-tunes a pretrained run on new stores (a new run: fresh optimiser, the pretrained normalisation);
    --resume continues the same run.
    """
    import json
    import math

    from ..learning.dataset import DataConfig
    from ..learning.policy import PolicyConfig
    from ..learning.train import TrainConfig
    from ..learning.train import train as run
    from ..store.reader import default_store_path

    stores = [s for item in store for s in split_list(item)] if store else [default_store_path()]
    w = None
    if weights:
        try:
            w = [float(x) for x in split_list(weights)]
        except ValueError:
            from ..errors import E2DataError

            raise E2DataError(f"--weights {weights!r}: expected comma-separated numbers, e.g. 10,1,1") from None
    data = DataConfig(
        stores=stores,
        weights=w,
        cameras=split_list(cameras) or None,
        max_cameras=max_cameras,
        image_size=image_size,
        horizon=horizon,
        action_space=action_space,
        val_fraction=val_fraction,
        seed=seed,
        success_only=success_only,
        split=split,
        where=where,
        include_uncalibrated=include_uncalibrated,
        steps_per_episode=steps_per_episode,
        mask_robot=mask_robot,
    )
    pol = PolicyConfig(hidden=hidden)
    cfg = TrainConfig(
        out=out_dir,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        warmup=warmup,
        lr_schedule=lr_schedule,
        device=device,
        workers=workers,
        threads=threads,
        precision=precision,
        seed=seed,
        val_every=val_every,
        checkpoint_every=checkpoint_every,
        encoder_checkpoint=encoder_checkpoint,
        freeze_encoder=freeze_encoder,
        init=init,
    )
    with progress_callback("training") as progress:
        r = run(data, pol, cfg, resume=resume, progress=progress)
    checkpoint = f"{r.out}/last.pt"
    if as_json:

        def finite(x):  # strict JSON has no NaN
            return x if x is not None and math.isfinite(x) else None

        print(
            json.dumps(
                {
                    "step": r.step,
                    "loss": finite(r.loss),
                    "val_loss": finite(r.val_loss),
                    "val_skipped": r.val_skipped,
                    "seconds": round(r.seconds, 2),
                    "out": r.out,
                    "checkpoint": checkpoint,
                    "normalisation": r.normalisation,
                    "uncalibrated_skipped": r.uncalibrated,
                },
                indent=2,
            )
        )
        return
    val = "" if r.val_loss is None else f", val loss {r.val_loss:.4f}"
    val += f", no validation ({r.val_skipped})" if r.val_skipped else ""
    out.print(
        f"trained to step {r.step}: loss {r.loss:.4f}{val} in {r.seconds:.0f} s -> {checkpoint}",
        highlight=False,
        markup=False,
    )
    out.print(f"target normalisation: {r.normalisation}", highlight=False, markup=False)
    skipped = r.uncalibrated
    if skipped["cameras"]:  # uncalibrated cameras (calibration in force) are left out unless --include-uncalibrated
        out.print(
            "skipped uncalibrated cameras: "
            + ", ".join(f"{c} in {n} episodes" for c, n in skipped["cameras"].items())
            + f"; {skipped['episodes']} episodes ({skipped['samples']} samples) had no calibrated camera "
            "(e2data calibrate, or --include-uncalibrated)",
            highlight=False,
            markup=False,
        )
