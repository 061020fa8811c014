"""The RLDS source (any RLDS dataset and a spec): its options (read by ``converters/rlds.py``) and its
``e2data convert rlds`` command (whose ``--inspect`` is in ``commands/convert_rlds.py``)."""

from __future__ import annotations

from dataclasses import dataclass

from .options import Options, Source, option


@dataclass(frozen=True)
class RldsOptions(Options):
    """Options of the RLDS converter: input (a TFDS version directory, its dataset directory, or a data_dir
    holding one dataset; local or gs://), spec (a YAML path or a shipped name), split. ``inspect`` is the
    command's: print the dataset's features and a spec skeleton instead of converting."""

    input: str = option(
        "",
        short="-i",
        required=True,
        help="RLDS dataset directory (TFDS version dir such as <data_dir>/bridge_dataset/1.0.0, its dataset dir, "
        "or a data_dir holding one dataset), local or a URL tensorflow-datasets reads (gs://...).",
        show_default=False,
    )
    spec: str | None = option(
        None,
        help="RLDS spec YAML, or a shipped spec: bridge, fractal, berkeley_autolab_ur5. See docs/sources/rlds.md.",
        show_default=False,
    )
    split: str = option("train", flag="--tfds-split", help="TFDS split of the dataset to read.")
    inspect: bool = option(
        False,
        command_only=True,
        help="Print the dataset's features (path, kind, dtype, shape, encoding) and a spec skeleton, then exit.",
    )


SOURCE = Source(
    "rlds",
    converter="e2data.converters.rlds:RldsConverter",
    options=RldsOptions,
    extra="rlds",
    example="e2data convert rlds --input ~/tensorflow_datasets/bridge_dataset/1.0.0 --spec bridge "
    "--out store.zarr  |  e2data convert rlds --input DIR --inspect",
    help="""Convert any RLDS dataset (Open X-Embodiment and others) with a declarative spec: which features are the
    end-effector pose (format, units, Euler sequence), the gripper (range and polarity), the language, success,
    and per camera the image and its intrinsics and extrinsics, or `unknown`.

    Cameras with unknown geometry are stored uncalibrated (placeholder K and pose, recorded as such) for
    `e2data calibrate`. --shard i/n deals out whole TFRecord files; JPEG frames are kept byte for byte.
    """,
)
