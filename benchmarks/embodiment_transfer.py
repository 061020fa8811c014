"""The seed paper's embodiment-transfer table in miniature, on robosuite, with e2data's own trainer: one arm's
policy zero-shot and few-shot on an arm it never saw, with and without multi-arm pretraining and robot masks.

Paper (Table "Zero-shot and few-shot results on pick place task with a new embodiment", UR5 -> Fanuc): Ours 98 ->
94 zero-shot while every other action space falls to 0; few-shot 98 against 50-92. Here, on --task (Lift):

1. generate  --episodes scripted demonstrations of UR5e and of each --pretrain-robots arm, and --fewshot-episodes
             of the new arm (--target, default Kinova3; never UR5e nor a pool arm), the agentview camera
             randomised per episode (store seed 0), robot masks recorded in every store when a masked row is asked
             (so masked and unmasked rows share the stores); the target's episodes are recorded in the changed
             frames of 4, as its few-shot evaluation sees them;
2. train     every row (``embodiment_transfer_table.rows``): action spaces ours and be x {UR5e only, UR5e only +
             mask, multi-arm pretrain, multi-arm pretrain + mask} (--mask-robot none,arm), then ee and ce for
             the best variant of ours (most zero-shot successes, then few-shot, then UR5e; or --best). UR5e only:
             --steps on the UR5e store (today's settings). Multi-arm pretrain: --pretrain-steps on the mixture
             of the pool stores and the UR5e store (equal weights per store: UR5e is in the mixture, the target
             never), then --pretrain-finetune-steps on the UR5e store from those weights and normalisation with a
             fresh optimiser at --pretrain-finetune-lr (``TrainConfig.init``). Same network, batch, schedule
             and training seed 0 everywhere;
3. eval      on UR5e (simulator seed 1: unseen scenes and camera draws), then zero-shot on the target with the
             base frame shifted and rotated and the EE frame redefined (--base-shift/--base-rotate/--ee-rotate,
             as ``e2data eval robosuite``; 90 deg about y by default: a turn about the approach axis z would be
             invisible to 'ce' on Lift's square cube), then UR5e with the frames changed (the frame change alone);
4. few-shot  from each row's run's weights and normalisation with a fresh optimiser, --finetune-steps at
             --finetune-lr on the target's demonstrations, evaluated as the zero-shot cell.

Rows run in priority order (``embodiment_transfer_table.variants``): ours before be, ee/ce last; within a space the
masked UR5e-only row, the masked pretrained row, the unmasked pretrained row, then today's unmasked UR5e-only row.
--only runs part of the table (shell patterns over row keys: ``ours/*``, ``*/pretrain-arm``, ``ee/best``).
Every phase is resumable: re-running with the same --work reuses finished stores (a generation resumes), training
(resumed from its last checkpoint) and evaluation (results kept per episode, in chunks of --eval-chunk: an episode's
outcome depends only on the seed and its index, so a cell grows from 20 to 50 episodes without redoing the first).
--report-only rebuilds the table from --work (cells not measured yet say "not run"), --write-docs writes it into
docs/performance.md and the table section of docs/train.md. --smoke is a minimal end-to-end configuration
(every phase and row, a few CPU-minutes); --plan prints the phases in run order with their estimated CPU.

The real run's plan (fixed before any zero-shot number was seen; ~7.3 CPU-hours by --plan's cost model):
stores of 40 episodes of UR5e, Panda, IIWA and Jaco and 10 of Kinova3 (Sawyer, in the issue's list, does not load
in robosuite 1.4.0 with the installed MuJoCo: "mesh volume is too small: robot0_head_1"); masks none and arm
(the arm hidden, the gripper kept: the gripper carries the task); UR5e only 3,200 steps (today's rows);
pretraining 4,000 steps on the 4-store mixture (160 episodes, about 9 passes over its steps), then 800 steps on
UR5e at lr 2e-4 (a quarter of the base rate: a fine-tune should not erase what the mixture taught); few-shot 300
steps at 8e-4; 50 evaluation episodes per cell; store seed 0, simulator seed 1, training seed 0; one job, one
torch thread.

    python benchmarks/embodiment_transfer.py --work /work/et --jobs 1                 # the whole table
    python benchmarks/embodiment_transfer.py --work /work/et --only 'ours/*'           # part of it
    python benchmarks/embodiment_transfer.py --work /work/et --report-only --write-docs
    python benchmarks/embodiment_transfer.py --work /tmp/et-smoke --smoke              # every phase, minutes
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import embodiment_transfer_table as et  # noqa: E402  (benchmarks/, beside this file)
from embodiment_transfer_phases import (  # noqa: E402
    episodes_of,
    generate_shard,
    init_worker,
    masked,
    run_few_shot,
    run_row,
)
from report import add_argument, write_docs  # noqa: E402  (benchmarks/report.py)

# Cost model of --plan (CPU seconds on the 2-core machine of docs/performance.md, one torch thread): a training step
# at 64 px and batch 24, a closed-loop evaluation episode of at most 120 steps, a generated Lift episode at 64 px.
TRAIN_CPU_S, EVAL_CPU_S, GENERATE_CPU_S = 0.26, 6.0, 18.0
TRAIN_MD = Path(__file__).resolve().parents[1] / "docs" / "train.md"
TITLE = "Embodiment transfer in robosuite (the paper's table in miniature)"
SMOKE = dict(
    episodes=2,
    pool_episodes=1,
    fewshot_episodes=1,
    size=32,
    image_size=32,
    steps=3,
    pretrain_steps=3,
    pretrain_finetune_steps=2,
    finetune_steps=2,
    batch_size=4,
    eval_episodes=1,
    eval_chunk=1,
    max_steps=10,
    tasks_per_worker=0,
)


# --------------------------------------------------------------------------- the plan and its scheduling
@dataclass
class Task:
    """One unit of work for a worker: ``fn(job)``; ``deps`` the keys of the tasks it needs; ``done`` whether its
    artifacts already say it is finished; ``cpu`` --plan's estimate in CPU seconds."""

    key: str
    fn: object
    job: object  # a tuple, or a function of nothing that makes it when the task starts (ee/ce: the best variant)
    deps: list[str] = field(default_factory=list)
    done: bool = False
    cpu: float = 0.0
    robot: str | None = None  # a generation task's robot


