"""The seed paper's embodiment-transfer table in miniature, on robosuite, with e2data's own trainer.

Paper (Table "Zero-shot and few-shot results on pick place task with a new embodiment", UR5 -> Fanuc): Ours 98 ->
94 zero-shot while every other action space falls to 0; few-shot 98 against 50-92. Here:

1. generate  --episodes scripted UR5e demonstrations of --task with the agentview camera randomised per episode
             (store seed 0), and --fewshot-episodes of the new arm (--target, default Kinova3), also randomised
             and recorded in the new embodiment's frames (base shifted and rotated, EE frame redefined, as in 4:
             the few-shot data and the few-shot evaluation see the same embodiment);
2. train     one policy per action space (ours, ee, be, ce): same store, network, steps, batch and seed;
3. eval      each on UR5e (simulator seed 1: unseen scenes and camera draws), once as trained and once with the
             frames changed as in 4 (same arm: what the frame change alone does);
4. zero-shot each on the new arm with the base frame shifted and rotated and the EE frame redefined
             (--base-shift/--base-rotate/--ee-rotate, as `e2data eval robosuite`). The default EE redefinition
             is 90 deg about y (a tool axis convention change, z-forward vs x-forward): a turn about the
             approach axis z would be invisible to 'ce' on Lift, whose cube is square and whose gripper is a
             parallel jaw, so it would not test the redefinition at all;
5. few-shot  each fine-tuned (resumed with the same optimiser, normalisation and learning rate) for
             --finetune-steps on the new arm's demonstrations, evaluated as in 4.

--jobs N runs the generation shards and the action spaces in N processes (spawned; each with --threads torch
threads); training starts as soon as the UR5e store is complete, fine-tuning waits for the new arm's store.
Every phase's wall and CPU seconds are measured inside the process that ran it (CPU = process time of all its
threads), so parallel phases overlap in wall time; the total wall time is reported apart.

Prints a markdown table with episode counts and the wall and CPU seconds of every phase, writes summary.json
into --work and, with --write-docs, the table into its section of docs/performance.md (benchmarks/report.py).
Re-running with the same --work reuses finished phases (stores resume, finished checkpoints and evaluations
are kept).

    python benchmarks/embodiment_transfer.py --work /tmp/et --jobs 2 [--write-docs]   # all four spaces, ~2 CPU-hours
    python benchmarks/embodiment_transfer.py --work /tmp/et --spaces ours,be --jobs 2   # ~1 CPU-hour
    python benchmarks/embodiment_transfer.py --work /tmp/et-smoke --episodes 2 --fewshot-episodes 1 \\
        --steps 20 --finetune-steps 10 --eval-episodes 1 --max-steps 20                  # smoke run
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from report import add_argument, emit  # noqa: E402  (benchmarks/report.py)

SPACES = ("ours", "ee", "be", "ce")


class Timer:
    """Wall and CPU seconds of one phase in this process (CPU = process time of all its threads)."""

    def __enter__(self):
        self.wall, self.cpu = time.time(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.seconds = {"wall_s": round(time.time() - self.wall, 1), "cpu_s": round(time.process_time() - self.cpu, 1)}


def _init_worker(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


def reframe(episode, frames):
    """The episode as the embodiment ``frames`` (a ``rollout.Embodiment``) records it: every camera pose
    g_b T_base_cam, every EE pose g_b T_base_ee g_e (the transforms ``e2data eval`` applies to what the policy
    sees), so that demonstrations of the new arm are in the same frames as its evaluation."""
    import numpy as np

    from e2data import geometry

    episode.ee_pose = frames.ee(episode.ee_pose)
    if episode.ee_pose_cmd is not None:
        episode.ee_pose_cmd = frames.ee(episode.ee_pose_cmd)
    for camera in episode.cameras.values():
        camera.T_base_cam = frames.camera(camera.T_base_cam)
    world_base = episode.metadata.get("T_world_base")
    if world_base is not None:
        episode.metadata["T_world_base"] = (np.asarray(world_base) @ geometry.inv(frames.g_base)).tolist()
    episode.metadata["frames_redefined"] = frames.describe()
    return episode


def generate_shard(job) -> dict:
    """One shard of one robot's store (``pipeline.run_conversion`` is shard-safe: shards write one store)."""
    from e2data.converters import make_converter
    from e2data.episode import Episode
    from e2data.pipeline import run_conversion

    args, robot, episodes, store, shard, frames = job
    with Timer() as timer:
        conv = make_converter(
            "robosuite",
            generate=True,
            robot=robot,
            task=args.task,
            episodes=episodes,
            randomize_camera=True,
            cameras=args.cameras.split(","),
            size=args.size,
            seed=0,
            control_freq=args.control_freq,
        )
        if not frames.identity:
            episodes_of, run_options = conv.episodes, conv.run_options
            conv.episodes = lambda items: (
                (item, reframe(ep, frames) if isinstance(ep, Episode) else ep) for item, ep in episodes_of(items)
            )
            conv.run_options = lambda: {**run_options(), "frames": frames.describe()}
        report = run_conversion(conv, str(store), shard=shard, success_only=True)
        conv.close()
    done_marker(store, shard).write_text(report.summary() + "\n")
    print(f"[generate {robot} shard {shard[0]}/{shard[1]}] {report.summary()} {timer.seconds}", flush=True)
    return {
        "robot": robot,
        "written": report.written,
        "already_done": report.already_done,
        "not_successful_skipped": report.skipped_unsuccessful,
        "steps": report.steps,
        **timer.seconds,
    }


