"""Train the end-effector detector (``detector.py``) on calibrated stores: gather labelled frames, check
the labels, train, measure on held-out episodes, save.

Frames: per episode and camera, up to ``frames_per_episode`` steps evenly spaced, resized to ``size``; every
fixed (non-wrist), calibrated camera unless ``cameras`` names some. Every (store, camera) passes the label
check of ``labels.py`` first, else training stops with one line naming it. Every ``VAL_EVERY``-th episode
(of those with labels; none when fewer than ``VAL_EVERY``) is held out; the pixel errors reported are on
those episodes' visible frames, in stored-image px (and, ``median_input_px``, in network-input px). The
checkpoint keeps them (``validation``; the training frames' where nothing was held out): calibration assumes
the median as the detector's systematic error (``Detector.systematic_px``). Cost: one decode and resize per
gathered frame, then ``steps`` batches of ``batch`` through the network, forward and backward.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import E2DataError
from . import labels
from .augment import augment
from .detector import SIGMA, Detector, DetectorConfig, build, decode, resize, to_input, to_stored

VAL_EVERY = 6
COORD_WEIGHT = 0.05  # L1 of the refined peak (input px) against the label, next to the cross-entropy


@dataclass
class TrainOptions:
    stores: list[str]
    cameras: list[str] | None = None  # None: every fixed, calibrated camera
    where: str | None = None  # SQL over each store's episode table (``curation``); None: every episode
    size: int = 96
    width: int = 16
    steps: int = 1500
    batch: int = 32
    lr: float = 3e-3
    seed: int = 0
    frames_per_episode: int = 60
    threads: int | None = None
    coord_weight: float = COORD_WEIGHT


@dataclass
class Samples:
    """Gathered frames: ``images`` (N,S,S,3) uint8, ``uv`` (N,2) input px, ``visible`` (N,), ``wh`` (N,2)
    stored width and height, ``unit`` (N,) the (store, episode) each frame comes from, ``track`` (N,) its
    (store, episode, camera), ``val`` (N,) held out."""

    images: np.ndarray
    uv: np.ndarray
    visible: np.ndarray
    wh: np.ndarray
    unit: np.ndarray
    track: np.ndarray
    val: np.ndarray
    checks: list[dict] = field(default_factory=list)


def gather(opts: TrainOptions, progress: Callable[[str], None] | None = None, selection=None) -> Samples:
    """The labelled frames of ``opts.stores`` (``selection(store)`` -> episode indices; None: all), each
    (store, camera) checked (``labels.py``)."""
    from ..store.reader import open_store

    S = opts.size
    window = max(2, round(S / 48))  # label-check patch radius, input px
    imgs, uvs, vis, whs, units, tracks = [], [], [], [], [], []
    checks, n_units = [], 0
    for path in opts.stores:
        s = open_store(path)
        per_cam: dict[str, dict] = {}
        for i in range(len(s)) if selection is None else selection(s):
            ep = s.episode(i)
            ee = np.asarray(ep.ee_pose, dtype=np.float64)
            unit = n_units
            n_units += 1
            for c, cam in ep.cameras.items():
                if cam.wrist or (opts.cameras and c not in opts.cameras) or not cam.calibrated:
                    continue
                uv, in_view, on_gripper = labels.camera_labels(cam, ee)
                st = per_cam.setdefault(c, {"pairs": [], "on_gripper": [], "episodes": 0, "mask": False})
                st["episodes"] += 1
                steps = np.unique(np.linspace(0, len(ee) - 1, min(len(ee), opts.frames_per_episode)).round())
                steps = steps.astype(int)
                frames = resize(np.stack([cam.frame(int(t)) for t in steps]), S)
                uv_in = to_input(uv[steps], cam.width, cam.height, S)
                ok = in_view[steps] if on_gripper is None else in_view[steps] & on_gripper[steps]
                if on_gripper is not None:
                    st["mask"] = True
                    st["on_gripper"].append(on_gripper[steps][in_view[steps]])
                else:
                    st["pairs"] += _moved_pairs(frames, uv_in, ok, 2 * window)
                imgs.append(frames)
                uvs.append(np.where(ok[:, None], uv_in, np.nan))
                vis.append(ok)
                whs.append(np.tile([cam.width, cam.height], (len(steps), 1)))
                units.append(np.full(len(steps), unit))
                tracks.append(np.full(len(steps), len(tracks)))
            if progress:
                progress(f"{path}: episode {i}")
        if opts.cameras:
            missing = sorted(set(opts.cameras) - set(per_cam))
            if missing:
                raise E2DataError(f"{path}: no calibrated fixed camera {', '.join(map(repr, missing))} to learn from")
        for c, st in sorted(per_cam.items()):
            chk = labels.mask_check(np.concatenate(st["on_gripper"])) if st["mask"] else None
            chk = chk or labels.motion_check(st["pairs"], window)
            checks.append({"store": path, "camera": c, "episodes": st["episodes"], "ok": chk.ok, **chk.__dict__})
            if not chk.ok:
                raise E2DataError(
                    f"{path}: camera {c}: its stored calibration does not put the end-effector where the images "
                    f"show it: {chk.describe()} (a wrong K or T_base_cam? calibrate it first or leave it out "
                    "with --cameras)"
                )
    if not imgs or not np.concatenate(vis).any():
        raise E2DataError(
            f"no labelled frame in {', '.join(opts.stores)}: the detector learns from calibrated fixed cameras "
            "that see the end-effector"
        )
    unit = np.concatenate(units)
    labelled = np.unique(unit)
    held = set(labelled[VAL_EVERY - 1 :: VAL_EVERY].tolist()) if len(labelled) >= VAL_EVERY else set()
    return Samples(
        images=np.concatenate(imgs),
        uv=np.concatenate(uvs),
        visible=np.concatenate(vis),
        wh=np.concatenate(whs).astype(np.float64),
        unit=unit,
        track=np.concatenate(tracks),
        val=np.isin(unit, sorted(held)),
        checks=checks,
    )


def _moved_pairs(frames, uv, ok, min_px: float, per_episode: int = 12) -> list:
    """(image a, image b, label a, label b) for up to ``per_episode`` frames a with a label, b the next
    gathered frame with a label at least ``min_px`` away (input px)."""
    out = []
    for a in np.flatnonzero(ok):
        d = np.linalg.norm(uv[a + 1 :] - uv[a], axis=1)
        far = np.flatnonzero(ok[a + 1 :] & (d >= min_px))
        if len(far):
            out.append((a, a + 1 + int(far[0])))
    keep = np.unique(np.linspace(0, len(out) - 1, min(len(out), per_episode)).round().astype(int)) if out else []
    im = frames.astype(np.float32) / 255.0
    return [(im[out[k][0]], im[out[k][1]], uv[out[k][0]], uv[out[k][1]]) for k in keep]


def heat_target(uv, visible, size: int):
    """(B, (S/2)^2 + 1) target distribution: a Gaussian of ``SIGMA`` cells at the label, or "not visible"."""
    import torch

    h = size // 2
    g = torch.arange(h, dtype=uv.dtype)
    cx, cy = (uv[:, 0] - 0.5) / 2.0, (uv[:, 1] - 0.5) / 2.0  # input px -> heatmap cells (decode's inverse)
    d2 = (g[None, None, :] - cx[:, None, None]) ** 2 + (g[None, :, None] - cy[:, None, None]) ** 2
    heat = torch.exp(-d2 / (2 * SIGMA**2)).flatten(1)
    heat = heat / heat.sum(1, keepdim=True).clamp_min(1e-12)
    t = torch.zeros(len(uv), h * h + 1, dtype=uv.dtype)
    t[visible, :-1] = heat[visible]
    t[~visible, -1] = 1.0
    return t


def track_scale(pred, true, track) -> tuple[float, int]:
    """How much larger detected tracks are than the true ones about their own middles: the least-squares ``k``
    of the error on the label, both minus their track's mean (``pred - true ~ k (true - mean)``; < 0: the
    detections shrink each track; the affine part a pooled PnP cannot tell from the camera's distance).
    ``pred``/``true`` (N,2) px, ``track`` (N,) which track each row is of. Returns (k, tracks with >= 3 rows);
    NaN when none."""
    pred, true, track = np.asarray(pred, float), np.asarray(true, float), np.asarray(track)
    num = den = 0.0
    n = 0
    for t in np.unique(track):
        m = track == t
        if m.sum() < 3:
            continue
        x = true[m] - true[m].mean(axis=0)
        e = (pred[m] - true[m]) - (pred[m] - true[m]).mean(axis=0)
        num, den, n = num + float((x * e).sum()), den + float((x * x).sum()), n + 1
    return (num / den if den > 0 else float("nan")), n


def evaluate(det: Detector, smp: Samples, which: np.ndarray, min_confidence: float = 0.5) -> dict:
    """Pixel error (stored px) of the visible frames of ``which`` and the confidence split at ``min_confidence``."""
    idx = np.flatnonzero(which)
    if not len(idx):
        return {}
    S = det.cfg.size
    uv_in, conf = np.zeros((len(idx), 2)), np.zeros(len(idx))
    import torch

    with torch.no_grad():
        for a in range(0, len(idx), 128):
            x = torch.from_numpy(smp.images[idx[a : a + 128]]).permute(0, 3, 1, 2).float() / 255.0
            u, c = det.predict(x)
            uv_in[a : a + 128], conf[a : a + 128] = u.double().numpy(), c.double().numpy()
    wh = smp.wh[idx]
    pred = to_stored(uv_in, wh[:, 0], wh[:, 1], S)
    true = to_stored(smp.uv[idx], wh[:, 0], wh[:, 1], S)
    vis = smp.visible[idx]
    err = np.linalg.norm(pred - true, axis=1)[vis]
    err_in = np.linalg.norm(uv_in - smp.uv[idx], axis=1)[vis]
    k, n_tracks = track_scale(pred[vis], true[vis], smp.track[idx][vis])
    return {
        "frames": int(len(idx)),
        "visible": int(vis.sum()),
        "median_px": float(np.median(err)) if len(err) else None,
        "p90_px": float(np.percentile(err, 90)) if len(err) else None,
        "median_input_px": float(np.median(err_in)) if len(err_in) else None,
        "track_scale": k if np.isfinite(k) else None,
        "track_scale_tracks": n_tracks,
        "detected": float(np.mean(conf[vis] >= min_confidence)) if vis.any() else None,
        "false_detections": float(np.mean(conf[~vis] >= min_confidence)) if (~vis).any() else None,
    }


def train(
    opts: TrainOptions, progress: Callable[[int, str], None] | None = None, selection=None
) -> tuple[Detector, dict]:
    """Gather, check, train and measure. ``progress(steps_done, text)``; ``selection`` as in ``gather``.
    Returns (detector, summary)."""
    import torch

    if opts.threads:
        torch.set_num_threads(int(opts.threads))
    t0 = time.perf_counter()
    smp = gather(opts, (lambda text: progress(0, text)) if progress else None, selection)
    t_gather = time.perf_counter() - t0
    torch.manual_seed(opts.seed)
    gen = torch.Generator().manual_seed(opts.seed)
    cameras = sorted({c["camera"] for c in smp.checks})
    cfg = DetectorConfig(
        size=opts.size,
        width=opts.width,
        cameras=cameras,
        stores=list(opts.stores),
        steps=opts.steps,
        seed=opts.seed,
        flip=True,
        coord_weight=opts.coord_weight,
    )
    model = build(cfg)
    optim = torch.optim.AdamW(model.parameters(), lr=opts.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(optim, max_lr=opts.lr, total_steps=max(opts.steps, 1), pct_start=0.1)
    train_idx = torch.from_numpy(np.flatnonzero(~smp.val))
    images = torch.from_numpy(smp.images)
    uv_all = torch.from_numpy(np.nan_to_num(smp.uv, nan=-1.0)).float()
    vis_all = torch.from_numpy(smp.visible)
    losses = []
    model.train()
    for _ in range(opts.steps):
        pick = train_idx[torch.randint(len(train_idx), (opts.batch,), generator=gen)]
        x = images[pick].permute(0, 3, 1, 2).float() / 255.0
        x, uv, vis = augment(x, uv_all[pick], vis_all[pick], gen)
        logits = model(x)
        target = heat_target(uv, vis, opts.size)
        loss = -(target * torch.log_softmax(logits, 1)).sum(1).mean()
        if vis.any():
            pred, _ = decode(logits[vis], opts.size)
            loss = loss + opts.coord_weight * (pred - uv[vis]).abs().sum(1).mean()
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        sched.step()
        losses.append(loss.item())
        if progress:
            progress(1, f"training: loss {np.mean(losses[-50:]):.3f}")
    det = Detector(cfg, model)
    model.eval()
    fit = evaluate(det, smp, ~smp.val & (np.arange(len(smp.val)) % 4 == 0))
    cfg.validation = evaluate(det, smp, smp.val) or {**fit, "episodes": "training (too few to hold out)"}
    summary = {
        "stores": list(opts.stores),
        "where": opts.where,
        "cameras": cameras,
        "size": opts.size,
        "steps": opts.steps,
        "seed": opts.seed,
        "coord_weight": opts.coord_weight,
        "frames": int(len(smp.images)),
        "train_frames": int((~smp.val).sum()),
        "visible_frames": int(smp.visible.sum()),
        "label_checks": smp.checks,
        "final_loss": float(np.mean(losses[-50:])) if losses else None,
        "train_fit": fit,
        "validation": cfg.validation,
        "seconds": {"gather": round(t_gather, 2), "total": round(time.perf_counter() - t0, 2)},
    }
    return det, summary