def _trained(path: Path, steps: int) -> bool:
    record = et.read_json(path / "bench.json")
    return bool(record) and record["steps"] >= steps


def _evaluated(args, run: Path, out: Path) -> bool:
    res, record = et.read_json(out / "results.json"), et.read_json(run / "bench.json")
    return bool(res and record) and res["episodes"] >= args.eval_episodes and res["trained_steps"] == record["steps"]


def row_tasks(args, row: et.Row, variant: et.Variant | None, deps: list[str]) -> list[Task]:
    """The two tasks of a row (the variant None: ee/ce before the best variant is known)."""
    work, scale = Path(args.work), (args.image_size / 64) ** 2 * args.batch_size / 24 * TRAIN_CPU_S
    evals = args.eval_episodes * EVAL_CPU_S * args.max_steps / 120
    steps = args.pretrain_steps + args.pretrain_finetune_steps if (variant and variant.pretrain) else args.steps
    done = main_done = few_done = False
    if variant is not None:
        run, fine = et.run_dir(work, row.space, variant), et.fewshot_dir(work, row.space, variant)
        trained = _trained(run, args.pretrain_finetune_steps if variant.pretrain else args.steps)
        if variant.pretrain:
            trained = trained and _trained(et.pretrain_dir(work, row.space, variant.mask), args.pretrain_steps)
        cells = ("eval_source", "eval_zero_shot", "eval_frames")
        main_done = trained and all(_evaluated(args, run, et.eval_dir(work, row.space, variant, c)) for c in cells)
        few_done = _trained(fine, args.finetune_steps) and _evaluated(
            args, fine, et.eval_dir(work, row.space, variant, "eval_few_shot")
        )
        done = main_done
    if variant is not None or row.space not in et.BEST_SPACES:
        job = (args, row.space, variant.name)
        few_job = job
    else:
        job = lambda: (args, row.space, resolve_best(args).name)  # noqa: E731  (when the ours rows are done)
        few_job = lambda: (args, row.space, resolve_best(args).name)  # noqa: E731
    tasks = [Task(row.key, run_row, job, deps, done, steps * scale + 3 * evals)]
    if not args.no_few_shot:
        few_deps = [row.key, f"generate {args.target}"]
        tasks.append(
            Task(f"{row.key} few-shot", run_few_shot, few_job, few_deps, few_done, args.finetune_steps * scale + evals)
        )
    return tasks


