"""The phases of ``embodiment_transfer.py``, each run in a worker process: generate a store (``generate_shard``),
train and evaluate a row's policy (``run_row``), fine-tune it on the target arm and evaluate it there
(``run_few_shot``). Each phase leaves its artifact in --work (``embodiment_transfer_table``: a run's bench.json,
an evaluation's results.json) and resumes from it: a run from its last checkpoint, an evaluation from its last
chunk of episodes.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import embodiment_transfer_table as et  # noqa: E402  (benchmarks/, beside this file)


class Timer:
    """Wall and CPU seconds of one phase in this process (CPU = process time of all its threads)."""

    def __enter__(self):
        self.wall, self.cpu = time.time(), time.process_time()
        return self

    def elapsed(self) -> dict:
        return {"wall_s": time.time() - self.wall, "cpu_s": time.process_time() - self.cpu}

    def __exit__(self, *exc):
        self.seconds = self.elapsed()


def init_worker(threads: int) -> None:
    """A worker process's start: ``threads`` torch intra-op threads."""
    import torch

    torch.set_num_threads(threads)


def _vec(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(","))


def changed_frames(args):
    from e2data.learning.rollout import Embodiment

    return Embodiment(_vec(args.base_shift), _vec(args.base_rotate), _vec(args.ee_rotate))


def masked(args) -> bool:
    """Whether the stores record robot masks: when any row asks for a mask."""
    return any(m != "none" for m in args.mask_robot.split(","))


def episodes_of(args, robot: str) -> int:
    if robot == et.SOURCE:
        return args.episodes
    return args.fewshot_episodes if robot == args.target else args.pool_episodes or args.episodes


# --------------------------------------------------------------------------- phases (run in worker processes)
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
    from e2data.learning.rollout import Embodiment
    from e2data.pipeline import run_conversion

    args, robot, shard = job
    store = et.store_path(Path(args.work), robot)
    frames = changed_frames(args) if robot == args.target else Embodiment()
    with Timer() as timer:
        conv = make_converter(
            "robosuite",
            generate=True,
            robot=robot,
            task=args.task,
            episodes=episodes_of(args, robot),
            randomize_camera=True,
            cameras=args.cameras.split(","),
            size=args.size,
            seed=0,
            control_freq=args.control_freq,
            **({"robot_mask": True} if masked(args) else {}),
            **({"randomize_start": args.randomize_start} if getattr(args, "randomize_start", 0) else {}),
        )
        if not frames.identity:
            episodes, run_options = conv.episodes, conv.run_options
            conv.episodes = lambda items: (
                (item, reframe(ep, frames) if isinstance(ep, Episode) else ep) for item, ep in episodes(items)
            )
            conv.run_options = lambda: {**run_options(), "frames": frames.describe()}
        report = run_conversion(conv, str(store), shard=shard, success_only=True)
        conv.close()
    print(f"[generate {robot} shard {shard[0]}/{shard[1]}] {report.summary()} {timer.seconds}", flush=True)
    return {"written": report.written, "skipped_unsuccessful": report.skipped_unsuccessful, **timer.seconds}


class _Progress:
    """``train``'s progress callback: writes the run's bench.json (CPU and wall seconds so far, this invocation's
    added to the earlier ones) every 25 steps, so a killed invocation's work is counted."""

    def __init__(self, path: Path, record: dict):
        self.path, self.record, self.timer, self.calls = path, record, Timer().__enter__(), 0

    def seconds(self) -> dict:
        now = self.timer.elapsed()
        return {k: round(self.record.get(k, 0.0) + now[k], 1) for k in ("cpu_s", "wall_s")}

    def __call__(self, advance, description, total=None):
        self.calls += 1
        if self.calls % 25 == 0:
            et.write_json(self.path, {**self.record, **self.seconds()})


def _data_config(args, space: str, mask: str, stores: list[Path]):
    from e2data.learning.dataset import DataConfig

    episodes = len(stores) * max(args.episodes, args.pool_episodes)
    return DataConfig(
        stores=[str(s) for s in stores],
        cameras=args.cameras.split(","),
        image_size=args.image_size,
        horizon=args.horizon,
        action_space=space,
        val_fraction=0.1,
        shuffle_cameras=args.random_reference,
        cache_episodes=max(128, episodes + 1),  # the mixture's episodes all stay cached (as one store's do)
        **({"mask_robot": mask} if mask != "none" else {}),
    )


