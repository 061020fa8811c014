"""Closed-loop evaluation in robosuite: observe, predict a target chunk, decode it to base-frame poses, execute
the first steps as OSC_POSE actions, repeat; on any robosuite arm, optionally with the camera randomised.

Execution of a future pose T_base_ee*: the OSC_POSE delta action whose goal it is from the measured grip-site
pose (``OscMap.action_towards``, both in the world frame, clipped to the controller's input range), and the
gripper command ``1 - 2 * openness*`` (-1 open, +1 close), the inverse of how the source stores commands.

Embodiment changes are those of ``rollout.Embodiment`` (frame redefinitions the policy sees and that decoded
poses are mapped back from); a different arm is a different ``robot``: its own kinematics, gripper, mount and
base placement. Episode idx uses the simulator seeded with ``seed`` (training stores use seed 0, so the
default seed 1 gives unseen scenes and camera draws).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from .rollout import Embodiment, EpisodeResult, EvalResult, PolicyRunner, _draw, write_video


def run_episode(
    sim,
    runner: PolicyRunner,
    idx: int,
    language: str,
    *,
    max_steps: int,
    execute: int,
    embodiment: Embodiment,
    record: bool = False,
) -> tuple[EpisodeResult, list | None]:
    """One closed-loop episode of ``sim`` (a ``RobosuiteSim``); stops at the first success."""
    from ..sim.robosuite_control import openness_to_gripper_action

    sim.reset(idx)
    generator = torch.Generator().manual_seed(sim.seed * 1_000_003 + idx)
    queue: list[tuple[np.ndarray, float]] = []
    frames = [] if record else None
    first, plan, steps, obs = None, None, 0, None
    T_world_base = np.linalg.inv(sim.T_base_world)
    scale = max(1, -(-192 // sim.size))
    for steps in range(1, max_steps + 1):
        if not queue or record:  # rendering is the expensive part: only when the policy or the video needs it
            obs = sim.observe()
        if not queue:
            future, grip, _ = runner.act(obs, language, embodiment, generator)
            plan = future
            queue = [(future[k], float(grip[k])) for k in range(min(execute, len(future)))]
        if record:
            frames.append(_draw(obs.rgb, obs, list(obs.rgb), plan, scale))
        target, openness = queue.pop(0)
        T_world_ee = sim.ee_world()
        action = np.r_[sim.osc.action_towards(T_world_ee, T_world_base @ target), openness_to_gripper_action(openness)]
        sim.step(action)
        if sim.success():
            first = steps
            break
    return EpisodeResult(index=idx, success=first is not None, steps=steps, first_success_step=first), frames


def evaluate_robosuite(
    checkpoint,
    robot: str,
    task: str,
    episodes: int = 20,
    *,
    seed: int = 1,
    start: int = 0,
    max_steps: int = 150,
    execute: int = 8,
    embodiment: Embodiment = Embodiment(),
    randomize_camera: bool = False,
    out: str | None = None,
    videos: int = 0,
    device: str = "cpu",
    size: int | None = None,
    cameras: list[str] | None = None,
    instruction: str | None = None,
    control_freq: float = 20,
    progress=None,
    runner: PolicyRunner | None = None,
) -> EvalResult:
    """Run ``episodes`` closed-loop episodes (idx = start..start+episodes-1) of ``task`` with ``robot``;
    ``progress(done, success_rate)`` is called after each episode."""
    from ..sim.robosuite_env import CameraRandomization
    from ..sim.robosuite_sim import RobosuiteSim

    runner = runner or PolicyRunner(checkpoint, device, cameras)
    if size is None:
        sizes = [runner.camera_sizes.get(c) for c in runner.cameras]
        size = int(sizes[0][0]) if sizes and sizes[0] else 128
    result = EvalResult(task=f"{task}/{robot}", embodiment=embodiment.describe())
    t0 = time.time()
    with RobosuiteSim(
        task,
        robot,
        cameras=runner.cameras,
        size=size,
        seed=seed,
        control_freq=control_freq,
        randomize=CameraRandomization() if randomize_camera else None,
        robot_mask=runner.needs_masks,
    ) as sim:
        language = instruction if instruction is not None else sim.language
        for n in range(episodes):
            idx = start + n
            record = out is not None and n < videos
            episode, frames = run_episode(
                sim, runner, idx, language, max_steps=max_steps, execute=execute, embodiment=embodiment, record=record
            )
            if record and frames:
                episode.video = write_video(frames, Path(out) / f"episode_{idx:04d}.mp4", fps=int(round(control_freq)))
            result.episodes.append(episode)
            if progress is not None:
                progress(n + 1, result.success_rate)
    result.seconds = time.time() - t0
    return result
