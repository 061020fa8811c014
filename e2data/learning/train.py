"""Training loop: AdamW with linear warm-up (then constant or cosine decay), mixed precision on CUDA,
checkpoints, resume, metrics CSV.

A run directory holds ``last.pt`` (the checkpoint ``e2data eval`` reads: model, optimiser, schedule,
step, the data/policy/training configuration and the target normalisation), ``config.json`` and
``metrics.csv`` (step, loss, val_loss, lr, samples_per_s, elapsed_s). Everything random is derived from
the seed and the step (sampler stream, diffusion noise), so ``resume`` continues the same run exactly.
A checkpoint's ``robot_mask`` ({mode, labels, fill, scale}: ``checkpoint.mask_record``) is the fill its images
were trained with (``DataConfig.mask_robot``, ``observation.fill_decoded``); evaluations apply the same.

``TrainConfig.init`` (``train --init RUN``) starts a new run from another run's weights (``init_from``):
the model weights of its checkpoint (loaded weights-only), a fresh optimiser and schedule from step 0, and
that run's target normalisation, so the network's outputs keep the meaning they were trained with (the new
stores' own statistics would rescale every output the head learnt). The network must be the same: the
policy configuration is the checkpoint's, and a run whose image size, cameras per sample, horizon, action
space or robot-mask mode differs is refused in one line.

Validation runs on the val part of the stores (``--val-fraction``'s hash split, or the named split's val
part with ``--split``). A run without one (``--val-fraction 0``, ``--split val``, or a val part with no
sample: ``dataset.NoSamples``, then said in one line on stderr) has an empty ``val_loss`` column, and
``val_skipped`` (config.json, the checkpoint, ``TrainResult``) says why; any other error stops the run.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate

from ..errors import E2DataError
from .checkpoint import (
    CHECKPOINT,
    FORMAT,
    init_from,
    init_record,
    load_checkpoint,
    load_encoder_weights,
    mask_record,
    save_checkpoint,
)
from .dataset import DataConfig, NoSamples, StoreDataset
from .policy import Policy, PolicyConfig
from .sampling import MixtureSampler, make_loader

METRICS = ["step", "loss", "val_loss", "lr", "samples_per_s", "elapsed_s"]


@dataclass
class TrainConfig:
    out: str
    steps: int = 2000
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-2
    warmup: int = 200
    lr_schedule: str = "constant"  # constant | cosine (after warm-up, down to 0 at ``steps``)
    grad_clip: float = 1.0
    device: str = "cpu"
    workers: int = 0
    threads: int = 0  # torch intra-op threads (0 = torch's default)
    precision: str = "auto"  # auto | fp32 | bf16 | fp16
    seed: int = 0
    log_every: int = 10
    val_every: int = 250
    val_batches: int = 4
    checkpoint_every: int = 500
    stats_samples: int = 4096
    encoder_checkpoint: str | None = None
    freeze_encoder: bool = False
    init: str | None = None  # a run directory or checkpoint whose weights and normalisation start this run

    def __post_init__(self):
        _lr_lambda(self.warmup, self.lr_schedule, self.steps)  # a bad schedule is refused before any work
        if self.init and self.encoder_checkpoint:
            raise E2DataError(
                "--init and --encoder-checkpoint: --init loads every weight of its run, the encoder's included; "
                "pass one of them"
            )


@dataclass
class TrainResult:
    out: str
    step: int
    loss: float
    val_loss: float | None
    seconds: float
    val_skipped: str | None = None  # why the run has no validation (None: it validated)
    history: list[dict] = field(default_factory=list)
    normalisation: str = ""
    uncalibrated: dict = field(default_factory=dict)  # StoreDataset.uncalibrated of the training set


def resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise E2DataError("--device cuda: no CUDA device is available here (use --device cpu)")
    if name not in ("cpu", "cuda"):
        raise E2DataError(f"--device {name!r}: expected cpu or cuda")
    return torch.device(name)


def autocast_dtype(device: torch.device, precision: str):
    """Mixed precision where the device supports it: bf16 (or fp16 + loss scaling) on CUDA, fp32 on CPU."""
    if precision == "fp32" or (precision == "auto" and device.type != "cuda"):
        return None
    if precision == "bf16" or (precision == "auto" and torch.cuda.is_bf16_supported()):
        return torch.bfloat16
    if precision in ("fp16", "auto"):
        if device.type != "cuda":
            raise E2DataError("--precision fp16 needs --device cuda")
        return torch.float16
    raise E2DataError(f"--precision {precision!r}: expected auto, fp32, bf16 or fp16")


def target_statistics(ds: StoreDataset, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-(step, dimension) mean and std of targets over up to n training draws (std floored at 1e-2
    so constant dimensions, e.g. a fixed gripper orientation, are not blown up)."""
    ys = [
        ds.target_only(i, s) for i, s in MixtureSampler(ds, seed=seed + 12345, num_samples=min(n, max(len(ds), 1) * 4))
    ]
    y = np.stack(ys).astype(np.float64)
    return y.mean(0).astype(np.float32), np.maximum(y.std(0), 1e-2).astype(np.float32)


