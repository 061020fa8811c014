"""Simulated sources: `e2data convert metaworld` / `convert libero` against the bare simulator loop, same run.

The floor of a simulated source is the simulator: stepping MuJoCo and rendering the cameras. The goal is a
conversion at >= 0.9x the bare loop's steps/s with the same cameras, size and trajectories.

* **Meta-world.** The baseline is ``MetaworldSim`` with the same task, seed, cameras and size: reset, the
  scripted expert, ``step`` and ``render`` of every camera at every step, stopping at the converter's rule
  (success + ``steps_after_success``, or ``max_steps``), so both runs step and render exactly the same
  frames. The conversion is ``run_conversion(MetaworldConverter(...))`` into a fresh local store: the same
  loop plus camera poses, the end-effector pose, JPEG encoding, targets and the store writer.
* **LIBERO.** The test fixture's LIBERO-format file (tests/libero_fixtures.py, written by LIBERO's own
  environment, not timed) is replayed. The baseline is the converter's own replay core without the store
  writer (``LiberoConverter.episodes``: reset, settle, step and render the same cameras); the conversion is
  ``run_conversion`` of the same converter. The difference is everything e2data adds after the simulator.

Both are timed as wall time, best of ``--repeats`` alternating runs (the load average is printed).

    MUJOCO_GL=egl python benchmarks/bench_sim.py --episodes 3 --size 128 [--write-docs]
    MUJOCO_GL=egl python benchmarks/bench_sim.py --source libero --episodes 2
    MUJOCO_GL=egl python benchmarks/bench_sim.py --episodes 1 --max-steps 10 --repeats 1 --size 32   # smoke run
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)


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
    print(f"{source}: load average {os.getloadavg()[0]:.1f}")
    what = (
        f"{args.task}, {args.episodes} episodes" if source == "metaworld" else f"{args.episodes} demos of the fixture"
    )
    head = f"{what}, cameras {args.cameras} at {args.size} px"
    bare = "bare simulator loop (the baseline)" if source == "metaworld" else "bare replay (the baseline)"
    rows = [
        [name, steps[k], f"{best[k]:.1f}", f"{rate[k]:.2f}", f"{rate[k] / rate['bare']:.2f}x"]
        for name, k in ((bare, "bare"), ("e2data convert", "convert"))
    ]
    body = table([head, "steps", f"wall s (best of {args.repeats})", "steps/s", "vs the bare loop"], rows)
    body += "\n\nGoal: >= 0.9x the bare loop.\n"
    title = {
        "metaworld": "Meta-world: `convert metaworld` against the bare simulator loop",
        "libero": "LIBERO: `convert libero` against the bare replay",
    }[source]
    emit(args, f"bench_sim-{source}", title, body)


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
    add_argument(p)
    args = p.parse_args()
    if args.cameras is None:
        args.cameras = "corner,gripperPOV" if args.source == "metaworld" else "agentview,robot0_eye_in_hand"
    (run_metaworld if args.source == "metaworld" else run_libero)(args)


if __name__ == "__main__":
    main()