def resolve_best(args) -> et.Variant:
    """The variant of ee/ce: --best, else the one recorded in --work, else the best of ours (recorded)."""
    from e2data.errors import E2DataError

    work = Path(args.work)
    if args.best != "auto":
        variant, why = et.Variant.parse(args.best), "chosen with --best"
    elif (chosen := et.read_json(et.best_path(work))) is not None:
        return et.Variant.parse(chosen["variant"])
    else:
        variant, why = et.best_variant(work, vars(args))
        if variant is None:
            raise E2DataError(
                f"ee/ce run for the best variant of ours, but {why}: run the ours rows first or pass --best"
            )
    et.write_json(et.best_path(work), {"variant": variant.name, "why": why})
    return variant


def plan(args) -> list[Task]:
    """Every task of this invocation in run order, marked done where --work's artifacts say so."""
    work = Path(args.work)
    pool, tasks, generated = et.pool_of(vars(args)), [], set()

    def generation(robot: str) -> list[str]:
        if robot in generated:
            return [t.key for t in tasks if t.robot == robot]
        generated.add(robot)
        info, asked = et.read_json(et.store_info_path(work, robot)), episodes_of(args, robot)
        done = bool(info) and info["asked"] == asked and (info["masks"] or not masked(args))
        shards = max(1, args.jobs) if robot == et.SOURCE else 1
        keys = [f"generate {robot}" + (f" {i + 1}/{shards}" if shards > 1 else "") for i in range(shards)]
        for i, key in enumerate(keys):
            job = (args, robot, (i, shards))
            tasks.append(Task(key, generate_shard, job, [], done, asked * GENERATE_CPU_S / shards, robot))
        return keys

    generation(et.SOURCE)
    if not args.no_few_shot:
        generation(args.target)
    ours = []
    for row in et.rows(args.mask_robot.split(","), pool, args.only):
        deps = list(generation(et.SOURCE))
        if row.variant is not None and row.variant.pretrain:
            deps += [k for robot in pool for k in generation(robot)]
        if row.space in et.BEST_SPACES:
            deps += ours
            variant = et.Variant.parse(args.best) if args.best != "auto" else et.row_variant(work, row)
        else:
            variant = row.variant
        new = row_tasks(args, row, variant, deps)
        if row.space == "ours":
            ours += [t.key for t in new]
        tasks += new
    return tasks


def record_store(args, robot: str, reports: list[dict]) -> None:
    """The store's generation record, its CPU and wall seconds added to an earlier invocation's."""
    from e2data.store.reader import Store

    path = et.store_info_path(Path(args.work), robot)
    earlier = et.read_json(path) or {"cpu_s": 0.0, "wall_s": 0.0}
    lengths = [len(episode) for episode in Store(str(et.store_path(Path(args.work), robot)))]
    et.write_json(
        path,
        {
            "robot": robot,
            "asked": episodes_of(args, robot),
            "episodes": len(lengths),
            "steps": int(sum(lengths)),
            "masks": masked(args),
            "cpu_s": round(earlier["cpu_s"] + sum(r["cpu_s"] for r in reports), 1),
            "wall_s": round(earlier["wall_s"] + max(r["wall_s"] for r in reports), 1),
        },
    )


def schedule(args, tasks: list[Task], save) -> None:
    """Run the unfinished tasks on --jobs spawned workers (MuJoCo's EGL contexts and torch threads do not survive
    a fork), each task as soon as its dependencies are done, in the order of ``tasks``; a worker process is
    replaced after --tasks-per-worker tasks (1: nothing one phase leaks reaches the next). ``save()`` after
    every finished task."""
    finished = {t.key for t in tasks if t.done}
    pending = [t for t in tasks if not t.done]
    running: dict[str, tuple[Task, object]] = {}
    reports: dict[str, list[dict]] = {}
    jobs = max(1, args.jobs)
    context = multiprocessing.get_context("spawn")
    limit = args.tasks_per_worker or None
    with context.Pool(jobs, initializer=init_worker, initargs=(args.threads,), maxtasksperchild=limit) as pool:
        while pending or running:
            for task in list(pending):
                if len(running) < jobs and all(d in finished for d in task.deps):
                    pending.remove(task)
                    job = task.job() if callable(task.job) else task.job
                    print(f"[start {task.key}]", flush=True)
                    running[task.key] = (task, pool.apply_async(task.fn, (job,)))
            if not running:
                raise RuntimeError(f"tasks waiting on nothing that runs: {[t.key for t in pending]}")
            time.sleep(0.5)
            for key, (task, result) in list(running.items()):
                if not result.ready():
                    continue
                value = result.get()  # a worker's error stops the run here (every phase resumes)
                del running[key]
                finished.add(key)
                if task.robot is not None:
                    reports.setdefault(task.robot, []).append(value)
                    if all(t.key in finished for t in tasks if t.robot == task.robot):
                        record_store(args, task.robot, reports[task.robot])
                save()


