"""The LeRobot source (a LeRobot dataset folder and a spec): its options (read by ``converters/lerobot.py``)
and its ``e2data convert lerobot`` command."""

from __future__ import annotations

from dataclasses import dataclass

from .options import Options, Source, option


@dataclass(frozen=True)
class LerobotOptions(Options):
    """Options of the LeRobot converter: input (the dataset folder holding meta/info.json), spec (a YAML path
    or a shipped name), calibration (a folder of camera_info YAML files), instruction (for every episode)."""

    input: str = option(short="-i", help="The LeRobot dataset folder (holding meta/info.json), v3.0 or v2.1.")
    spec: str = option(
        help="Spec YAML mapping the dataset's features onto the store, or a shipped spec name "
        "(libero_lerobot, droid_lerobot, e2data_export). See docs/sources/lerobot.md.",
    )
    calibration: str | None = option(
        None,
        help="Folder of camera_info YAML files (<camera>.yaml, or as the spec names them).",
        show_default=False,
    )
    instruction: str | None = option(
        None,
        help="Use this instruction for every episode instead of the spec's language source.",
        show_default=False,
    )


SOURCE = Source(
    "lerobot",
    converter="e2data.converters.lerobot:LerobotConverter",
    options=LerobotOptions,
    extra="lerobot",
    example="e2data convert lerobot --input ~/.cache/huggingface/lerobot/HuggingFaceVLA/libero --spec libero_lerobot "
    "--out store.zarr  (shipped specs: libero_lerobot, droid_lerobot, e2data_export; or your own map.yaml)",
    help="""Convert a LeRobot dataset (v3.0; v2.1 too) read directly with pyarrow and PyAV: a spec in the vocabulary
    of convert custom says which feature is the end-effector pose (format, units), the gripper and its range,
    the joints, which video or image features are which cameras, and where their geometry comes from
    (per-frame features, calibration files, or uncalibrated for e2data calibrate). Frames are decoded once and
    stored as JPEG at --jpeg-quality; K is given at the stored size.
    """,
)
