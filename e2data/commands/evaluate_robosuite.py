"""`e2data eval robosuite`: closed-loop success of a trained policy on any robosuite arm (registered on the
`eval` sub-app of ``commands.evaluate`` when imported)."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import json_option, out, progress_bar, split_list, user_errors
from .evaluate import (
    BaseRotateOpt,
    BaseShiftOpt,
    CamerasOpt,
    CheckpointOpt,
    CountOpt,
    DeviceOpt,
    EeRotateOpt,
    ExecuteOpt,
    InstructionOpt,
    MaxStepsOpt,
    SizeOpt,
    StartOpt,
    ThreadsOpt,
    VideosOpt,
    eval_app,
    prepare,
)
from .flags import refusal

EXAMPLE = (
    "Example: e2data eval robosuite --checkpoint runs/x --robot Panda --task Lift --count 50 "
    "--base-shift 0.2,-0.1,0 --base-rotate 0,0,30 --ee-rotate 0,0,90 --randomize-camera"
)


@eval_app.command("robosuite", epilog=EXAMPLE)
@user_errors
def robosuite(
    checkpoint: CheckpointOpt,
    robot: Annotated[
        str,
        typer.Option(
            "--robot", help="Panda, UR5e, Kinova3, IIWA, Jaco or Sawyer: any arm, not only the one trained on."
        ),
    ] = "Panda",
    task: Annotated[str, typer.Option("--task", help="Lift or PickPlaceCan.")] = "Lift",
    count: CountOpt = 20,
    seed: Annotated[
        int,
        typer.Option(
            "--seed",
            help="Simulator seed (scenes, camera draws). 0 = those of a default `convert robosuite --generate` "
            "store; others are unseen.",
        ),
    ] = 1,
    start: StartOpt = 0,
    max_steps: MaxStepsOpt = 150,
    execute: ExecuteOpt = 8,
    base_shift: BaseShiftOpt = None,
    base_rotate: BaseRotateOpt = None,
    ee_rotate: EeRotateOpt = None,
    randomize_camera: Annotated[
        bool,
        typer.Option(
            "--randomize-camera",
            help="Draw the agentview camera per episode (the ranges of `convert robosuite --randomize-camera`).",
        ),
    ] = False,
    control_freq: Annotated[
        float, typer.Option("--control-freq", min=1, help="Control steps per second (as the training data).")
    ] = 20,
    videos: VideosOpt = 2,
    out_dir: Annotated[
        str | None,
        typer.Option(
            "--out",
            "-o",
            help="Where videos and results.json go \\[default: <checkpoint>/eval-robosuite-<task>-<robot>].",
            show_default=False,
        ),
    ] = None,
    size: SizeOpt = None,
    cameras: CamerasOpt = None,
    instruction: InstructionOpt = None,
    device: DeviceOpt = "cpu",
    threads: ThreadsOpt = 0,
    as_json: json_option("Print the result as JSON.") = False,
    retired_episodes: refusal("eval robosuite", "--episodes") = None,
):
    """Run the policy in robosuite on --robot: observe, predict a chunk, decode it to base-frame poses,
    execute the first --execute steps as OSC_POSE actions, repeat. Prints the success rate; writes
    results.json and videos. --base-shift/--base-rotate/--ee-rotate redefine the frames the policy sees
    (with the 'ours' action space the actions do not change); --robot changes the arm itself.
    """
    import json
    from pathlib import Path

    from ..learning.rollout_robosuite import evaluate_robosuite
    from ..sim.robosuite_sim import check

    check(task, robot)
    embodiment = prepare(device, threads, base_shift, base_rotate, ee_rotate)
    path = Path(checkpoint)
    dest = Path(out_dir) if out_dir else (path if path.is_dir() else path.parent) / f"eval-robosuite-{task}-{robot}"
    with progress_bar() as bar:
        bar_task = bar.add_task(f"eval {task} {robot}", total=count)

        def progress(done, rate):
            bar.update(bar_task, completed=done, description=f"eval {task} {robot}  success {rate:.0%}")

        result = evaluate_robosuite(
            checkpoint,
            robot,
            task,
            count,
            seed=seed,
            start=start,
            max_steps=max_steps,
            execute=execute,
            embodiment=embodiment,
            randomize_camera=randomize_camera,
            out=str(dest),
            videos=videos,
            device=device,
            size=size,
            cameras=split_list(cameras) or None,
            instruction=instruction,
            control_freq=control_freq,
            progress=progress,
        )
    dest.mkdir(parents=True, exist_ok=True)
    summary = {**result.to_dict(), "robot": robot, "randomize_camera": randomize_camera, "seed": seed}
    (dest / "results.json").write_text(json.dumps(summary, indent=2))
    if as_json:
        out.print_json(json.dumps({k: v for k, v in summary.items() if k != "per_episode"}))
        return
    n_ok = sum(e.success for e in result.episodes)
    out.print(
        f"{task} on {robot}: success rate {result.success_rate:.1%} ({n_ok}/{len(result.episodes)}) in "
        f"{result.seconds:.0f} s; {embodiment.describe()}",
        highlight=False,
    )
    out.print(f"results: {dest / 'results.json'}", highlight=False)
