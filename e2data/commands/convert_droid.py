"""`e2data convert droid`."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert

FileOpt = lambda flag, what: typer.Option(flag, help=f"{what} \\[default: from --calibration-dir].", show_default=False)  # noqa: E731


@convert.command(
    "droid",
    "e2data convert droid --input ~/tensorflow_datasets/droid/1.0.1 "
    "--calibration-dir ~/droid_release --episodes 0:1000 --shard 0/4 --out droid.zarr",
)
def droid(
    common: convert.Common,
    input: Annotated[
        str,
        typer.Option(
            "--input",
            "-i",
            help="DROID RLDS directory (TFDS version dir, e.g. <data_dir>/droid/1.0.1 or droid_100/1.0.0), local or a URL tensorflow-datasets reads (gs://...).",
            show_default=False,
        ),
    ],
    split: Annotated[str, typer.Option("--split", help="TFDS split to read.")] = "train",
    calibration_dir: Annotated[
        str | None,
        typer.Option(
            "--calibration-dir",
            help="Directory with (any of) the DROID calibration release files (HF KarlP/droid), standard names; see docs/sources/droid.md.",
            show_default=False,
        ),
    ] = None,
    episode_paths_file: Annotated[
        str | None, FileOpt("--episode-paths-file", "episode_id_to_path.json (joins the release with RLDS episodes)")
    ] = None,
    camera_serials_file: Annotated[str | None, FileOpt("--camera-serials-file", "camera_serials.json")] = None,
    extrinsics_file: Annotated[
        str | None, FileOpt("--extrinsics-file", "cam2base_extrinsics.json (improved exterior calibration)")
    ] = None,
    superset_file: Annotated[
        str | None, FileOpt("--superset-file", "cam2base_extrinsic_superset.json (improved, both exterior cameras)")
    ] = None,
    intrinsics_file: Annotated[
        str | None, FileOpt("--intrinsics-file", "intrinsics.json (\\[fx, cx, fy, cy] at 1280x720 per serial)")
    ] = None,
    language_file: Annotated[
        str | None, FileOpt("--language-file", "droid_language_annotations.json (extra instructions)")
    ] = None,
    keep_ranges: Annotated[str | None, FileOpt("--keep-ranges", "keep_ranges_1_0_1.json (drop idle steps)")] = None,
    tcp_offset: Annotated[
        float,
        typer.Option(
            "--tcp-offset",
            help="Move the end-effector this many metres along the flange +z axis (the seed paper's code uses 0.15; 0 keeps DROID's flange pose). Recorded in each episode.",
        ),
    ] = 0.0,
):
    """Convert DROID (RLDS read with tensorflow-datasets) into the store, joined with the calibration release.

    Per step: end-effector pose (xyz + extrinsic Euler xyz, base frame) observed and commanded; gripper openness (1 - DROID closure); joints; 3 cameras.

    Cameras: the source JPEG frames (320x180, byte-for-byte), K scaled from 1280x720, poses from the improved release, else the RLDS metadata, else uncalibrated; the wrist pose follows the hand. Provenance per camera.

    Episodes are items train/<index> of the split: --episodes a:b and --shard i/n select by index, reruns skip what the store has.
    """
    options = dict(
        input=input,
        split=split,
        calibration_dir=calibration_dir,
        episode_paths_file=episode_paths_file,
        camera_serials_file=camera_serials_file,
        extrinsics_file=extrinsics_file,
        superset_file=superset_file,
        intrinsics_file=intrinsics_file,
        language_file=language_file,
        keep_ranges=keep_ranges,
        tcp_offset=tcp_offset,
    )
    convert.run_common("droid", options, common)