def stored_statistics(
    ds: StoreDataset, requested_cameras: list[str] | None
) -> tuple[np.ndarray, np.ndarray, str] | None:
    """The store's own statistics (``e2data stats``) when they describe exactly this run's training targets:
    one store, the same episodes (hash of their identities), calibration, action space, horizon, cameras and
    split, no other filter. Returns (mean, std floored at 1e-2, a description) or None."""
    from ..curation import stats
    from ..curation.select import selection_key

    c = ds.config
    if len(c.stores) != 1 or c.success_only:
        return None
    store = ds.stores[0]
    if requested_cameras is None and any(len(e.cameras) != len(store.index[e.episode].cameras) for e in ds.index):
        return None  # the run uses a subset of some episodes' cameras: no stats entry describes that
    indices = sorted(ds.index.episode.tolist())
    entry, _ = stats.lookup(
        store, indices, c.action_space, c.horizon, requested_cameras, c.split, selection_key(c.where), image_frames=None
    )
    if entry is None:
        return None
    step_stats = entry["fields"]["targets/step"]
    mean, std = (
        np.array([np.nan if v is None else v for v in step_stats[key]], dtype=np.float64).reshape(c.horizon, 10)
        for key in ("mean", "std")
    )
    if not (np.isfinite(mean).all() and np.isfinite(std).all()):
        return None
    return (
        mean.astype(np.float32),
        np.maximum(std, 1e-2).astype(np.float32),
        f"stored statistics {entry['id']} of {store.path} (e2data stats, {entry['descriptor']['count']} episodes)",
    )


def turned_cameras(ds: StoreDataset) -> list[str]:
    """The training cameras stored turned upright (a calibration ``upright`` note: the Meta-world converter's
    default, ``curate --upright``), read from the first training episode of each segment. An evaluation has
    to render the same views: ``eval metaworld`` turns its upside-down cameras only when this list is not
    empty. One line when some training episodes have a camera turned and others the same camera raw."""
    stores, seen, views = ds.stores, set(), {}
    for d, e in ds.episodes():
        entry = stores[d].index[e]
        if (d, entry.segment.name) in seen:
            continue
        seen.add((d, entry.segment.name))
        for name in ds.config.cameras or list(entry.cameras):
            camera = entry.cameras.get(name)
            if camera is not None:
                views.setdefault(name, set()).add("upright" in camera.calibration)
    mixed = sorted(n for n, v in views.items() if len(v) > 1)
    if mixed:
        raise E2DataError(
            f"camera {', '.join(mixed)}: some training episodes store it turned upright and others raw "
            "(converted with --no-upright); train on one kind or turn them all with e2data curate --upright"
        )
    return sorted(n for n, v in views.items() if True in v)


def validation_set(data: DataConfig) -> tuple[StoreDataset | None, str | None]:
    """(the val part of ``data``'s stores, None), or (None, why there is none): ``--val-fraction 0``,
    ``--split val`` (the training part is the val part), or a val part without samples (``NoSamples``, also
    said in one line on stderr, since the run asked for validation). Any other error propagates."""
    if data.split == "val":
        return None, "--split val: the val part is the training part"
    if data.split is None and data.val_fraction == 0:
        return None, "--val-fraction 0"
    try:
        return StoreDataset(data, "val"), None
    except NoSamples as e:
        print(f"no validation: {e}", file=sys.stderr)
        return None, str(e)


LR_SCHEDULES = ("constant", "cosine")


def _lr_lambda(warmup: int, schedule: str = "constant", steps: int = 0):
    """Learning-rate factor of a step: linear warm-up over ``warmup`` steps, then constant or, for 'cosine',
    half a cosine from 1 down to 0 at ``steps`` (the ``steps`` of the invocation: resuming to more steps stretches
    the rest of the decay; 0 past ``steps``)."""
    if schedule not in LR_SCHEDULES:
        raise E2DataError(f"--lr-schedule {schedule!r}: expected one of {', '.join(LR_SCHEDULES)}")

    def factor(step: int) -> float:
        ramp = min(1.0, (step + 1) / max(1, warmup))
        if schedule == "constant" or step < warmup:
            return ramp
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, steps - warmup))))

    return factor


