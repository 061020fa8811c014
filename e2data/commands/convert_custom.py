"""`e2data convert custom`."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert


@convert.command(
    "custom",
    "e2data convert custom --input recordings/ --spec ur5_robotiq --out store.zarr  "
    "(ur5_robotiq is the shipped UR5 + Robotiq spec; pass your own robot.yaml for any other robot)",
)
def custom(
    common: convert.Common,
    input: Annotated[
        str,
        typer.Option(
            "--input", "-i", help="Folder holding the episode folders (and the calibration files the spec names)."
        ),
    ],
    spec: Annotated[
        str,
        typer.Option(
            "--spec",
            help="Robot spec YAML mapping your files onto the store, or a shipped spec name (ur5_robotiq). See docs/sources/custom.md.",
        ),
    ],
    instruction: Annotated[
        str | None,
        typer.Option(
            "--instruction",
            help="Use this instruction for every episode instead of the spec's language source.",
            show_default=False,
        ),
    ] = None,
):
    """Convert your own robot's recordings (HDF5 or NPZ per episode; images as arrays, image files or video)
    using a declarative spec: which key holds the end-effector pose and in which convention and units, the
    gripper range and direction, timestamps, language, and per camera a calibration file (OpenCV/ROS
    camera_info YAML with T_base_cam or T_ee_cam). Distorted cameras are undistorted to a pinhole.

    A wrong or incomplete spec stops with one line naming the key and what was expected.
    """
    convert.run_common("custom", dict(input=input, spec=spec, instruction=instruction), common)
