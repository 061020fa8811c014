"""Does the zero-shot gap of the embodiment-transfer table come from where the new arm starts, or from the arm?

``embodiment_transfer.py``'s policies lose about half their successes on Kinova3, and the two candidates the
table's reading leaves are (a) Kinova3's end-effector starting elsewhere at reset (about 10 cm closer to the cube
and 3 cm lower than UR5e's) and (b) its response to the same OSC commands. This benchmark separates them by
swapping start poses: after each episode's reset, the arm is driven (``RobosuiteSim.move_to``, as ``convert
robosuite --randomize-start`` does: OSC, gripper open, at most --settle-steps steps, not counted in the episode)
to the world-frame end-effector pose the *other* arm has at the reset of the same episode index, and the policy
runs from there. Cells, each --episodes episodes of a run of ``--work``
(simulator seed 1, the agentview camera drawn per episode and the frames changed as in the table's zero-shot
cell, so episode i is the table's episode i):

    UR5e from UR5e's start      (the table's "UR5e, frames changed" cell: read from --work, not rerun)
    UR5e from Kinova3's start   (only the start moved)
    Kinova3 from Kinova3's start (the table's zero-shot cell: read from --work)
    Kinova3 from UR5e's start   (only the arm changed)

If (a) explains the gap, UR5e from Kinova3's start falls to about the zero-shot cell and Kinova3 from UR5e's
start rises to about UR5e's; if (b), the start swap changes little. Results are kept per episode in
``<work>/startpose-<run>-<robot>-from-<start>/results.json`` (resumable in chunks of 10).

    python benchmarks/embodiment_start_pose.py --work /work/et --runs run-ours-ur5e-arm,run-ours-pretrain-arm
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import embodiment_transfer_table as et  # noqa: E402
from report import add_argument, emit  # noqa: E402  (benchmarks/report.py)

SOURCE, TARGET = "UR5e", "Kinova3"
CHUNK = 10


def start_poses(task: str, robot: str, cameras, size: int, indices) -> dict[int, np.ndarray]:
    """T_world_ee (4,4) of ``robot`` right after the reset of each episode index (simulator seed 1, as the
    evaluation)."""
    from e2data.sim.robosuite_env import CameraRandomization
    from e2data.sim.robosuite_sim import RobosuiteSim

    with RobosuiteSim(task, robot, cameras=cameras, size=size, seed=1, randomize=CameraRandomization()) as sim:
        out = {}
        for idx in indices:
            sim.reset(idx)
            out[int(idx)] = sim.ee_world().copy()
        return out


def cell(job) -> dict:
    """One cell: ``run`` on ``robot`` started from ``start``'s reset pose, episodes [0, episodes)."""
    import torch

    from e2data.learning.rollout import Embodiment, PolicyRunner
    from e2data.learning.rollout_robosuite import run_episode
    from e2data.sim.robosuite_env import CameraRandomization
    from e2data.sim.robosuite_sim import RobosuiteSim

    args, run, robot, start = job
    torch.set_num_threads(1)
    summary = et.read_json(Path(args.work) / "summary.json")["args"]
    vec = lambda text: tuple(float(x) for x in text.split(","))  # noqa: E731
    frames = Embodiment(vec(summary["base_shift"]), vec(summary["base_rotate"]), vec(summary["ee_rotate"]))
    out = Path(args.work) / f"startpose-{run.removeprefix('run-')}-{robot.lower()}-from-{start.lower()}"
    res = et.read_json(out / "results.json") or {"successes_by_episode": [], "settle_error": [], "cpu_s": 0.0}
    runner = PolicyRunner(str(Path(args.work) / run), "cpu", None)
    size = int(summary["size"])
    while (first := len(res["successes_by_episode"])) < args.episodes:
        t0 = time.process_time()
        indices = range(first, min(args.episodes, first + CHUNK))
        targets = start_poses(summary["task"], start, runner.cameras, size, indices)
        with RobosuiteSim(
            summary["task"],
            robot,
            cameras=runner.cameras,
            size=size,
            seed=1,
            randomize=CameraRandomization(),
            control_freq=summary["control_freq"],
            robot_mask=runner.needs_masks,
        ) as sim:
            reset = sim.reset

            def reset_then_settle(idx, reset=reset, sim=sim):
                reset(idx)
                moved = targets[int(idx)][:3, 3] - sim.ee_world()[:3, 3]
                res.setdefault("start_offset_m", []).append([round(float(x), 4) for x in moved])
                res["settle_error"].append(sim.move_to(targets[int(idx)], args.settle_steps))

            sim.reset = reset_then_settle
            for idx in indices:
                episode, _ = run_episode(
                    sim,
                    runner,
                    idx,
                    sim.language,
                    max_steps=summary["max_steps"],
                    execute=summary["execute"],
                    embodiment=frames,
                )
                res["successes_by_episode"].append(bool(episode.success))
        res["successes"], res["episodes"] = sum(res["successes_by_episode"]), len(res["successes_by_episode"])
        res["cpu_s"] = round(res["cpu_s"] + time.process_time() - t0, 1)
        out.mkdir(parents=True, exist_ok=True)
        et.write_json(out / "results.json", res)
        print(f"[{out.name}] {res['successes']}/{res['episodes']}", flush=True)
    return {"cell": out.name, **res}