def done_marker(store: Path, shard: tuple[int, int]) -> Path:
    """Written when a generation shard finished in this invocation (``main`` removes old ones first)."""
    return Path(f"{store}.shard{shard[0]}of{shard[1]}.done")


def store_steps(store: Path) -> tuple[int, int]:
    """(episodes, steps) in a store."""
    from e2data.store.reader import Store

    lengths = [len(episode) for episode in Store(str(store))]
    return len(lengths), int(sum(lengths))


def train_space(args, space: str, store: Path, run: Path) -> dict:
    from e2data.learning.dataset import DataConfig
    from e2data.learning.policy import PolicyConfig
    from e2data.learning.train import CHECKPOINT, TrainConfig, load_checkpoint, train

    start = int(load_checkpoint(run)["step"]) if (run / CHECKPOINT).exists() else 0
    if start >= args.steps:
        return {"steps": start, "reused": True}
    data = DataConfig(
        stores=[str(store)],
        cameras=args.cameras.split(","),
        image_size=args.image_size,
        horizon=args.horizon,
        action_space=space,
        val_fraction=0.1,
        shuffle_cameras=args.random_reference,
    )
    policy = PolicyConfig(hidden=96, channels=(16, 32, 64, 96), context_layers=2, head_layers=3)
    cfg = TrainConfig(
        out=str(run),
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        warmup=100,
        lr_schedule=args.lr_schedule,
        threads=args.threads,
        val_every=max(50, args.steps // 4),
        checkpoint_every=max(50, args.steps // 4),
    )
    result = train(data, policy, cfg, resume=start > 0)
    return {"steps": result.step, "resumed_from": start, "loss": round(result.loss, 4), "val_loss": result.val_loss}


def finetune_space(args, source: Path, store: Path, run: Path) -> dict:
    """Continue the source run on the new arm's store: same optimiser state and normalisation, at the source
    run's base learning rate held constant (the source's cosine decay has reached 0 at its last step)."""
    import torch

    from e2data.learning.dataset import DataConfig
    from e2data.learning.policy import PolicyConfig
    from e2data.learning.train import CHECKPOINT, TrainConfig, load_checkpoint, train

    ck = load_checkpoint(source)
    total = int(ck["step"]) + args.finetune_steps
    if (run / CHECKPOINT).exists() and load_checkpoint(run)["step"] >= total:
        return {"steps": args.finetune_steps, "reused": True}
    if not (run / CHECKPOINT).exists():
        run.mkdir(parents=True, exist_ok=True)
        ck["data"] = {**ck["data"], "stores": [str(store)], "weights": None}
        ck["train"] = {**ck["train"], "lr_schedule": "constant"}  # a decayed source run would fine-tune at lr 0
        torch.save(ck, run / CHECKPOINT)
    cfg = TrainConfig(
        out=str(run),
        steps=total,
        threads=args.threads,
        val_every=max(25, args.finetune_steps // 2),
        checkpoint_every=max(25, args.finetune_steps // 2),
    )
    result = train(DataConfig(**ck["data"]), PolicyConfig.from_dict(ck["policy"]), cfg, resume=True)
    return {"steps": args.finetune_steps, "loss": round(result.loss, 4), "val_loss": result.val_loss}


def evaluate(args, run: Path, robot: str, embodiment, out: Path) -> dict:
    from e2data.learning.rollout_robosuite import evaluate_robosuite

    done = out / "results.json"
    if done.exists():
        return {**json.loads(done.read_text()), "reused": True}
    result = evaluate_robosuite(
        str(run),
        robot,
        args.task,
        args.eval_episodes,
        seed=1,
        max_steps=args.max_steps,
        execute=args.execute,
        embodiment=embodiment,
        randomize_camera=True,
        size=args.size,
        control_freq=args.control_freq,
        out=str(out),
        videos=args.videos,
    )
    summary = {k: v for k, v in result.to_dict().items() if k != "per_episode"}
    summary["successes_by_episode"] = [e.success for e in result.episodes]
    out.mkdir(parents=True, exist_ok=True)
    done.write_text(json.dumps(summary, indent=2))
    print(f"[eval {run.name} on {robot}] {summary['successes']}/{summary['episodes']}; {result.embodiment}", flush=True)
    return summary


def wait_for(store: Path) -> Path:
    """The new arm's store once its generation (running in another worker) has finished."""
    while not done_marker(store, (0, 1)).exists():
        time.sleep(5)
    return store


def run_space(job) -> dict:
    """Train, evaluate, zero-shot, fine-tune and few-shot one action space; results and phase timings
    (phases whose result was reused from an earlier run report no timing)."""
    from e2data.learning.rollout import Embodiment

    args, space, changed = job
    work = Path(args.work)
    source_store, target_store = work / "ur5e.zarr", work / f"{args.target.lower()}.zarr"
    run, fine = work / f"run-{space}", work / f"run-{space}-fewshot"
    out: dict = {"phases": {}}
    steps = [
        ("train", f"train {space}", lambda: train_space(args, space, source_store, run)),
        (
            "eval_source",
            f"eval {space} on UR5e",
            lambda: evaluate(args, run, "UR5e", Embodiment(), work / f"eval-{space}-ur5e"),
        ),
        (
            "eval_frames",
            f"frames changed {space} on UR5e",
            lambda: evaluate(args, run, "UR5e", changed, work / f"eval-{space}-frames"),
        ),
        (
            "eval_zero_shot",
            f"zero-shot {space} on {args.target}",
            lambda: evaluate(args, run, args.target, changed, work / f"eval-{space}-zero-shot"),
        ),
        ("finetune", f"fine-tune {space}", lambda: finetune_space(args, run, wait_for(target_store), fine)),
        (
            "eval_few_shot",
            f"few-shot {space} on {args.target}",
            lambda: evaluate(args, fine, args.target, changed, work / f"eval-{space}-few-shot"),
        ),
    ]
    if args.no_few_shot:
        steps = steps[:4]
    for key, phase, step in steps:
        with Timer() as timer:
            out[key] = step()
        if not out[key].pop("reused", False):
            out["phases"][phase] = timer.seconds
            print(f"[{phase}] {timer.seconds}", flush=True)
    return {"space": space, **out}


def table(summary: dict) -> str:
    args = summary["args"]
    rows = [
        "| action space | UR5e (own embodiment) | UR5e, frames changed | zero-shot: "
        + args["target"]
        + ", frames changed | few-shot: "
        + args["target"]
        + " after fine-tuning |",
        "|---|---|---|---|---|",
    ]

    def cell(key, space):
        r = summary.get(key, {}).get(space)
        return f"{100 * r['success_rate']:.0f} % ({r['successes']}/{r['episodes']})" if r else "not run"

    for space in SPACES:
        rows.append(
            f"| {space} | {cell('eval_source', space)} | {cell('eval_frames', space)} "
            f"| {cell('eval_zero_shot', space)} | {cell('eval_few_shot', space)} |"
        )
    phases = "; ".join(
        f"{name} {p['wall_s']:.0f} s wall / {p['cpu_s']:.0f} s CPU" for name, p in summary.get("phases", {}).items()
    )
    data = summary.get("data", {})
    source = data.get("source", {})
    reference = (
        "random per sample"
        if args.get("random_reference", True)
        else args["cameras"].split(",")[0] + " (as in evaluation)"
    )
    lines = [
        f"Task {args['task']}; training data: {source.get('episodes', '?')} successful UR5e episodes of "
        f"{source.get('asked', '?')} generated ({source.get('steps', '?')} steps), "
        + (
            f"fine-tuning data: {data['target']['episodes']} of {data['target']['asked']} {args['target']} episodes "
            f"({data['target']['steps']} steps, recorded in the changed frames)"
            if "target" in data
            else "no fine-tuning data"
        )
        + f"; store seed 0, evaluation seed 1 (unseen scenes and camera draws), agentview randomised in both; "
        f"cameras {args['cameras']} rendered at {args['size']} px, model input {args['image_size']} px, horizon "
        f"{args['horizon']}, reference camera "
        f"{reference}; {args['steps']} training steps of batch {args['batch_size']} (lr {args['lr']}, "
        f"{args.get('lr_schedule', 'constant')} schedule, training seed 0) per action space, then "
        f"{args['finetune_steps']} fine-tuning steps; {args['eval_episodes']} evaluation episodes per cell (at most "
        f"{args['max_steps']} steps, {args['execute']} executed per prediction); zero-shot "
        f"and few-shot frames: base shifted {args['base_shift']} m, rotated {args['base_rotate']} deg, EE rotated "
        f"{args['ee_rotate']} deg.",
        "",
        *rows,
        "",
        f"Time per phase ({args['jobs']} parallel jobs, {args['threads']} torch thread(s) each; wall times of parallel "
        f"phases overlap): {phases}. "
        + (f"Total wall time {summary['wall_s']:.0f} s." if "wall_s" in summary else "The run had not finished."),
    ]
    return "\n".join(lines)


def report(summary: dict, args: argparse.Namespace, work: Path) -> None:
    text = table(summary)
    (work / "table.md").write_text(text + "\n")
    title = "Embodiment transfer in robosuite (the paper's table in miniature)"
    emit(args, "embodiment_transfer", title, text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/bench_embodiment_transfer")
    ap.add_argument("--task", default="Lift")
    ap.add_argument("--target", default="Kinova3", help="the new arm")
    ap.add_argument("--episodes", type=int, default=40, help="UR5e training episodes")
    ap.add_argument("--fewshot-episodes", type=int, default=10)
    ap.add_argument("--cameras", default="agentview,robot0_eye_in_hand")
    ap.add_argument("--size", type=int, default=64, help="render size")
    ap.add_argument("--image-size", type=int, default=64, help="model input size")
    ap.add_argument("--control-freq", type=float, default=20)
    ap.add_argument("--steps", type=int, default=3200)
    ap.add_argument("--finetune-steps", type=int, default=300)
    ap.add_argument("--batch-size", type=int, default=24)
    ap.add_argument("--lr", type=float, default=8e-4)
    ap.add_argument("--lr-schedule", default="cosine", help="after warm-up: constant | cosine (to 0 at --steps)")
    ap.add_argument(
        "--random-reference",
        action="store_true",
        help="reference camera random per training sample (the trainer's default) instead of the first "
        "camera, the one the evaluation uses as reference",
    )
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--execute", type=int, default=8)
    ap.add_argument("--base-shift", default="0.2,-0.1,0")
    ap.add_argument("--base-rotate", default="0,0,30")
    ap.add_argument("--ee-rotate", default="0,90,0")
    ap.add_argument("--spaces", default=",".join(SPACES))
    ap.add_argument("--jobs", type=int, default=1, help="processes for generation shards and action spaces")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process")
    ap.add_argument(
        "--no-few-shot",
        action="store_true",
        help="skip the new arm's demonstrations, fine-tuning and few-shot evaluation (a later run "
        "without it adds them and reuses everything finished)",
    )
    ap.add_argument("--videos", type=int, default=0)
    add_argument(ap)
    ap.add_argument(
        "--report-only", action="store_true", help="run nothing: print (and --write-docs) the table of --work"
    )
    args = ap.parse_args()
    if args.report_only:
        work = Path(args.work)
        summary = json.loads((work / "summary.json").read_text())
        for key, suffix in (
            ("eval_source", "ur5e"),
            ("eval_frames", "frames"),
            ("eval_zero_shot", "zero-shot"),
            ("eval_few_shot", "few-shot"),
        ):
            for space in SPACES:  # cells finished by a run still going (its summary has whole spaces only)
                done = work / f"eval-{space}-{suffix}" / "results.json"
                if space not in summary.get(key, {}) and done.exists():
                    summary.setdefault(key, {})[space] = json.loads(done.read_text())
        report(summary, args, work)
        return

    from e2data.learning.rollout import Embodiment

    t0 = time.time()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    path = work / "summary.json"
    summary = json.loads(path.read_text()) if path.exists() else {}
    summary["args"] = vars(args)
    spaces = [s for s in args.spaces.split(",") if s]
    vec = lambda text: tuple(float(x) for x in text.split(","))  # noqa: E731
    changed = Embodiment(vec(args.base_shift), vec(args.base_rotate), vec(args.ee_rotate))
    source_store, target_store = work / "ur5e.zarr", work / f"{args.target.lower()}.zarr"

    def save():
        path.write_text(json.dumps(summary, indent=2))

    jobs = max(1, args.jobs)
    shards = [(args, "UR5e", args.episodes, source_store, (i, jobs), Embodiment()) for i in range(jobs)]
    shards.append((args, args.target, args.fewshot_episodes, target_store, (0, 1), changed))
    phases = summary.setdefault("phases", {})
    for marker in work.glob("*.done"):
        marker.unlink()

    def record(robot: str, key: str, reports: list[dict], store: Path) -> None:
        if any(r["written"] for r in reports):  # else the phase was reused: keep its earlier timing
            phases[f"generate {robot}"] = {
                "wall_s": max(r["wall_s"] for r in reports),
                "cpu_s": round(sum(r["cpu_s"] for r in reports), 1),
            }
        episodes, steps = store_steps(store)
        summary.setdefault("data", {})[key] = {
            "robot": robot,
            "episodes": episodes,
            "steps": steps,
            "asked": args.episodes if key == "source" else args.fewshot_episodes,
        }
        save()

    context = multiprocessing.get_context("spawn")  # MuJoCo's EGL context and torch threads do not survive fork
    with context.Pool(jobs, initializer=_init_worker, initargs=(args.threads,), maxtasksperchild=1) as pool:
        source_jobs = [pool.apply_async(generate_shard, (shard,)) for shard in shards[:-1]]
        # the spaces wait for the new arm's store before fine-tuning
        target_job = None if args.no_few_shot else pool.apply_async(generate_shard, (shards[-1],))
        record("UR5e", "source", [job.get() for job in source_jobs], source_store)
        results = pool.imap_unordered(run_space, [(args, space, changed) for space in spaces])
        if target_job is not None:
            record(args.target, "target", [target_job.get()], target_store)
        for result in results:
            space = result.pop("space")
            for phase, seconds in result.pop("phases").items():
                earlier = phases.get(phase)
                if phase.startswith("train ") and result["train"].get("resumed_from") and earlier:
                    seconds = {k: round(seconds[k] + earlier[k], 1) for k in seconds}  # a resumed run adds up
                phases[phase] = seconds
            for key, value in result.items():
                summary.setdefault(key, {})[space] = value
            save()
    summary["wall_s"] = round(time.time() - t0, 1)  # of this invocation (a resumed run reuses finished phases)
    save()
    report(summary, args, work)
    shutil.copy(path, work / "summary.final.json")


if __name__ == "__main__":
    main()
