"""The Meta-world source: its options (read by ``converters/metaworld.py``) and its ``e2data convert metaworld``
command (whose ``--count``/``--start`` make the converter's ``episodes`` in ``commands/convert_metaworld.py``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..selection import split_list
from ..sim import MAX_RENDER_SIZE
from .options import Options, Source, option


@dataclass(frozen=True)
class MetaworldOptions(Options):
    """Options of the Meta-world converter: tasks (names), episodes (per task: a count N or a range a:b),
    cameras, size (px, square), seed, max_steps, steps_after_success (keep recording this many steps after the
    first success), upright (turn the upside-down cameras; False keeps MuJoCo's raw view), robot_mask (render
    and store the robot masks). ``count`` and ``start`` are the command's spelling of ``episodes``
    (``start:start+count``)."""

    tasks: tuple[str, ...] = option(
        ("pick-place-v3",), parse=split_list, help="Comma-separated Meta-world v3 task names."
    )
    episodes: str = "10"  # API only: the command line says --count N --start A (= A:A+N)
    count: int = option(10, min=1, command_only=True, help="How many episodes to generate per task.")
    start: int = option(
        0,
        min=0,
        command_only=True,
        help="Index of the first generated episode (episode i of a task always uses the same seed).",
    )
    cameras: tuple[str, ...] = option(
        ("corner", "corner2", "gripperPOV"),
        parse=split_list,
        help="Comma-separated camera names.",
    )
    size: int = option(224, min=16, max=MAX_RENDER_SIZE, help="Render size in pixels (square).")
    seed: int = option(0, help="Seed of the task variations and resets.")
    max_steps: int = option(500, min=2, help="Stop an episode after this many steps.")
    steps_after_success: int = option(16, min=0, help="Steps recorded after the first success.")
    upright: bool = option(
        True,
        negatable=True,
        help="Turn the cameras MuJoCo renders upside down (corner, corner2, ...) by 180 deg about the optical axis, "
        "K and pose adjusted exactly; --no-upright keeps the raw view.",
    )
    robot_mask: bool = option(
        False,
        help="Also render and store each camera's robot mask, pixel for pixel with its frame (labels 0 scene, "
        "1 arm, 2 gripper; docs/robot_masks.md).",
    )


SOURCE = Source(
    "metaworld",
    converter="e2data.converters.metaworld:MetaworldConverter",
    options=MetaworldOptions,
    extra="metaworld",
    example="e2data convert metaworld --tasks pick-place-v3,drawer-open-v3 --count 10 "
    "--cameras corner,corner2,gripperPOV --size 224 --out store.zarr",
    help="""Generate expert demonstrations in the Meta-world simulator (MuJoCo, headless) and store them.

    Records every camera's frames, K (from fovy) and pose (OpenCV axes, per step), the end-effector pose at
    tcp_center, gripper openness measured and commanded, the instruction, success and seeds. Episode i of
    a task always uses the same seed, so a larger --count (or a later --start) extends a store reproducibly.
    The corner cameras, upside down in Meta-world's scene, are stored upright (recorded per camera) unless
    --no-upright.
    """,
)
