"""Simulated sources: `e2data convert metaworld` / `convert libero` against the bare simulator loop, same run.

The floor of a simulated source is the simulator: stepping MuJoCo and rendering the cameras. The goal is a
conversion at >= 0.9x the bare loop's steps/s with the same cameras, size and trajectories.

* **Meta-world.** bare = ``MetaworldSim`` with the same task, seed, cameras and size: reset, the scripted
  expert, ``step`` and ``render`` of every camera at every step, stopping at the converter's rule (success
  + ``steps_after_success`` or ``max_steps``), so both runs step and render exactly the same frames.
  conversion = ``run_conversion(MetaworldConverter(...))`` into a fresh local store: the same loop plus
  camera poses, the end-effector pose, JPEG encoding, targets and the store writer.
* **LIBERO.** The test fixture's LIBERO-format file (tests/libero_fixtures.py, written by LIBERO's own
  environment, not timed) is replayed; bare = the converter's own replay core with the store's writer left
  out (``LiberoConverter.episodes``, which resets, settles, steps and renders the same cameras), conversion =
  ``run_conversion`` of the same converter. The difference is everything e2data adds after the simulator.

Both are timed as wall time, best of ``--repeats`` alternating runs (the machine is shared: the load
average is printed).

Findings (2 shared cores at a load average of 11-13 from other work, 128 px, 2 cameras):

* Meta-world pick-place, 2 episodes, 136 steps: conversion 1.08x the bare loop (108 s vs 117 s; the two
  are equal within the noise of the loaded machine). cProfile of one converted episode: ``mjr_render``
  231 ms and ``mjr_readPixels`` 51 ms per frame (Mesa llvmpipe) = 81% of the run, building the MT1
  benchmark and the environment 6.8 s (14%, paid by the bare loop too), MuJoCo stepping 2.3 s; everything
  e2data adds (camera and EE poses, JPEG encoding, targets, the writer's commit) is under 0.5 s (~1%).
  Nothing to optimise in e2data here; the renderer is the floor (its shadow map is already capped at
  1024 px in ``sim.metaworld``).
* LIBERO, the fixture's 2 demos (30 recorded steps): conversion 0.97x the bare replay (87 s vs 84 s).
  The fixture's demos are short, so building LIBERO's environment (the BDDL scene, robosuite's hard reset)
  dominates both; per step, rendering and robosuite's ``env.step`` dominate as for Meta-world.

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_sim.py --episodes 3 --size 128
    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_sim.py --source libero --episodes 2
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from e2data.pipeline import run_conversion  # noqa: E402


def metaworld_bare(task: str, episodes: int, cameras, size: int, seed: int, max_steps: int, after: int) -> int:
    """The simulator alone: reset, expert, step and render the same frames the converter records. Returns steps."""
    from e2data.sim.metaworld import MetaworldSim

    steps_total = 0
    with MetaworldSim(task, cameras=cameras, size=size, seed=seed) as sim:
        for idx in range(episodes):
            obs = sim.reset(idx)
            policy = sim.expert()
            steps, first = 0, None
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                while True:
                    for cam in sim.camera_ids:
                        sim.render(cam)
                    action = np.clip(policy.get_action(obs), -1.0, 1.0)
                    steps += 1
                    if steps >= max_steps or (first is not None and steps - first >= after):
                        break
                    obs, info = sim.step(action)
                    if info.get("success") and first is None:
                        first = steps
            steps_total += steps
    return steps_total


def metaworld_convert(
    task: str, episodes: int, cameras, size: int, seed: int, max_steps: int, after: int, out: str
) -> int:
    from e2data.converters.metaworld import MetaworldConverter

    converter = MetaworldConverter(
        tasks=[task],
        episodes=episodes,
        cameras=cameras,
        size=size,
        seed=seed,
        max_steps=max_steps,
        steps_after_success=after,
    )
    try:
        report = run_conversion(converter, out)
    finally:
        converter.close()
    return report.steps


def run_metaworld(args) -> None:
    cameras = args.cameras.split(",")
    common = (args.task, args.episodes, cameras, args.size, args.seed, args.max_steps, args.after)
    best = {"bare": float("inf"), "convert": float("inf")}
    steps = {}
    for rep in range(args.repeats):
        order = ("bare", "convert") if rep % 2 == 0 else ("convert", "bare")
        for name in order:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                if name == "bare":
                    steps[name] = metaworld_bare(*common)
                else:
                    steps[name] = metaworld_convert(*common, out=str(Path(tmp) / "s.zarr"))
                best[name] = min(best[name], time.perf_counter() - t0)
    report("metaworld", args, steps, best)


def run_libero(args) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import libero_fixtures  # noqa: E402  (writes the file with LIBERO's own environment)

    from e2data.converters.libero import LiberoConverter

    cameras = args.cameras.split(",")
    best = {"bare": float("inf"), "convert": float("inf")}
    steps = {}
    with tempfile.TemporaryDirectory() as tmp:
        facts = libero_fixtures.make_fixture(tmp, size=args.size)
        options = dict(input=str(facts["path"]), size=args.size, cameras=cameras, keep_failures=True)
        for rep in range(args.repeats):
            order = ("bare", "convert") if rep % 2 == 0 else ("convert", "bare")
            for name in order:
                converter = LiberoConverter(**options)
                items = converter.items()[: args.episodes]
                t0 = time.perf_counter()
                try:
                    if name == "bare":
                        steps[name] = sum(
                            len(ep) for _, ep in converter.episodes(items) if not isinstance(ep, Exception)
                        )
                    else:
                        steps[name] = run_conversion(
                            converter, str(Path(tmp) / f"s{rep}.zarr"), episodes=slice(0, args.episodes)
                        ).steps
                finally:
                    converter.close()
                best[name] = min(best[name], time.perf_counter() - t0)
    report("libero", args, steps, best)


def report(source: str, args, steps: dict, best: dict) -> None:
    if steps["bare"] != steps["convert"]:
        print(f"warning: the bare loop ran {steps['bare']} steps, the conversion {steps['convert']}")
    rate = {k: steps[k] / best[k] for k in best}
    print(
        f"{source}: {args.episodes} episodes, {steps['convert']} steps, cameras {args.cameras}, {args.size} px, "
        f"best of {args.repeats}; load average {os.getloadavg()[0]:.1f}"
    )
    print(f"  bare simulator loop : {rate['bare']:8.1f} steps/s ({best['bare']:.2f} s)")
    print(f"  e2data convert      : {rate['convert']:8.1f} steps/s ({best['convert']:.2f} s)")
    print(f"  convert / bare      : {rate['convert'] / rate['bare']:.2f}x  (goal >= 0.9x)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--source", choices=("metaworld", "libero"), default="metaworld")
    p.add_argument("--task", default="pick-place-v3")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument(
        "--cameras", default=None, help="default: corner,gripperPOV (metaworld), agentview,robot0_eye_in_hand"
    )
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--after", type=int, default=16, help="steps recorded after the first success (metaworld)")
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    if args.cameras is None:
        args.cameras = "corner,gripperPOV" if args.source == "metaworld" else "agentview,robot0_eye_in_hand"
    (run_metaworld if args.source == "metaworld" else run_libero)(args)


if __name__ == "__main__":
    main()