def table(args) -> str:
    rows = [
        "| run | UR5e from UR5e's start | UR5e from Kinova3's start | Kinova3 from Kinova3's start | "
        "Kinova3 from UR5e's start |",
        "|---|---|---|---|---|",
    ]
    for run in args.runs.split(","):
        name = run.removeprefix("run-")
        work = Path(args.work)

        def count(path: Path) -> str:
            return et.cell_text(et.read_json(path / "results.json"), args.episodes)

        rows.append(
            f"| {name} | {count(work / f'eval-{name}-frames')} | {count(work / f'startpose-{name}-ur5e-from-kinova3')}"
            f" | {count(work / f'eval-{name}-zero-shot')} | {count(work / f'startpose-{name}-kinova3-from-ur5e')} |"
        )
    return "\n".join(rows)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", required=True, help="An embodiment_transfer.py --work folder with trained runs.")
    ap.add_argument("--runs", default="run-ours-ur5e-arm", help="Comma-separated run folders of --work.")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--settle-steps", type=int, default=60, help="At most this many OSC steps to the start pose.")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--report-only", action="store_true")
    add_argument(ap)
    args = ap.parse_args(argv)
    if not args.report_only:
        jobs = [(args, run, r, s) for run in args.runs.split(",") for r, s in ((SOURCE, TARGET), (TARGET, SOURCE))]
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        if args.jobs > 1:
            with multiprocessing.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
                results = pool.map(cell, jobs, chunksize=1)
        else:
            results = [cell(j) for j in jobs]
        for r in results:
            err = np.array(r["settle_error"])
            moved = np.median(np.linalg.norm(np.array(r["start_offset_m"]), axis=1)) * 1000
            print(
                f"{r['cell']}: {r['successes']}/{r['episodes']}, start moved by {moved:.0f} mm, settle error median "
                f"{np.median(err[:, 0]) * 1000:.1f} mm / {np.median(err[:, 1]):.1f} deg, {r['cpu_s']} CPU-s"
            )
    note = (
        f"Cells: successes/episodes (95 % Wilson interval), {args.episodes} episodes each, simulator seed 1, the "
        "frames changed as in embodiment_transfer.py's zero-shot cell. The own-start columns are that table's cells "
        "of the same runs (UR5e with the frames changed; zero-shot)."
    )
    emit(args, "embodiment_start_pose", "Embodiment transfer: start pose against arm", table(args) + "\n\n" + note)
    print(json.dumps({"runs": args.runs, "episodes": args.episodes}))


if __name__ == "__main__":
    main()
