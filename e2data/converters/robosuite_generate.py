"""Generated robosuite episodes: a seeded scripted expert (``e2data.sim.robosuite_experts``) run in a
``RobosuiteSim``, recorded like a replay.

Step t is the observation before action t; recording stops ``steps_after_success`` steps after the task
first succeeds, or at ``max_steps``, with one last step holding the observation after the last action (its
command holds the measured pose). Episode i of (task, robot, seed) is always the same scene, camera draw and
expert, so ranges extend a store reproducibly and a killed run resumes.
"""

from __future__ import annotations

import numpy as np

from .. import geometry
from ..episode import Episode
from ..errors import E2DataError
from ..sim.robosuite_control import gripper_cmd_openness
from .base import Item

MAX_STEPS = {"Lift": 150, "PickPlaceCan": 400}


def parse_episodes(episodes) -> range:
    text = str(episodes).strip()
    try:
        if ":" in text:
            start, stop = (int(x) if x else None for x in text.split(":", 1))
            start = start or 0
        else:
            start, stop = 0, int(text)
    except ValueError:
        start, stop = 0, None
    if stop is None or stop <= start or start < 0:
        raise E2DataError(f"episodes {episodes!r}: expected a count N or a finite range a:b with 0 <= a < b")
    return range(start, stop)


def items(task: str, robot: str, indices: range) -> list[Item]:
    from ..sim.robosuite_env import ROBOTS
    from ..sim.robosuite_sim import TASKS

    # stable ordinals whatever range is asked for: robot, then task, then episode index
    base = (ROBOTS.index(robot) * len(TASKS) + TASKS.index(task)) * 1_000_000
    return [Item(key=f"{task}/{robot}/{i:05d}", ordinal=base + i, payload=i) for i in indices]


def generate_episode(sim, item: Item, options: dict, step_hook=None) -> Episode:
    """Run the expert for episode ``item.payload`` of ``sim`` and record it."""
    idx = int(item.payload)
    max_steps = options.get("max_steps") or MAX_STEPS[sim.task]
    sim.reset(idx)
    expert = sim.expert(idx)
    recorder = sim.recorder
    recorder.restart()
    rec = recorder.recording
    ee_cmd_world, grip_cmd = [], []
    first_success = None
    for step in range(max_steps):
        recorder.record()
        if step_hook is not None:
            step_hook(sim.env, item.key, step)
        action = expert.act(rec.ee_world[-1])
        ee_cmd_world.append(sim.osc.commanded_pose(rec.ee_world[-1], action))
        grip_cmd.append(gripper_cmd_openness(action))
        sim.step(action)
        if first_success is None and sim.success():
            first_success = step
        if first_success is not None and step - first_success >= options["steps_after_success"]:
            break
    recorder.record()
    if step_hook is not None:
        step_hook(sim.env, item.key, len(rec) - 1)
    ee_cmd_world.append(rec.ee_world[-1])
    grip_cmd.append(grip_cmd[-1])
    success = sim.success()
    T_base_world = sim.T_base_world
    T = len(rec)
    metadata = {
        "mode": "generate",
        "seed": sim.episode_seed(idx),
        "generator_seed": options["seed"],
        "index": idx,
        "expert": type(expert).__name__,
        "first_success_step": first_success,
        "fps": 1.0 / sim.dt,
        "controller": sim.controller,
        "osc": sim.osc.as_dict(),
        "T_world_base": geometry.inv(T_base_world).tolist(),
        "base_frame": "robot0_base",
        "ee_frame": "gripper0_grip_site",
        "gripper_joints": list(recorder.fingers.names),
        "success_source": "env._check_success() after the last action",
    }
    if sim.camera_draw is not None:
        metadata["camera_randomization"] = {
            "camera": "agentview",
            "ranges": sim.randomize.as_dict(),
            "draw": {k: v for k, v in sim.camera_draw.items() if k != "T_world_cam"},
        }
    if sim.start_draw is not None:
        metadata["start_offset"] = {"max_m": sim.start_offset, "draw_world_m": sim.start_draw.tolist()}
    return Episode(
        source="robosuite",
        source_id=item.key,
        ee_pose=T_base_world @ np.stack(rec.ee_world),
        gripper=np.array(rec.gripper),
        gripper_cmd=np.array(grip_cmd),
        ee_pose_cmd=T_base_world @ np.stack(ee_cmd_world),
        timestamps=np.arange(T) * sim.dt,
        cameras=recorder.episode_cameras(T_base_world),
        language=[options.get("instruction") or sim.language],
        task=sim.task,
        robot=sim.robot.lower(),
        success=success,
        joints=np.stack(rec.joints),
        metadata=metadata,
    )
