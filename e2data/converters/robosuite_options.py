"""The robosuite source (replayed demo files, or generated episodes): its options (read by
``converters/robosuite.py``) and its ``e2data convert robosuite`` command (whose split between replay and
``--generate`` is in ``commands/convert_robosuite.py``)."""

from __future__ import annotations

from dataclasses import dataclass

from ..selection import split_list
from ..sim import MAX_RENDER_SIZE
from .options import Options, Source, option


@dataclass(frozen=True)
class RobosuiteOptions(Options):
    """Options of the robosuite converter: input (file or folder) or generate=True with robot, task, episodes
    (count or a:b), randomize_camera, randomize_start (metres), seed, max_steps (None = the task's),
    steps_after_success, control_freq; both: cameras, size, instruction (None = the file's, else the task's),
    robot_mask (render and store the robot masks). ``count`` and ``start`` are the command's spelling of
    ``episodes`` (``start:start+count``); a replay selects demos with ``--items``."""

    input: str = option(
        "",
        short="-i",
        help="A robosuite or robomimic demo .hdf5 (1.0-era files: with models/ beside it) or a folder of them.",
        show_default=False,
    )
    generate: bool = option(False, help="Generate scripted demonstrations instead of replaying files.")
    robot: str = option("Panda", help="With --generate: Panda, UR5e, Kinova3, IIWA, Jaco or Sawyer.")
    task: str = option("Lift", help="With --generate: Lift or PickPlaceCan.")
    episodes: str | None = "10"  # API only (--generate): the command line says --count N --start A (= A:A+N)
    count: int | None = option(
        None,
        min=1,
        command_only=True,
        help="With --generate: how many episodes to generate \\[default: 10].",
        show_default=False,
    )
    start: int = option(
        0,
        min=0,
        command_only=True,
        help="With --generate: index of the first generated episode (episode i always uses the same seed).",
    )
    randomize_camera: bool = option(
        False,
        help="With --generate: draw the agentview camera pose per episode (yaw +-30 deg about its look-at point, "
        "pitch +-10 deg, distance +-10%, look-at +-3 cm, roll +-3 deg).",
    )
    randomize_start: float = option(
        0.0,
        min=0.0,
        max=0.15,
        help="With --generate: start the EE up to this many metres per axis from the arm's reset pose, drawn per "
        "episode and reached with the OSC controller before the first step (0 = robosuite's own start).",
    )
    cameras: tuple[str, ...] = option(
        ("agentview", "robot0_eye_in_hand"),
        parse=split_list,
        help="Comma-separated camera names.",
    )
    size: int = option(128, min=16, max=MAX_RENDER_SIZE, help="Render size in pixels (square).")
    instruction: str | None = option(
        None, help="Instruction to store \\[default: the file's, else the task's].", show_default=False
    )
    seed: int = option(0, help="With --generate: seed of the scenes, camera draws and experts.")
    max_steps: int | None = option(
        None,
        min=2,
        help="With --generate: stop an episode after this many steps \\[default: Lift 150, PickPlaceCan 400].",
        show_default=False,
    )
    steps_after_success: int = option(10, min=0, help="With --generate: steps recorded after the first success.")
    control_freq: float = option(20, min=1, help="With --generate: control steps per second.")
    robot_mask: bool = option(
        False,
        help="Also render and store each camera's robot mask, pixel for pixel with its frame (labels 0 scene, "
        "1 arm, 2 gripper; docs/robot_masks.md).",
    )

    def missing_input(self) -> str | None:
        """A generating run reads no input (``--input`` is ignored there)."""
        return None if self.generate else super().missing_input()


SOURCE = Source(
    "robosuite",
    converter="e2data.converters.robosuite:RobosuiteConverter",
    options=RobosuiteOptions,
    extra="robosuite",
    example="e2data convert robosuite --input demo.hdf5 --cameras agentview,robot0_eye_in_hand --size 128 "
    "--out s.zarr   |   e2data convert robosuite --generate --robot UR5e --task Lift --count 100 "
    "--randomize-camera --out ur5e.zarr",
    help="""Replay robosuite/robomimic demonstrations in the simulator, or generate scripted ones for any arm.

    Replay: rebuild each demo's scene from its own model XML, set every recorded state, render the cameras
    upright with K and poses (OpenCV axes, robot base frame), the grip-site pose, gripper openness from the
    finger joints, the OSC_POSE command of every action, the env's success check, and the one-step replay
    error of every demo. A demo the installed robosuite/MuJoCo cannot load is one line saying why.
    --generate: seeded scripted experts (Lift, PickPlaceCan) for the chosen arm; resumable like any conversion.
    """,
)
