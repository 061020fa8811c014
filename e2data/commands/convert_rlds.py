"""`e2data convert rlds`."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert


@convert.command(
    "rlds",
    "e2data convert rlds --input ~/tensorflow_datasets/bridge_dataset/1.0.0 --spec bridge "
    "--out store.zarr  |  e2data convert rlds --input DIR --inspect",
)
def rlds(
    common: convert.Common,
    input: Annotated[
        str,
        typer.Option(
            "--input",
            "-i",
            help="RLDS dataset directory (TFDS version dir such as <data_dir>/bridge_dataset/1.0.0, its dataset dir, or a data_dir holding one dataset), local or a URL tensorflow-datasets reads (gs://...).",
            show_default=False,
        ),
    ],
    spec: Annotated[
        str | None,
        typer.Option(
            "--spec",
            help="RLDS spec YAML, or a shipped spec: bridge, fractal, berkeley_autolab_ur5. See docs/sources/rlds.md.",
            show_default=False,
        ),
    ] = None,
    split: Annotated[str, typer.Option("--split", help="TFDS split to read.")] = "train",
    inspect: Annotated[
        bool,
        typer.Option(
            "--inspect",
            help="Print the dataset's features (path, kind, dtype, shape, encoding) and a spec skeleton, then exit.",
        ),
    ] = False,
):
    """Convert any RLDS dataset (Open X-Embodiment and others) with a declarative spec: which features are the
    end-effector pose (format, units, Euler sequence), the gripper (range and polarity), the language, success,
    and per camera the image and its intrinsics and extrinsics, or `unknown`.

    Cameras with unknown geometry are stored uncalibrated (placeholder K and pose, recorded as such) for
    `e2data calibrate`. --shard i/n deals out whole TFRecord files; JPEG frames are kept byte for byte.
    """
    from ..errors import E2DataError

    if inspect:
        from ..converters.rlds_inspect import feature_rows, spec_skeleton
        from ..converters.rlds_reader import RldsDataset

        dataset = RldsDataset(input, split)
        lines = [
            f"# {dataset.dataset_dir}: {dataset.identity()}",
            "# features: path, kind, dtype, shape, encoding, description",
        ]
        for row in feature_rows(dataset):
            desc = f"  {row['description'][:70]}" if row["description"] else ""
            lines.append(
                f"#   {row['path']:50s} {row['kind']:7s} {row['dtype']:8s} {str(row['shape']):14s} "
                f"{row['encoding']:5s}{desc}".rstrip()
            )
        typer.echo("\n".join(lines) + "\n" + spec_skeleton(dataset), nl=False)  # plain text: paste into a YAML file
        return
    if not spec:
        raise E2DataError(
            "--spec: expected an RLDS spec (bridge, fractal, berkeley_autolab_ur5 or a YAML file); "
            "--inspect prints a skeleton for this dataset"
        )
    convert.run_common("rlds", dict(input=input, spec=spec, split=split), common)
