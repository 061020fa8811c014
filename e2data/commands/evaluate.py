"""`e2data eval metaworld`: closed-loop success rate of a trained policy, optionally on a changed embodiment."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import MAX_RENDER_SIZE, json_option, out, progress_callback, split_list, user_errors
from .flags import refusal

EXAMPLE = (
    "Example: e2data eval metaworld --checkpoint runs/reach --task reach-v3 --count 20 "
    "--base-shift 0.3,0,0 --base-rotate 0,0,45 --ee-rotate 0,0,90"
)

eval_app = typer.Typer(
    name="eval", help="Evaluate a trained policy in closed loop.\n\n" + EXAMPLE, no_args_is_help=True
)


def register(app: typer.Typer) -> None:
    app.add_typer(eval_app, name="eval")


def _vec3(text: str | None, flag: str) -> tuple[float, float, float]:
    from ..errors import E2DataError

    if not text:
        return (0.0, 0.0, 0.0)
    try:
        v = tuple(float(x) for x in split_list(text))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise E2DataError(f"{flag} {text!r}: expected three comma-separated numbers, e.g. 0.1,0,0")
    return v


# the options every `eval <simulator>` takes, declared once
CheckpointOpt = Annotated[
    str, typer.Option("--checkpoint", "-c", help="Run directory of `e2data train` (its last.pt) or a checkpoint file.")
]
CountOpt = Annotated[int, typer.Option("--count", min=1, help="How many closed-loop episodes to run.")]
MaxStepsOpt = Annotated[
    int, typer.Option("--max-steps", min=1, help="Steps per episode before it counts as a failure.")
]
StartOpt = Annotated[int, typer.Option("--start", min=0, help="First episode index.")]
ExecuteOpt = Annotated[
    int, typer.Option("--execute", min=1, help="Steps of each predicted chunk executed before predicting again.")
]
BaseShiftOpt = Annotated[
    str | None, typer.Option("--base-shift", help="Redefine the base frame: shift x,y,z in metres.", show_default=False)
]
BaseRotateOpt = Annotated[
    str | None,
    typer.Option(
        "--base-rotate", help="Redefine the base frame: rotate x,y,z degrees (extrinsic xyz).", show_default=False
    ),
]
EeRotateOpt = Annotated[
    str | None,
    typer.Option(
        "--ee-rotate", help="Redefine the end-effector frame by a rotation: x,y,z degrees.", show_default=False
    ),
]
VideosOpt = Annotated[int, typer.Option("--videos", min=0, help="Write an mp4 of the first N rollouts.")]
SizeOpt = Annotated[
    int | None,
    typer.Option(
        "--size",
        min=16,
        max=MAX_RENDER_SIZE,
        help="Render size in px \\[default: the training store's].",
        show_default=False,
    ),
]
CamerasOpt = Annotated[
    str | None,
    typer.Option(
        "--cameras", help="Cameras to render \\[default: those the policy was trained with].", show_default=False
    ),
]
InstructionOpt = Annotated[
    str | None,
    typer.Option("--instruction", help="Instruction given to the policy \\[default: the task's].", show_default=False),
]
DeviceOpt = Annotated[str, typer.Option("--device", help="cpu or cuda.")]
ThreadsOpt = Annotated[int, typer.Option("--threads", min=0, help="Torch CPU threads (0 = torch's default).")]


def prepare(device: str, threads: int, base_shift: str | None, base_rotate: str | None, ee_rotate: str | None):
    """What every `eval <simulator>` does first: check the device, set torch's threads, and parse the
    embodiment change (``rollout.Embodiment``) from the frame options."""
    import torch

    from ..learning.rollout import Embodiment
    from ..learning.train import resolve_device

    resolve_device(device)
    if threads > 0:
        torch.set_num_threads(threads)
    return Embodiment(
        _vec3(base_shift, "--base-shift"), _vec3(base_rotate, "--base-rotate"), _vec3(ee_rotate, "--ee-rotate")
    )


@eval_app.command("metaworld", epilog=EXAMPLE)
@user_errors
def metaworld(
    checkpoint: CheckpointOpt,
    task: Annotated[str, typer.Option("--task", help="Meta-world v3 task name.")] = "pick-place-v3",
    count: CountOpt = 20,
    seed: Annotated[
        int,
        typer.Option(
            "--seed",
            help="Simulator seed (MT1 task variations and resets). 0 = the variations of a default "
            "`convert metaworld` store; others are unseen.",
        ),
    ] = 1,
    start: StartOpt = 0,
    max_steps: MaxStepsOpt = 200,
    execute: ExecuteOpt = 8,
    base_shift: BaseShiftOpt = None,
    base_rotate: BaseRotateOpt = None,
    ee_rotate: EeRotateOpt = None,
    videos: VideosOpt = 2,
    out_dir: Annotated[
        str | None,
        typer.Option(
            "--out",
            "-o",
            help="Where videos and results.json go \\[default: <checkpoint>/eval-<task>].",
            show_default=False,
        ),
    ] = None,
    size: SizeOpt = None,
    cameras: CamerasOpt = None,
    instruction: InstructionOpt = None,
    device: DeviceOpt = "cpu",
    threads: ThreadsOpt = 0,
    as_json: json_option("Print the results (results.json) as JSON.") = False,
    retired_episodes: refusal("eval metaworld", "--episodes") = None,
):
    """Run the policy in Meta-world: observe, predict a chunk, decode it to base-frame poses, execute the
    first --execute steps, repeat. Prints the success rate; writes results.json and videos (cameras side by
    side, planned EE positions in green). --base-shift/--base-rotate/--ee-rotate change the embodiment
    configuration the policy sees: with the 'ours' action space the success rate must not change.
    """
    import json
    from pathlib import Path

    from ..learning.rollout import evaluate_metaworld
    from ..sim.metaworld import check_tasks

    check_tasks([task])
    emb = prepare(device, threads, base_shift, base_rotate, ee_rotate)
    ck = Path(checkpoint)
    dest = Path(out_dir) if out_dir else (ck if ck.is_dir() else ck.parent) / f"eval-{task}"
    with progress_callback(f"eval {task}") as progress:
        r = evaluate_metaworld(
            checkpoint,
            task,
            count,
            seed=seed,
            start=start,
            max_steps=max_steps,
            execute=execute,
            embodiment=emb,
            out=str(dest),
            videos=videos,
            device=device,
            size=size,
            cameras=split_list(cameras) or None,
            instruction=instruction,
            progress=progress,
        )
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "results.json").write_text(json.dumps(r.to_dict(), indent=2))
    if as_json:
        print(json.dumps({**r.to_dict(), "results": str(dest / "results.json")}, indent=2))
        return
    n_ok = sum(e.success for e in r.episodes)
    out.print(
        f"{task}: success rate {r.success_rate:.1%} ({n_ok}/{len(r.episodes)}) in {r.seconds:.0f} s; {emb.describe()}",
        highlight=False,
        markup=False,
    )
    vids = [e.video for e in r.episodes if e.video]
    if vids:
        out.print(f"videos: {', '.join(vids)}", highlight=False, markup=False)
    out.print(f"results: {dest / 'results.json'}", highlight=False, markup=False)
