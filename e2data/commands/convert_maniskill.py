"""`e2data convert maniskill`."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert
from .common import split_list


@convert.command(
    "maniskill",
    "e2data convert maniskill --input demos/PickCube-v1/motionplanning/"
    "trajectory.rgbd.pd_ee_delta_pose.physx_cpu.h5 --out store.zarr  |  "
    "e2data convert maniskill --input tensorflow_datasets/maniskill_dataset_converted_externally_to_rlds/0.1.0 --episodes 0:100 --out store.zarr",
)
def maniskill(
    common: convert.Common,
    input: Annotated[
        str,
        typer.Option(
            "--input",
            "-i",
            help="A ManiSkill3 trajectory .h5 (its .json beside it), a folder searched for them, or the RLDS builder folder of maniskill_dataset_converted_externally_to_rlds.",
        ),
    ],
    cameras: Annotated[
        str | None,
        typer.Option(
            "--cameras",
            help="Comma-separated cameras to keep (h5: sensor names such as base_camera,hand_camera; RLDS: main_camera,wrist_camera) \\[default: all].",
            show_default=False,
        ),
    ] = None,
    instruction: Annotated[
        str | None,
        typer.Option(
            "--instruction",
            help="Use this instruction for every episode instead of the per-task table (h5) or the dataset's own (RLDS).",
            show_default=False,
        ),
    ] = None,
    instructions: Annotated[
        str | None,
        typer.Option(
            "--instructions",
            help="JSON or YAML file mapping env id (e.g. PickCube-v1) to an instruction; overrides the built-in table.",
            show_default=False,
        ),
    ] = None,
    fps: Annotated[
        float | None,
        typer.Option(
            "--fps",
            help="Control rate for timestamps \\[default: the JSON's control_freq, else 20 Hz].",
            show_default=False,
        ),
    ] = None,
    pose_source: Annotated[
        str,
        typer.Option(
            "--pose-source",
            help="check: extrinsic_cv and cam2world_gl must agree (else the episode fails); extrinsic_cv or cam2world_gl: use that one and record any disagreement as a warning.",
        ),
    ] = "check",
    pose_tol_m: Annotated[
        float, typer.Option("--pose-tol-m", min=0, help="Agreement tolerance for camera positions, metres.")
    ] = 1e-3,
    pose_tol_rad: Annotated[
        float, typer.Option("--pose-tol-rad", min=0, help="Agreement tolerance for camera rotations, radians.")
    ] = 1e-3,
    gripper_max: Annotated[
        float,
        typer.Option(
            "--gripper-max", min=1e-6, help="Sum of the two finger joints when fully open, metres (Panda: 0.08)."
        ),
    ] = 0.08,
    gripper_cmd: Annotated[
        bool,
        typer.Option(
            "--gripper-cmd/--no-gripper-cmd",
            help="Read the commanded openness from the last action dimension (-1 close .. +1 open).",
        ),
    ] = True,
    depth: Annotated[bool, typer.Option("--depth/--no-depth", help="Store depth when the source has it.")] = True,
):
    """Convert ManiSkill demonstrations: ManiSkill3 RecordEpisode trajectories (h5 + json) or the Open-X RLDS form.

    Poses are in the ManiSkill world frame: TCP from tcp_pose (wxyz quaternion), cameras from the inverse of
    extrinsic_cv (checked against cam2world_gl), K per step from intrinsic_cv. The h5 form's T+1 observations
    are aligned with its T actions by dropping the last observation. Depth is stored in metres, the gripper
    openness comes from the finger joints, and success, seeds and control mode come from the JSON.
    """
    options = dict(
        input=input,
        cameras=split_list(cameras) or None,
        instruction=instruction,
        instructions=instructions,
        fps=fps,
        pose_source=pose_source,
        pose_tol_m=pose_tol_m,
        pose_tol_rad=pose_tol_rad,
        gripper_max=gripper_max,
        gripper_cmd=gripper_cmd,
        depth=depth,
    )
    convert.run_common("maniskill", options, common)
