"""The DROID source: its options (read by ``converters/droid.py``) and its ``e2data convert droid`` command."""

from __future__ import annotations

from dataclasses import dataclass

from .options import Options, Source, option


def _release_file(what: str):
    """A file of the calibration release, found in --calibration-dir unless named."""
    return option(None, help=f"{what} \\[default: from --calibration-dir].", show_default=False)


@dataclass(frozen=True)
class DroidOptions(Options):
    """Options of the DROID converter: input (TFDS directory or URL), split, calibration_dir (release directory
    with the standard file names), the individual release files, tcp_offset (metres along flange +z)."""

    input: str = option(
        short="-i",
        help="DROID RLDS directory (TFDS version dir, e.g. <data_dir>/droid/1.0.1 or droid_100/1.0.0), "
        "local or a URL tensorflow-datasets reads (gs://...).",
        show_default=False,
    )
    split: str = option("train", flag="--tfds-split", help="TFDS split of the dataset to read.")
    calibration_dir: str | None = option(
        None,
        help="Directory with (any of) the DROID calibration release files (HF KarlP/droid), standard names; "
        "see docs/sources/droid.md.",
        show_default=False,
    )
    episode_paths_file: str | None = _release_file("episode_id_to_path.json (joins the release with RLDS episodes)")
    camera_serials_file: str | None = _release_file("camera_serials.json")
    extrinsics_file: str | None = _release_file("cam2base_extrinsics.json (improved exterior calibration)")
    superset_file: str | None = _release_file("cam2base_extrinsic_superset.json (improved, both exterior cameras)")
    intrinsics_file: str | None = _release_file("intrinsics.json (\\[fx, cx, fy, cy] at 1280x720 per serial)")
    language_file: str | None = _release_file("droid_language_annotations.json (extra instructions)")
    keep_ranges: str | None = _release_file("keep_ranges_1_0_1.json (drop idle steps)")
    tcp_offset: float = option(
        0.0,
        help="Move the end-effector this many metres along the flange +z axis (the seed paper's code uses 0.15; "
        "0 keeps DROID's flange pose). Recorded in each episode.",
    )


SOURCE = Source(
    "droid",
    converter="e2data.converters.droid:DroidConverter",
    options=DroidOptions,
    extra="droid",
    example="e2data convert droid --input ~/tensorflow_datasets/droid/1.0.1 "
    "--calibration-dir ~/droid_release --items 0:1000 --shard 0/4 --out droid.zarr",
    help="Convert DROID (RLDS read with tensorflow-datasets) into the store, joined with the calibration release."
    "\n\n"
    "Per step: end-effector pose (xyz + extrinsic Euler xyz, base frame) observed and commanded; gripper openness "
    "(1 - DROID closure); joints; 3 cameras."
    "\n\n"
    "Cameras: the source JPEG frames (320x180, byte-for-byte), K scaled from 1280x720, poses from the improved "
    "release, else the RLDS metadata, else uncalibrated; the wrist pose follows the hand. Provenance per camera."
    "\n\n"
    "Episodes are items train/<index> of the split: --items a:b and --shard i/n select by index, reruns skip "
    "what the store has.",
)
