"""End to end: expert demonstrations -> store -> `e2data train` -> closed-loop success in Meta-world.

Generates --episodes expert episodes of one easy task (default button-press-topdown-v3, 2 fixed cameras),
trains the camera-relative diffusion policy on CPU, then evaluates it in closed loop on unseen task
variations (simulator seed 1; the store uses seed 0) and again with a changed embodiment (base frame
shifted and rotated, EE frame rotated). For the 'ours' action space the two success rates must be the same;
for a base-frame baseline (``--action-space be``) the changed embodiment is the comparison the paper makes.
Prints the time and result of each phase as a table and writes summary.json into --work.

    python benchmarks/train_metaworld.py --work /tmp/bench_mw [--write-docs]     # ~40 min on 2 busy CPU cores
    python benchmarks/train_metaworld.py --steps 200 --episodes 10 --eval-episodes 4   # smoke run

    python benchmarks/train_metaworld.py --image-format av1   # the same, trained from an AV1 copy of the store

Re-running with the same --work reuses the generated episodes (the conversion resumes) and, when the run
directory holds a finished checkpoint, the trained policy. ``--image-format av1|h264`` transcodes the store
(``e2data curate --image-format``, ``--crf``/``--gop`` as there) into ``store-<format>.zarr`` and trains and
evaluates from it with the same seeds, in its own run and eval folders: the JPEG store's run is its baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/bench_train_metaworld")
    ap.add_argument("--task", default="button-press-topdown-v3")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--cameras", default="corner,corner2")
    ap.add_argument("--size", type=int, default=96, help="render size of the store")
    ap.add_argument("--image-size", type=int, default=64, help="model input size")
    ap.add_argument("--steps", type=int, default=2500)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--action-space", default="ours")
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--eval-seed", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=150)
    ap.add_argument("--execute", type=int, default=8)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--skip-changed", action="store_true", help="skip the changed-embodiment evaluation")
    ap.add_argument("--phases", default="generate,train,eval", help="comma-separated subset to run")
    ap.add_argument("--image-format", default="jpeg", help="train from a copy of the store in this format")
    ap.add_argument("--crf", type=int, default=None, help="video rate factor of that copy (the codec's default)")
    ap.add_argument("--gop", type=int, default=None, help="frames per GOP of that copy (the codec's default)")
    add_argument(ap)
    args = ap.parse_args()

    import torch

    from e2data.converters import make_converter
    from e2data.learning.checkpoint import CHECKPOINT, load_checkpoint
    from e2data.learning.dataset import DataConfig
    from e2data.learning.policy import PolicyConfig
    from e2data.learning.rollout import Embodiment, PolicyRunner, evaluate_metaworld
    from e2data.learning.train import TrainConfig, train
    from e2data.pipeline import run_conversion

    torch.set_num_threads(args.threads)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    store, run = work / "store.zarr", work / f"run-{args.action_space}"
    fmt = args.image_format
    tag = "" if fmt == "jpeg" else f"-{fmt}"  # the run and eval folders of a transcoded copy
    run = run.with_name(run.name + tag)
    cams = args.cameras.split(",")
    summary: dict = {"task": args.task, "episodes": args.episodes, "cameras": cams, "action_space": args.action_space}
    summary["image_format"] = fmt
    before = work / f"summary{tag}.json"  # a re-run reuses finished phases: their times are the first run's
    earlier = json.loads(before.read_text()) if before.is_file() else {}
    if tag and (work / "summary.json").is_file():  # a copy's episodes are the JPEG run's: its generation time
        earlier["generate_s"] = json.loads((work / "summary.json").read_text()).get("generate_s")

    def timed(key: str, seconds: float, reused: bool) -> None:
        summary[key] = earlier[key] if reused and key in earlier else round(seconds, 1)

    phases = set(args.phases.split(","))
    t0 = time.time()
    conv = make_converter(
        "metaworld",
        tasks=[args.task],
        episodes=args.episodes,
        cameras=cams,
        size=args.size,
        max_steps=200,
        steps_after_success=8,
    )
    rep = run_conversion(conv, str(store))
    timed("generate_s", time.time() - t0, rep.written == 0)
    print(f"[generate] {rep.summary()} in {summary['generate_s']} s", flush=True)
    if fmt != "jpeg":  # the same episodes, transcoded (curate --image-format)
        t0 = time.time()
        copy = work / f"store-{fmt}.zarr"
        rep = run_conversion(
            make_converter("store", input=str(store)), str(copy), encoding=fmt, crf=args.crf, gop=args.gop
        )
        timed("transcode_s", time.time() - t0, rep.written == 0)
        summary["frame_bytes"] = {"jpeg": _frame_bytes(store), fmt: _frame_bytes(copy)}
        print(f"[transcode] {rep.summary()} in {summary['transcode_s']} s; frames {summary['frame_bytes']}", flush=True)
        store = copy
    if "train" not in phases:
        return

    t0 = time.time()
    done = (run / CHECKPOINT).exists() and load_checkpoint(run)["step"] >= args.steps
    if not done:
        resume = (run / CHECKPOINT).exists()
        data = DataConfig(
            stores=[str(store)],
            cameras=cams,
            max_cameras=len(cams),
            image_size=args.image_size,
            horizon=args.horizon,
            action_space=args.action_space,
            val_fraction=0.1,
        )
        pol = PolicyConfig(hidden=96, channels=(16, 32, 64, 96), context_layers=2, head_layers=3)
        cfg = TrainConfig(
            out=str(run),
            steps=args.steps,
            batch_size=args.batch_size,
            lr=args.lr,
            warmup=100,
            threads=args.threads,
            workers=args.workers,
            val_every=250,
            checkpoint_every=250,
        )
        if sys.stderr.isatty():
            from e2data.commands.common import progress_callback

            with progress_callback("training") as progress:
                r = train(data, pol, cfg, resume=resume, progress=progress)
        else:
            r = train(data, pol, cfg, resume=resume)
        print(f"[train] {r.step} steps, loss {r.loss:.4f}, val loss {r.val_loss}", flush=True)
    timed("train_s", time.time() - t0, done)
    ck = load_checkpoint(run)
    summary["train_steps"] = ck["step"]
    print(f"[train] {summary['train_s']} s", flush=True)

    if "eval" not in phases:
        return
    runner = PolicyRunner(ck)
    conds = [("identity", Embodiment())]
    if not args.skip_changed:
        conds.append(
            (
                "changed",
                Embodiment(base_shift=(0.3, -0.2, 0.1), base_rotate=(0.0, 0.0, 45.0), ee_rotate=(0.0, 0.0, 90.0)),
            )
        )
    for name, emb in conds:
        t0 = time.time()
        res = evaluate_metaworld(
            None,
            args.task,
            args.eval_episodes,
            seed=args.eval_seed,
            max_steps=args.max_steps,
            execute=args.execute,
            embodiment=emb,
            out=str(work / f"eval-{name}{tag}"),
            videos=2 if name == "identity" else 0,
            runner=runner,
            size=args.size,
        )
        summary[f"eval_{name}"] = {
            **{k: v for k, v in res.to_dict().items() if k != "per_episode"},
            "successes_by_episode": [e.success for e in res.episodes],
            "seconds": round(time.time() - t0, 1),
            "embodiment": emb.describe(),
        }
        print(
            f"[eval {name}] success rate {res.success_rate:.1%} ({sum(e.success for e in res.episodes)}/"
            f"{len(res.episodes)}) in {time.time() - t0:.0f} s; {emb.describe()}",
            flush=True,
        )
    baseline = work / "summary.json"  # the JPEG store's run in this --work: the video copy's baseline
    if tag and baseline.is_file():
        jpeg = json.loads(baseline.read_text())
        if jpeg.get("eval_identity") and jpeg.get("train_steps") == summary.get("train_steps"):
            summary["jpeg_eval_identity"] = jpeg["eval_identity"]
    (work / f"summary{tag}.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    title = f"Meta-world end to end, `{args.action_space}`" + (f", trained from {fmt} frames" if tag else "")
    emit(args, f"train_metaworld-{args.action_space}{tag}", title, body(summary))


def _frame_bytes(path: Path) -> int:
    """The stored bytes of every committed frame (JPEG images or video packets) of a store."""
    import e2data

    s = e2data.open_store(str(path))
    return int(sum(seg.frame_index(c)[:, 1].sum() for seg in s.segments for c in seg.info.cameras))


def body(summary: dict) -> str:
    """The phases' times and results as a Markdown table."""
    rows = [
        [f"generate {summary['episodes']} expert episodes", f"{summary['generate_s']:,.0f} s", ""],
        [f"train {summary['train_steps']:,} steps", f"{summary['train_s']:,.0f} s", ""],
    ]
    fmt = summary.get("image_format", "jpeg")
    evals = [("eval_identity", None), ("eval_changed", None), ("jpeg_eval_identity", "baseline")]
    for key, kind in evals:
        r = summary.get(key)
        if r:
            wins, n = sum(r["successes_by_episode"]), len(r["successes_by_episode"])
            lo, hi = wilson(wins, n)
            if kind == "baseline":
                label = f"baseline: the JPEG store's policy (same seeds, steps and {n} variations)"
            elif key == "eval_identity":
                label = f"eval, {n} unseen variations"
            else:
                label = f"eval, the same, {r['embodiment']}"
            result = f"{100 * wins / n:.0f} % success ({wins}/{n}; 95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"
            rows.append([label, f"{r['seconds']:,.0f} s", result])
    head = f"{summary['task']}, cameras {','.join(summary['cameras'])}, action space {summary['action_space']}"
    if fmt != "jpeg":
        head += f", {fmt} frames"
    out = table([head, "time", "result"], rows) + "\n"
    sizes = summary.get("frame_bytes") or {}
    if fmt != "jpeg" and sizes.get("jpeg") and sizes.get(fmt):
        out += (
            f"\nFrames: {sizes['jpeg'] / 1e6:.1f} MB as JPEG, {sizes[fmt] / 1e6:.1f} MB as {fmt} "
            f"({sizes[fmt] / sizes['jpeg']:.2f}x), transcoded by `e2data curate --image-format {fmt}` in "
            f"{summary.get('transcode_s', 0):.0f} s.\n"
        )
    return out


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of k successes in n trials."""
    if n == 0:
        return 0.0, 1.0
    p, d = k / n, 1 + z * z / n
    centre, half = (p + z * z / (2 * n)) / d, z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5) / d
    return max(0.0, centre - half), min(1.0, centre + half)


if __name__ == "__main__":
    main()