class _Metrics:
    def __init__(self, path: Path, resume_step: int | None):
        self.path = path
        rows = []
        if resume_step is not None and path.exists():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, METRICS)
            w.writeheader()
            w.writerows(rows)

    def write(self, row: dict) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, METRICS).writerow({k: row.get(k, "") for k in METRICS})


def train(
    data: DataConfig, policy_cfg: PolicyConfig, cfg: TrainConfig, resume: bool = False, progress=None
) -> TrainResult:
    """Train (or resume) a policy into ``cfg.out``. ``policy_cfg.horizon/image_size/max_cameras/action_space``
    are taken from ``data``. ``progress(advance, description, total=None)`` (like ``run_conversion``'s) is
    called once with the steps already done and the total, then after every step."""
    out = Path(cfg.out)
    ck = init = None
    if resume and cfg.init:
        raise E2DataError(
            f"--resume and --init: --resume continues the run in {out} (which started from its own --init, if "
            "any); --init starts a new run in a new --out"
        )
    if resume:
        ck = load_checkpoint(out)
        data = DataConfig(**ck["data"])
        policy_cfg = PolicyConfig.from_dict(ck["policy"])
        keep = {
            k: getattr(cfg, k)
            for k in ("steps", "device", "workers", "threads", "out", "log_every", "val_every", "checkpoint_every")
        }
        cfg = TrainConfig(**{**ck["train"], **keep})  # an --init run keeps its init: not loaded again
        if cfg.steps <= ck["step"]:
            raise E2DataError(
                f"--resume: the run in {out} is already at step {ck['step']}; pass --steps > {ck['step']} to continue"
            )
    elif (out / CHECKPOINT).exists():
        raise E2DataError(
            f"--out {out} already holds a run (last.pt); pass --resume to continue it or choose another --out"
        )
    else:
        init = init_from(cfg.init, data) if cfg.init else None
        if init is not None:  # the network is the checkpoint's (its width, layers, ...): the weights fit it
            policy_cfg = PolicyConfig.from_dict(init["policy"])
    out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    amp = autocast_dtype(device, cfg.precision)
    torch.manual_seed(cfg.seed)

    train_ds = StoreDataset(data, "train")
    requested_cameras = list(data.cameras) if data.cameras else None
    if data.cameras is None:  # freeze the camera list the model was trained with (eval renders these)
        data.cameras = train_ds.index[0].cameras
    val_ds, val_skipped = validation_set(data)
    policy_cfg.horizon, policy_cfg.image_size = data.horizon, data.image_size
    policy_cfg.max_cameras, policy_cfg.action_space = data.max_cameras, data.action_space

    if ck is not None:
        mean, std = np.asarray(ck["normalisation"]["mean"]), np.asarray(ck["normalisation"]["std"])
        source = ck["normalisation"].get("source", "the checkpoint's")
    elif init is not None:  # the pretrained run's: its outputs keep their meaning (module docstring)
        mean, std = np.asarray(init["normalisation"]["mean"]), np.asarray(init["normalisation"]["std"])
        source = f"the --init run {cfg.init}'s (step {init['step']}): {init['normalisation'].get('source', '')}"
    elif (found := stored_statistics(train_ds, requested_cameras)) is not None:
        mean, std, source = found
    else:
        mean, std = target_statistics(train_ds, cfg.stats_samples, cfg.seed)
        draws = min(cfg.stats_samples, len(train_ds) * 4)
        source = f"computed from {draws} training draws (no stored statistics match this run)"
    policy = Policy(policy_cfg, mean, std).to(device)
    if cfg.encoder_checkpoint and ck is None:
        load_encoder_weights(policy, cfg.encoder_checkpoint)
    if init is not None:
        policy.load_state_dict(init["model"])
    if cfg.freeze_encoder:
        policy.encoder.requires_grad_(False)
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(cfg.warmup, cfg.lr_schedule, cfg.steps))
    scaler = torch.amp.GradScaler(device.type, enabled=amp is torch.float16)
    start = 0
    if ck is not None:
        policy.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["lr_scheduler"])
        start = int(ck["step"])

    meta = {
        "format": FORMAT,
        "data": data.to_dict(),
        "policy": policy_cfg.to_dict(),
        "train": asdict(cfg),
        "camera_sizes": {k: list(v) for k, v in train_ds.camera_sizes.items()},
        "turned_cameras": turned_cameras(train_ds),
        "normalisation": {
            "mean": mean.tolist(),
            "std": std.tolist(),
            "kind": "per-step per-dimension standardisation",
            "source": source,
        },
        "samples": {
            "train": len(train_ds),
            "val": len(val_ds) if val_ds else 0,
            "train_episodes": len(train_ds.episodes()),
            "val_episodes": len(val_ds.episodes()) if val_ds else 0,
        },
        "val_skipped": val_skipped,
        "robot_mask": mask_record(data),
        "init": ck.get("init") if ck is not None else init_record(cfg.init, init),
    }
    (out / "config.json").write_text(
        json.dumps({k: v for k, v in meta.items() if k not in ("normalisation",)}, indent=2)
    )
    metrics = _Metrics(out / "metrics.csv", start if ck is not None else None)

    def checkpoint(step: int) -> None:
        save_checkpoint(
            out / CHECKPOINT,
            {
                **meta,
                "step": step,
                "model": policy.state_dict(),
                "optimizer": opt.state_dict(),
                "lr_scheduler": sched.state_dict(),
            },
        )

    val_batches = None
    if val_ds is not None:
        n = len(val_ds)
        stride = max(1, n // max(1, cfg.batch_size * cfg.val_batches))
        idx = list(range(0, n, stride))[: cfg.batch_size * cfg.val_batches]
        val_batches = [
            default_collate([val_ds[i] for i in idx[j : j + cfg.batch_size]])
            for j in range(0, len(idx), cfg.batch_size)
        ]

    def validate(step: int) -> float | None:
        if not val_batches:
            return None
        policy.eval()
        with torch.no_grad():
            losses = []
            for j, b in enumerate(val_batches):
                g = torch.Generator().manual_seed(cfg.seed * 7919 + j)  # same noise at every evaluation
                with torch.autocast(device.type, dtype=amp, enabled=amp is not None):
                    losses.append(float(policy.loss(b, g)))
        policy.train()
        return float(np.mean(losses))

    loader = make_loader(train_ds, cfg.batch_size, workers=cfg.workers, seed=cfg.seed, start=start * cfg.batch_size)
    it = iter(loader)
    policy.train()
    t0, last_t, last_step = time.time(), time.time(), start
    history, loss_acc, n_acc, loss_val, done = [], 0.0, 0, None, start
    if progress:
        progress(start, "training", total=cfg.steps)
    description = "training"
    try:
        for step in range(start + 1, cfg.steps + 1):
            batch = next(it)
            g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
            with torch.autocast(device.type, dtype=amp, enabled=amp is not None):
                loss = policy.loss(batch, g)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.unscale_(opt)
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            scaler.step(opt)
            scaler.update()
            sched.step()
            done = step
            lv = float(loss.detach())
            if not math.isfinite(lv):
                raise E2DataError(f"training diverged at step {step} (loss {lv}); lower --lr")
            loss_acc, n_acc = loss_acc + lv, n_acc + 1
            do_val = step % cfg.val_every == 0 or step == cfg.steps
            if step % cfg.log_every == 0 or do_val:
                now = time.time()
                row = {
                    "step": step,
                    "loss": f"{loss_acc / n_acc:.6f}",
                    "lr": f"{sched.get_last_lr()[0]:.3g}",
                    "samples_per_s": f"{(step - last_step) * cfg.batch_size / max(now - last_t, 1e-9):.1f}",
                    "elapsed_s": f"{now - t0:.1f}",
                }
                if do_val:
                    loss_val = validate(step)
                    row["val_loss"] = "" if loss_val is None else f"{loss_val:.6f}"
                metrics.write(row)
                history.append(row)
                v = "" if loss_val is None else f" val {loss_val:.4f}"
                description = f"training  loss {loss_acc / n_acc:.4f}{v}"
                last_t, last_step, loss_acc, n_acc = now, step, 0.0, 0
            if progress:
                progress(1, description)
            if step % cfg.checkpoint_every == 0 or step == cfg.steps:
                checkpoint(step)
    except KeyboardInterrupt:
        if done > start:
            checkpoint(done)  # the last completed step: --resume continues from here
        raise
    finally:
        del it, loader
    final = float(history[-1]["loss"]) if history else float("nan")
    return TrainResult(
        out=str(out),
        step=cfg.steps,
        loss=final,
        val_loss=loss_val,
        seconds=time.time() - t0,
        val_skipped=val_skipped,
        history=history,
        normalisation=source,
        uncalibrated=train_ds.uncalibrated,
    )
