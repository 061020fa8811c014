"""`e2data convert metaworld`."""

from __future__ import annotations

from typing import Annotated

import typer

from . import convert
from .common import MAX_RENDER_SIZE, split_list


@convert.command(
    "metaworld",
    "e2data convert metaworld --tasks pick-place-v3,drawer-open-v3 --episodes 10 --cameras corner,corner2,gripperPOV --size 224 --out store.zarr",
    exclude=("episodes",),
)
def metaworld(
    common: convert.Common,
    tasks: Annotated[str, typer.Option("--tasks", help="Comma-separated Meta-world v3 task names.")] = "pick-place-v3",
    episodes: Annotated[
        str, typer.Option("--episodes", help="Episodes per task: a count N (= 0:N) or a range a:b of episode indices.")
    ] = "10",
    cameras: Annotated[
        str, typer.Option("--cameras", help="Comma-separated camera names.")
    ] = "corner,corner2,gripperPOV",
    size: Annotated[
        int, typer.Option("--size", min=16, max=MAX_RENDER_SIZE, help="Render size in pixels (square).")
    ] = 224,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the task variations and resets.")] = 0,
    max_steps: Annotated[int, typer.Option("--max-steps", min=2, help="Stop an episode after this many steps.")] = 500,
    steps_after_success: Annotated[
        int, typer.Option("--steps-after-success", min=0, help="Steps recorded after the first success.")
    ] = 16,
    upright: Annotated[
        bool,
        typer.Option(
            "--upright/--no-upright",
            help="Turn the cameras MuJoCo renders upside down (corner, corner2, ...) by 180 deg about the optical axis, K and pose adjusted exactly; --no-upright keeps the raw view.",
        ),
    ] = True,
):
    """Generate expert demonstrations in the Meta-world simulator (MuJoCo, headless) and store them.

    Records every camera's frames, K (from fovy) and pose (OpenCV axes, per step), the end-effector pose at
    tcp_center, gripper openness measured and commanded, the instruction, success and seeds. Episode i of
    a task always uses the same seed, so ranges extend a store reproducibly. The corner cameras, upside down
    in Meta-world's scene, are stored upright (recorded per camera) unless --no-upright.
    """
    options = dict(
        tasks=split_list(tasks),
        episodes=episodes,
        cameras=split_list(cameras),
        size=size,
        seed=seed,
        max_steps=max_steps,
        steps_after_success=steps_after_success,
        upright=upright,
    )
    convert.run_common("metaworld", options, common)
