"""`e2data convert lerobot`."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert


@convert.command(
    "lerobot",
    "e2data convert lerobot --input ~/.cache/huggingface/lerobot/HuggingFaceVLA/libero --spec libero_lerobot "
    "--out store.zarr  (shipped specs: libero_lerobot, droid_lerobot, e2data_export; or your own map.yaml)",
)
def lerobot(
    common: convert.Common,
    input: Annotated[
        str, typer.Option("--input", "-i", help="The LeRobot dataset folder (holding meta/info.json), v3.0 or v2.1.")
    ],
    spec: Annotated[
        str,
        typer.Option(
            "--spec",
            help="Spec YAML mapping the dataset's features onto the store, or a shipped spec name "
            "(libero_lerobot, droid_lerobot, e2data_export). See docs/sources/lerobot.md.",
        ),
    ],
    calibration: Annotated[
        str | None,
        typer.Option(
            "--calibration",
            help="Folder of camera_info YAML files (<camera>.yaml, or as the spec names them).",
            show_default=False,
        ),
    ] = None,
    instruction: Annotated[
        str | None,
        typer.Option(
            "--instruction",
            help="Use this instruction for every episode instead of the spec's language source.",
            show_default=False,
        ),
    ] = None,
):
    """Convert a LeRobot dataset (v3.0; v2.1 too) read directly with pyarrow and PyAV: a spec in the vocabulary
    of convert custom says which feature is the end-effector pose (format, units), the gripper and its range,
    the joints, which video or image features are which cameras, and where their geometry comes from
    (per-frame features, calibration files, or uncalibrated for e2data calibrate). Frames are decoded once and
    stored as JPEG at --jpeg-quality; K is given at the stored size.
    """
    convert.run_common(
        "lerobot", dict(input=input, spec=spec, calibration=calibration, instruction=instruction), common
    )
