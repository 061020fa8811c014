"""`e2data convert custom`."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from . import convert as C
from .common import user_errors


@C.app.command("custom", epilog="Example: e2data convert custom --input recordings/ --spec ur5_robotiq --out store.zarr  "
                                "(ur5_robotiq is the shipped UR5 + Robotiq spec; pass your own robot.yaml for any other robot)")
@user_errors
def custom(
    input: Annotated[str, typer.Option("--input", "-i", help="Folder holding the episode folders (and the calibration files the spec names).")],
    spec: Annotated[str, typer.Option("--spec", help="Robot spec YAML mapping your files onto the store, or a shipped spec name (ur5_robotiq). See docs/custom.md.")],
    out: C.OutOpt = "store.zarr",
    instruction: Annotated[Optional[str], typer.Option("--instruction", help="Use this instruction for every episode instead of the spec's language source.", show_default=False)] = None,
    episodes: C.EpisodesOpt = None,
    shard: C.ShardOpt = None,
    workers: C.WorkersOpt = 1,
    scheduler: C.SchedulerOpt = None,
    strict: C.StrictOpt = False,
    success_only: C.SuccessOnlyOpt = False,
    image_format: C.FormatOpt = "jpeg",
    jpeg_quality: C.QualityOpt = 95,
    horizon: C.HorizonOpt = 32,
    stride: C.StrideOpt = 1,
):
    """Convert your own robot's recordings (HDF5 or NPZ per episode; images as arrays, image files or video)
    using a declarative spec: which key holds the end-effector pose and in which convention and units, the
    gripper range and direction, timestamps, language, and per camera a calibration file (OpenCV/ROS
    camera_info YAML with T_base_cam or T_ee_cam). Distorted cameras are undistorted to a pinhole.

    A wrong or incomplete spec stops with one line naming the key and what was expected.
    """
    C.run("custom", dict(input=input, spec=spec, instruction=instruction), out, episodes, shard, workers, scheduler,
          strict, success_only, image_format, jpeg_quality, horizon, stride)
