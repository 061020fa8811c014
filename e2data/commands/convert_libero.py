"""`e2data convert libero`."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert
from .common import MAX_RENDER_SIZE, split_list


@convert.command(
    "libero",
    "e2data convert libero --input libero_spatial/ --suite libero_spatial "
    "--out store.zarr --size 256 --cameras agentview,robot0_eye_in_hand  (no simulator: add --no-sim)",
)
def libero(
    common: convert.Common,
    input: Annotated[
        str,
        typer.Option("--input", "-i", help="A LIBERO <TASK>_demo.hdf5 file or a folder of them.", show_default=False),
    ] = "",
    suite: Annotated[
        str | None,
        typer.Option(
            "--suite",
            help="libero_spatial, libero_object, libero_goal, libero_10 or libero_90 \\[default: search all].",
            show_default=False,
        ),
    ] = None,
    size: Annotated[
        int, typer.Option("--size", min=16, max=MAX_RENDER_SIZE, help="Render size in pixels (square) for the replay.")
    ] = 256,
    cameras: Annotated[
        str, typer.Option("--cameras", help="Comma-separated camera names.")
    ] = "agentview,robot0_eye_in_hand",
    keep_noops: Annotated[
        bool,
        typer.Option(
            "--keep-noops", help="Keep no-op actions (||a[:6]|| < 1e-4, gripper unchanged) instead of skipping them."
        ),
    ] = False,
    keep_failures: Annotated[
        bool,
        typer.Option("--keep-failures", help="Keep demos whose replay does not succeed (stored with success=false)."),
    ] = False,
    mode: Annotated[
        str,
        typer.Option(
            "--mode",
            help="sim: replay in the LIBERO simulator (calibrated cameras); direct: read the HDF5 only (cameras uncalibrated).",
        ),
    ] = "sim",
    no_sim: Annotated[bool, typer.Option("--no-sim", help="Same as --mode direct.")] = False,
    max_state_error: Annotated[
        float | None,
        typer.Option(
            "--max-state-error",
            help="Drop demos whose replayed qpos leaves the recorded states by more than this (m / rad) \\[default: report only].",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option("--seed", help="env.seed() before every reset (fixes the fixture placements).")
    ] = 0,
    settle_steps: Annotated[
        int, typer.Option("--settle-steps", min=0, help="No-op steps (gripper open) after setting the initial state.")
    ] = 10,
):
    """Regenerate LIBERO demonstrations in the simulator and store them with camera calibration.

    Per demo: seed, reset, set the recorded initial state, settle, replay the actions without no-ops, keep
    it if the task succeeds after the last action. Records both cameras (flipped upright), K from fovy,
    camera poses in OpenCV axes every step, the grip-site pose, gripper openness measured and commanded, the
    commanded pose of each OSC delta action, the instruction and the seed. Prints the demos dropped and
    why, the replay's state error and its throughput. --no-sim converts the files' own frames instead
    (no simulator, cameras uncalibrated).
    """
    from ..errors import E2DataError

    if no_sim:
        if mode not in ("sim", "direct"):
            raise E2DataError(f"--mode {mode!r}: expected sim or direct")
        mode = "direct"
    if not input:
        raise E2DataError("--input is required: a LIBERO *_demo.hdf5 file or a folder of them")
    options = dict(
        input=input,
        suite=suite,
        size=size,
        cameras=split_list(cameras),
        mode=mode,
        keep_noops=keep_noops,
        keep_failures=keep_failures,
        max_state_error=max_state_error,
        seed=seed,
        settle_steps=settle_steps,
    )
    # Demos that fail or drift on replay are dropped by the converter (reported with the reason).
    convert.run_common("libero", options, common)
