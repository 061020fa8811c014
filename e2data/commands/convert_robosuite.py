"""`e2data convert robosuite`."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert
from .common import MAX_RENDER_SIZE, split_list

EXAMPLE = (
    "e2data convert robosuite --input demo.hdf5 --cameras agentview,robot0_eye_in_hand --size 128 --out s.zarr   "
    "|   e2data convert robosuite --generate --robot UR5e --task Lift --episodes 100 --randomize-camera --out ur5e.zarr"
)


@convert.command("robosuite", EXAMPLE, exclude=("episodes",))
def robosuite(
    common: convert.Common,
    input: Annotated[
        str,
        typer.Option(
            "--input",
            "-i",
            help="A robosuite or robomimic demo .hdf5 (1.0-era files: with models/ beside it) or a folder of them.",
            show_default=False,
        ),
    ] = "",
    generate: Annotated[
        bool, typer.Option("--generate", help="Generate scripted demonstrations instead of replaying files.")
    ] = False,
    robot: Annotated[
        str, typer.Option("--robot", help="With --generate: Panda, UR5e, Kinova3, IIWA, Jaco or Sawyer.")
    ] = "Panda",
    task: Annotated[str, typer.Option("--task", help="With --generate: Lift or PickPlaceCan.")] = "Lift",
    episodes: Annotated[
        str | None,
        typer.Option(
            "--episodes",
            help="Replay: demos by position (0:100); --generate: a count N (= 0:N) or a range a:b of episode indices \\[default: all / 10].",
            show_default=False,
        ),
    ] = None,
    randomize_camera: Annotated[
        bool,
        typer.Option(
            "--randomize-camera",
            help="With --generate: draw the agentview camera pose per episode (yaw +-30 deg about its look-at point, pitch +-10 deg, distance +-10%, look-at +-3 cm, roll +-3 deg).",
        ),
    ] = False,
    cameras: Annotated[
        str, typer.Option("--cameras", help="Comma-separated camera names.")
    ] = "agentview,robot0_eye_in_hand",
    size: Annotated[
        int, typer.Option("--size", min=16, max=MAX_RENDER_SIZE, help="Render size in pixels (square).")
    ] = 128,
    instruction: Annotated[
        str | None,
        typer.Option(
            "--instruction", help="Instruction to store \\[default: the file's, else the task's].", show_default=False
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option("--seed", help="With --generate: seed of the scenes, camera draws and experts.")
    ] = 0,
    max_steps: Annotated[
        int | None,
        typer.Option(
            "--max-steps",
            min=2,
            help="With --generate: stop an episode after this many steps \\[default: Lift 150, PickPlaceCan 400].",
            show_default=False,
        ),
    ] = None,
    steps_after_success: Annotated[
        int,
        typer.Option("--steps-after-success", min=0, help="With --generate: steps recorded after the first success."),
    ] = 10,
    control_freq: Annotated[
        float, typer.Option("--control-freq", min=1, help="With --generate: control steps per second.")
    ] = 20,
):
    """Replay robosuite/robomimic demonstrations in the simulator, or generate scripted ones for any arm.

    Replay: rebuild each demo's scene from its own model XML, set every recorded state, render the cameras
    upright with K and poses (OpenCV axes, robot base frame), the grip-site pose, gripper openness from the
    finger joints, the OSC_POSE command of every action, the env's success check, and the one-step replay
    error of every demo. A demo the installed robosuite/MuJoCo cannot load is one line saying why.
    --generate: seeded scripted experts (Lift, PickPlaceCan) for the chosen arm; resumable like any conversion.
    """
    from ..errors import E2DataError

    if generate:
        options = dict(
            generate=True,
            robot=robot,
            task=task,
            episodes=episodes or "10",
            randomize_camera=randomize_camera,
            cameras=split_list(cameras),
            size=size,
            instruction=instruction,
            seed=seed,
            max_steps=max_steps,
            steps_after_success=steps_after_success,
            control_freq=control_freq,
        )
    else:
        if not input:
            raise E2DataError(
                "--input is required (a robosuite/robomimic demo.hdf5 or a folder of them), or --generate"
            )
        if randomize_camera:
            raise E2DataError("--randomize-camera needs --generate (a replay shows the cameras the file's scene has)")
        options = dict(input=input, cameras=split_list(cameras), size=size, instruction=instruction)
        common.episodes = episodes
    convert.run_common("robosuite", options, common)