# --------------------------------------------------------------------------- command line
def check(args) -> None:
    """One line for what this configuration cannot run, before any work: arms, masks, the init API."""
    from e2data.converters.robosuite_options import RobosuiteOptions
    from e2data.errors import E2DataError
    from e2data.sim.robosuite_env import ROBOTS

    pool = et.pool_of(vars(args))
    for robot in [*pool, args.target]:
        if robot not in ROBOTS:
            raise E2DataError(f"robot {robot!r}: expected one of {', '.join(ROBOTS)}")
    if et.SOURCE in pool:
        raise E2DataError("--pretrain-robots: UR5e is the arm every row is trained on (always in the mixture)")
    if args.target == et.SOURCE or args.target in pool:
        raise E2DataError(f"--target {args.target}: expected an arm that is neither UR5e nor in --pretrain-robots")
    masks = args.mask_robot.split(",")
    if not masks or any(m not in et.MASKS for m in masks):
        raise E2DataError(f"--mask-robot {args.mask_robot!r}: expected a comma-separated list of none, arm, robot")
    if args.best != "auto":
        try:
            et.Variant.parse(args.best)
        except ValueError as exc:
            raise E2DataError(f"--best: {exc}") from None
    if not et.rows(masks, pool, args.only):
        raise E2DataError(f"--only {args.only!r}: selects no row of {[r.key for r in et.rows(masks, pool)]}")
    if masked(args):
        from e2data.learning.dataset import DataConfig

        if "robot_mask" not in {f.name for f in dataclasses.fields(RobosuiteOptions)}:
            raise E2DataError("--mask-robot: this e2data's robosuite converter records no robot masks (robot_mask)")
        if "mask_robot" not in {f.name for f in dataclasses.fields(DataConfig)}:
            raise E2DataError("--mask-robot: this e2data's trainer has no DataConfig.mask_robot (train --mask-robot)")
    if pool:
        from e2data.learning.train import TrainConfig

        if "init" not in {f.name for f in dataclasses.fields(TrainConfig)}:
            raise E2DataError(
                "--pretrain-robots: fine-tuning a pretrained run needs TrainConfig.init (train --init), which "
                "this e2data lacks; pass --pretrain-robots '' for the UR5e-only rows"
            )
    work = Path(args.work)
    for robot in [et.SOURCE, *pool, args.target]:
        info = et.read_json(et.store_info_path(work, robot))
        if info and masked(args) and not info["masks"]:
            raise E2DataError(
                f"{et.store_path(work, robot)}: generated without robot masks, which the masked rows need; delete "
                "it and its .json to generate it again"
            )


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/bench_embodiment_transfer")
    ap.add_argument("--task", default="Lift")
    ap.add_argument("--target", default="Kinova3", help="the new arm (neither UR5e nor a pretraining arm)")
    ap.add_argument(
        "--pretrain-robots",
        default="Panda,IIWA,Jaco",
        help="the pool ('' for none; Sawyer does not load in robosuite 1.4.0 here)",
    )
    ap.add_argument("--mask-robot", default="none,arm", help="the rows' masks: a list of none, arm, robot")
    ap.add_argument("--episodes", type=int, default=40, help="UR5e training episodes (and each pool arm's)")
    ap.add_argument("--pool-episodes", type=int, default=0, help="each pool arm's episodes (0: --episodes)")
    ap.add_argument("--fewshot-episodes", type=int, default=10)
    ap.add_argument("--cameras", default="agentview,robot0_eye_in_hand")
    ap.add_argument("--size", type=int, default=64, help="render size")
    ap.add_argument(
        "--randomize-start",
        type=float,
        default=0.0,
        help="every store's EE start drawn per episode within this many metres per axis (convert robosuite's "
        "--randomize-start; the evaluations start where robosuite does)",
    )
    ap.add_argument("--image-size", type=int, default=64, help="model input size")
    ap.add_argument("--control-freq", type=float, default=20)
    ap.add_argument("--steps", type=int, default=3200, help="UR5e-only training steps")
    ap.add_argument("--pretrain-steps", type=int, default=4000, help="steps on the mixture")
    ap.add_argument("--pretrain-finetune-steps", type=int, default=800, help="then steps on UR5e")
    ap.add_argument("--pretrain-finetune-lr", type=float, default=2e-4, help="their base learning rate")
    ap.add_argument("--finetune-steps", type=int, default=300, help="few-shot steps on the target")
    ap.add_argument("--finetune-lr", type=float, default=2e-4, help="their base learning rate")
    ap.add_argument("--batch-size", type=int, default=24)
    ap.add_argument("--lr", type=float, default=8e-4)
    ap.add_argument("--lr-schedule", default="cosine", help="after warm-up: constant | cosine (to 0 at the last step)")
    ap.add_argument(
        "--random-reference",
        action="store_true",
        help="reference camera random per training sample (the trainer's default) instead of the first "
        "camera, the one the evaluation uses as reference",
    )
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--eval-chunk", type=int, default=10, help="episodes evaluated between two saves")
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--execute", type=int, default=8)
    ap.add_argument("--base-shift", default="0.2,-0.1,0")
    ap.add_argument("--base-rotate", default="0,0,30")
    ap.add_argument("--ee-rotate", default="0,90,0")
    ap.add_argument("--only", default="*", help="rows to run: shell patterns over ours/ur5e, be/pretrain-arm, ee/best")
    ap.add_argument("--best", default="auto", help="the variant of ee/ce (auto: the best of ours)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process")
    ap.add_argument("--tasks-per-worker", type=int, default=1, help="tasks before a worker is replaced (0: never)")
    ap.add_argument("--no-few-shot", action="store_true", help="skip the target's store and the few-shot cells")
    ap.add_argument("--videos", type=int, default=0, help="mp4s of the first N episodes of every cell")
    ap.add_argument("--smoke", action="store_true", help="a minimal configuration of every phase and row")
    ap.add_argument("--plan", action="store_true", help="print the phases in run order with estimated CPU; run none")
    ap.add_argument("--report-only", action="store_true", help="run nothing: print (and --write-docs) --work's table")
    add_argument(ap)
    return ap