def train_run(
    args, space: str, mask: str, stores: list[Path], run: Path, steps: int, lr: float, init: Path | None = None
):
    """Train ``run`` to ``steps`` at base learning rate ``lr`` (resuming its checkpoint) on ``stores``; ``init``:
    start from that run's weights and normalisation with a fresh optimiser (``TrainConfig.init``). Writes
    bench.json (steps, loss, CPU and wall seconds)."""
    from e2data.learning.policy import PolicyConfig
    from e2data.learning.train import CHECKPOINT, TrainConfig, load_checkpoint, train

    record = et.read_json(run / "bench.json") or {"steps": 0, "cpu_s": 0.0, "wall_s": 0.0}
    start = int(load_checkpoint(run)["step"]) if (run / CHECKPOINT).exists() else 0
    if start >= steps:
        et.write_json(run / "bench.json", {**record, "steps": start})
        return
    policy = PolicyConfig(hidden=96, channels=(16, 32, 64, 96), context_layers=2, head_layers=3)
    cfg = TrainConfig(
        out=str(run),
        steps=steps,
        batch_size=args.batch_size,
        lr=lr,
        warmup=100,
        lr_schedule=args.lr_schedule,
        threads=args.threads,
        val_every=max(50, steps // 4),
        checkpoint_every=max(50, min(500, steps // 4)),  # when results are saved, not what they are
        **({"init": str(init)} if init is not None and start == 0 else {}),
    )
    progress = _Progress(run / "bench.json", {**record, "resumed_from": start})
    result = train(_data_config(args, space, mask, stores), policy, cfg, resume=start > 0, progress=progress)
    et.write_json(
        run / "bench.json",
        {**progress.record, "steps": result.step, "loss": round(result.loss, 4), "val_loss": result.val_loss}
        | progress.seconds(),
    )


def finetune_run(args, space: str, mask: str, source: Path, store: Path, run: Path) -> None:
    """Fine-tune the source run on the new arm's store for --finetune-steps: its weights and normalisation with a
    fresh optimiser (``TrainConfig.init``) at --finetune-lr, with the usual warm-up and cosine decay, as the
    pretrained rows' UR5e stage. (This phase's first recipe resumed the source at its peak --lr held constant:
    that undid the source's annealing, 0/50 few-shot against 13/50 zero-shot on the first row.)"""
    train_run(args, space, mask, [store], run, args.finetune_steps, args.finetune_lr, init=source)


def evaluate(args, run: Path, robot: str, embodiment, out: Path) -> None:
    """--eval-episodes closed-loop episodes of ``run`` on ``robot``, in chunks of --eval-chunk, each chunk's
    outcomes appended to results.json (episode i is the same whichever chunk runs it)."""
    from e2data.errors import E2DataError
    from e2data.learning.rollout_robosuite import evaluate_robosuite

    trained = et.read_json(run / "bench.json")["steps"]
    res = et.read_json(out / "results.json") or {
        "robot": robot,
        "embodiment": embodiment.describe(),
        "trained_steps": trained,
        "successes_by_episode": [],
        "steps_by_episode": [],
        "cpu_s": 0.0,
        "wall_s": 0.0,
    }
    if res["trained_steps"] != trained:
        raise E2DataError(
            f"{out}: results of {run.name} at step {res['trained_steps']}, the run is now at step {trained}; "
            "delete the folder to evaluate the new policy"
        )
    while (start := len(res["successes_by_episode"])) < args.eval_episodes:
        count = min(args.eval_chunk, args.eval_episodes - start)
        with Timer() as timer:
            result = evaluate_robosuite(
                str(run),
                robot,
                args.task,
                count,
                seed=1,
                start=start,
                max_steps=args.max_steps,
                execute=args.execute,
                embodiment=embodiment,
                randomize_camera=True,
                size=args.size,
                control_freq=args.control_freq,
                out=str(out),
                videos=max(0, args.videos - start),
            )
        res["successes_by_episode"] += [bool(e.success) for e in result.episodes]
        res["steps_by_episode"] += [int(e.steps) for e in result.episodes]
        res["successes"], res["episodes"] = sum(res["successes_by_episode"]), len(res["successes_by_episode"])
        for key, value in timer.seconds.items():
            res[key] = round(res[key] + value, 1)
        out.mkdir(parents=True, exist_ok=True)
        et.write_json(out / "results.json", res)
        print(f"[eval {out.name}] {res['successes']}/{res['episodes']}", flush=True)


def run_row(job) -> None:
    """A row's training (pretraining and fine-tuning on UR5e, or training on UR5e) and its three evaluations of
    that policy: UR5e, zero-shot on the target (frames changed), UR5e with the frames changed."""
    from e2data.learning.rollout import Embodiment

    args, space, name = job
    work, variant = Path(args.work), et.Variant.parse(name)
    run, ur5e = et.run_dir(work, space, variant), et.store_path(work, et.SOURCE)
    if variant.pretrain:
        pretrained = et.pretrain_dir(work, space, variant.mask)
        mixture = [et.store_path(work, r) for r in et.pool_of(vars(args))] + [ur5e]
        train_run(args, space, variant.mask, mixture, pretrained, args.pretrain_steps, args.lr)
        steps, lr = args.pretrain_finetune_steps, args.pretrain_finetune_lr
        train_run(args, space, variant.mask, [ur5e], run, steps, lr, init=pretrained)
    else:
        train_run(args, space, variant.mask, [ur5e], run, args.steps, args.lr)
    changed = changed_frames(args)
    evaluate(args, run, et.SOURCE, Embodiment(), et.eval_dir(work, space, variant, "eval_source"))
    evaluate(args, run, args.target, changed, et.eval_dir(work, space, variant, "eval_zero_shot"))
    evaluate(args, run, et.SOURCE, changed, et.eval_dir(work, space, variant, "eval_frames"))


def run_few_shot(job) -> None:
    """A row's few-shot fine-tuning on the target's store and its evaluation there (frames changed)."""
    args, space, name = job
    work, variant = Path(args.work), et.Variant.parse(name)
    fine = et.fewshot_dir(work, space, variant)
    finetune_run(args, space, variant.mask, et.run_dir(work, space, variant), et.store_path(work, args.target), fine)
    evaluate(args, fine, args.target, changed_frames(args), et.eval_dir(work, space, variant, "eval_few_shot"))
