"""The custom source (your own robot's recordings and a spec): its options (read by ``converters/custom.py``)
and its ``e2data convert custom`` command."""

from __future__ import annotations

from dataclasses import dataclass

from .options import Options, Source, option


@dataclass(frozen=True)
class CustomOptions(Options):
    """Options of the custom converter: input (the folder of episode folders), spec (a robot spec YAML or a
    shipped spec name), instruction (overrides the spec's language for every episode)."""

    input: str = option(
        "",
        short="-i",
        required=True,
        help="Folder holding the episode folders (and the calibration files the spec names).",
    )
    spec: str = option(
        "",
        required=True,
        help="Robot spec YAML mapping your files onto the store, or a shipped spec name (ur5_robotiq). "
        "See docs/sources/custom.md.",
    )
    instruction: str | None = option(
        None,
        help="Use this instruction for every episode instead of the spec's language source.",
        show_default=False,
    )


SOURCE = Source(
    "custom",
    converter="e2data.converters.custom:CustomConverter",
    options=CustomOptions,
    extra="custom",
    example="e2data convert custom --input recordings/ --spec ur5_robotiq --out store.zarr  "
    "(ur5_robotiq is the shipped UR5 + Robotiq spec; pass your own robot.yaml for any other robot)",
    help="""Convert your own robot's recordings (HDF5 or NPZ per episode; images as arrays, image files or video)
    using a declarative spec: which key holds the end-effector pose and in which convention and units, the
    gripper range and direction, timestamps, language, and per camera a calibration file (OpenCV/ROS
    camera_info YAML with T_base_cam or T_ee_cam). Distorted cameras are undistorted to a pinhole.

    A wrong or incomplete spec stops with one line naming the key and what was expected.
    """,
)