def command_line() -> str:
    return "python benchmarks/embodiment_transfer.py " + " ".join(a for a in sys.argv[1:] if a != "--write-docs")


def report(summary: dict, args) -> None:
    """Print the table, write it to --work/table.md and, with --write-docs, into docs/performance.md and the table
    section of docs/train.md (both naming the command of the run that measured it)."""
    text = et.table(summary)
    print(text)
    Path(args.work, "table.md").write_text(text + "\n")
    if args.write_docs:
        command = summary.get("command", command_line())
        print(f"wrote {write_docs('embodiment_transfer', TITLE, text, command)}")
        et.write_train_md(TRAIN_MD, text, command)
        print(f"wrote {TRAIN_MD}")


def main() -> None:
    from e2data.errors import E2DataError

    args = parser().parse_args()
    work = Path(args.work)
    try:
        if args.report_only:
            summary = et.read_json(work / "summary.json")
            if summary is None:
                raise E2DataError(f"--report-only: no summary.json in {work} (run the benchmark there first)")
            report({**summary, **et.collect(work, summary["args"])}, args)
            return
        if args.smoke:
            vars(args).update(SMOKE, pretrain_robots=",".join(et.pool_of(vars(args))[:2]))
        check(args)
        tasks = plan(args)
        if args.plan:
            total = 0.0
            for task in tasks:
                total += 0 if task.done else task.cpu
                state = "done" if task.done else f"~{task.cpu / 60:.0f} CPU-min, {total / 3600:.2f} h so far"
                print(f"{task.key}: {state}")
            return
        t0 = time.time()
        work.mkdir(parents=True, exist_ok=True)
        run_args = {k: v for k, v in vars(args).items() if k not in ("plan", "report_only", "write_docs")}

        def save(**extra):
            summary = {**et.collect(work, run_args), "command": command_line(), **extra}
            et.write_json(work / "summary.json", summary)
            return summary

        save()
        schedule(args, tasks, save)
        report(save(wall_s=round(time.time() - t0, 1)), args)
    except E2DataError as exc:
        raise SystemExit(f"embodiment_transfer: {exc}") from None


if __name__ == "__main__":
    main()
