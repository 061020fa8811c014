"""The LIBERO source: its options (read by ``converters/libero.py``) and its ``e2data convert libero`` command
(whose ``--no-sim`` and ``--input`` checks are in ``commands/convert_libero.py``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..selection import split_list
from ..sim import MAX_RENDER_SIZE
from .options import Options, Source, option


@dataclass(frozen=True)
class LiberoOptions(Options):
    """Options of the LIBERO converter: input (file or folder), suite (None = search all), size (render px,
    square), cameras, keep_noops, keep_failures, mode ('sim' | 'direct'), max_state_error (qpos, None = report
    only), seed, settle_steps, robot_mask (sim mode: render and store the robot masks). ``no_sim`` is the
    command's spelling of mode 'direct'."""

    input: str = option("", short="-i", help="A LIBERO <TASK>_demo.hdf5 file or a folder of them.", show_default=False)
    suite: str | None = option(
        None,
        help="libero_spatial, libero_object, libero_goal, libero_10 or libero_90 \\[default: search all].",
        show_default=False,
    )
    size: int = option(256, min=16, max=MAX_RENDER_SIZE, help="Render size in pixels (square) for the replay.")
    cameras: tuple[str, ...] = option(
        ("agentview", "robot0_eye_in_hand"),
        parse=split_list,
        help="Comma-separated camera names.",
    )
    keep_noops: bool = option(
        False, help="Keep no-op actions (||a[:6]|| < 1e-4, gripper unchanged) instead of skipping them."
    )
    keep_failures: bool = option(False, help="Keep demos whose replay does not succeed (stored with success=false).")
    mode: str = option(
        "sim",
        help="sim: replay in the LIBERO simulator (calibrated cameras); direct: read the HDF5 only "
        "(cameras uncalibrated).",
    )
    no_sim: bool = option(False, command_only=True, help="Same as --mode direct.")
    max_state_error: float | None = option(
        None,
        help="Drop demos whose replayed qpos leaves the recorded states by more than this (m / rad) "
        "\\[default: report only].",
        show_default=False,
    )
    seed: int = option(0, help="env.seed() before every reset (fixes the fixture placements).")
    settle_steps: int = option(10, min=0, help="No-op steps (gripper open) after setting the initial state.")
    robot_mask: bool = option(
        False,
        help="Also render and store each camera's robot mask, pixel for pixel with its frame (labels 0 scene, "
        "1 arm, 2 gripper; docs/robot_masks.md); sim mode only.",
    )


SOURCE = Source(
    "libero",
    converter="e2data.converters.libero:LiberoConverter",
    options=LiberoOptions,
    extra="libero",
    example="e2data convert libero --input libero_spatial/ --suite libero_spatial "
    "--out store.zarr --size 256 --cameras agentview,robot0_eye_in_hand  (no simulator: add --no-sim)",
    help="""Regenerate LIBERO demonstrations in the simulator and store them with camera calibration.

    Per demo: seed, reset, set the recorded initial state, settle, replay the actions without no-ops, keep
    it if the task succeeds after the last action. Records both cameras (flipped upright), K from fovy,
    camera poses in OpenCV axes every step, the grip-site pose, gripper openness measured and commanded, the
    commanded pose of each OSC delta action, the instruction and the seed. Prints the demos dropped and
    why, the replay's state error and its throughput. --no-sim converts the files' own frames instead
    (no simulator, cameras uncalibrated).
    """,
)
