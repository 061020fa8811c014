"""The ManiSkill source (both forms): its options (read by ``ManiskillBase`` in
``converters/maniskill_conventions.py``) and its ``e2data convert maniskill`` command."""

from __future__ import annotations

from dataclasses import dataclass

from ..selection import split_list
from .options import Options, Source, option


def _cameras(text: str | None) -> tuple[str, ...] | None:
    """'a,b' -> ('a', 'b'); none named -> None (every camera)."""
    return tuple(split_list(text)) or None


@dataclass(frozen=True)
class ManiskillOptions(Options):
    """Options of the ManiSkill converters: input (trajectory .h5, a folder of them, or the RLDS builder folder),
    cameras (None = all), instruction (for every episode), instructions (a JSON/YAML file env id -> instruction),
    fps (None = the JSON's control_freq, else 20 Hz), pose_source ('check' or the camera pose to trust),
    pose_tol_m / pose_tol_rad (agreement of the two camera poses), gripper_max (metres, fully open), gripper_cmd,
    depth, split (the TFDS split of the RLDS form; API only)."""

    input: str = option(
        "",
        short="-i",
        required=True,
        help="A ManiSkill3 trajectory .h5 (its .json beside it), a folder searched for them, or the RLDS builder "
        "folder of maniskill_dataset_converted_externally_to_rlds.",
    )
    cameras: tuple[str, ...] | None = option(
        None,
        parse=_cameras,
        help="Comma-separated cameras to keep (h5: sensor names such as base_camera,hand_camera; RLDS: "
        "main_camera,wrist_camera) \\[default: all].",
        show_default=False,
    )
    instruction: str | None = option(
        None,
        help="Use this instruction for every episode instead of the per-task table (h5) or the dataset's own (RLDS).",
        show_default=False,
    )
    instructions: str | None = option(
        None,
        help="JSON or YAML file mapping env id (e.g. PickCube-v1) to an instruction; overrides the built-in table.",
        show_default=False,
    )
    fps: float | None = option(
        None,
        flag="--control-freq",
        help="Control steps per second, for the timestamps \\[default: the JSON's control_freq, else 20 Hz].",
        show_default=False,
    )
    pose_source: str = option(
        "check",
        help="check: extrinsic_cv and cam2world_gl must agree (else the episode fails); extrinsic_cv or "
        "cam2world_gl: use that one and record any disagreement as a warning.",
    )
    pose_tol_m: float = option(1e-3, min=0, help="Agreement tolerance for camera positions, metres.")
    pose_tol_rad: float = option(1e-3, min=0, help="Agreement tolerance for camera rotations, radians.")
    gripper_max: float = option(
        0.08, min=1e-6, help="Sum of the two finger joints when fully open, metres (Panda: 0.08)."
    )
    gripper_cmd: bool = option(
        True, negatable=True, help="Read the commanded openness from the last action dimension (-1 close .. +1 open)."
    )
    depth: bool = option(True, negatable=True, help="Store depth when the source has it.")
    split: str = option("train", cli=False)


SOURCE = Source(
    "maniskill",
    converter="e2data.converters.maniskill:maniskill_converter",
    options=ManiskillOptions,
    extra="maniskill",
    example="e2data convert maniskill --input demos/PickCube-v1/motionplanning/"
    "trajectory.rgbd.pd_ee_delta_pose.physx_cpu.h5 --out store.zarr  |  "
    "e2data convert maniskill --input tensorflow_datasets/maniskill_dataset_converted_externally_to_rlds/0.1.0 "
    "--items 0:100 --out store.zarr",
    help="""Convert ManiSkill demonstrations: ManiSkill3 RecordEpisode trajectories (h5 + json) or the Open-X RLDS form.

    Poses are in the ManiSkill world frame: TCP from tcp_pose (wxyz quaternion), cameras from the inverse of
    extrinsic_cv (checked against cam2world_gl), K per step from intrinsic_cv. The h5 form's T+1 observations
    are aligned with its T actions by dropping the last observation. Depth is stored in metres, the gripper
    openness comes from the finger joints, and success, seeds and control mode come from the JSON.
    """,
)
