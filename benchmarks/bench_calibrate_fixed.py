"""Fixed cameras without a wrist camera: the end-effector detector's pixel error and the pooled calibration's
error against the simulator's truth (docs/calibrate.md, "Fixed cameras without a wrist camera").

Meta-world renders with true poses. The detector is trained (``calibration.detector_train``) on the calibrated
episodes of ``TRAIN_TASKS`` seen by corner and corner2, then tested on the episodes of ``HELD_OUT_TASKS``
(other scenes) seen by corner (a view it trained on) and corner3 (a view it never saw):

* detector: pixel error (median, 90th percentile, stored px) over the held-out frames where the end-effector
  is visible, and the share of those detected at ``--min-confidence``;
* calibration: the held-out episodes (tasks interleaved) in disjoint groups of 1, 5 and 20, each solved by
  ``calibration.pool.calibrate_group`` from the detections, K known and the focal length estimated: how many
  groups passed the gates, and the median rotation / translation error against the simulator's pose (over
  every group that produced a pose, passed or not) and focal error.

Stores are generated once into ``--cache`` and reused. Run:
``python benchmarks/bench_calibrate_fixed.py [--size 96 --max-steps 50 --train-episodes 3 --test-episodes 4
--steps 800] [--write-docs]``; the defaults are the reduced run of docs/calibrate.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import report  # noqa: E402

from e2data import geometry, open_store  # noqa: E402
from e2data.calibration import detector, detector_train, labels, pool  # noqa: E402
from e2data.calibration.gates import Gates  # noqa: E402

TRAIN_TASKS = ("pick-place-v3", "push-v3", "drawer-open-v3", "button-press-v3")
HELD_OUT_TASKS = ("reach-v3", "door-open-v3", "window-open-v3", "basketball-v3", "sweep-into-v3")
TRAIN_CAMERAS, TEST_CAMERAS = ("corner", "corner2"), ("corner", "corner3")
GROUPS = (1, 5, 20)


def store(path: Path, tasks, episodes: int, cameras, args) -> str:
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    if not path.exists():
        conv = make_converter(
            "metaworld",
            tasks=list(tasks),
            episodes=episodes,
            cameras=list(cameras),
            size=args.size,
            max_steps=args.max_steps,
        )
        t0 = time.perf_counter()
        rep = run_conversion(conv, str(path))
        print(f"{path}: {rep.written} episodes in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return str(path)


def interleaved(s) -> list[int]:
    """Episode indices taking one of each task in turn (groups mix scenes, as one camera's episodes do)."""
    by_task: dict[str, list[int]] = {}
    for ep in s:
        by_task.setdefault(ep.task, []).append(ep.index)
    out, k = [], 0
    while any(k < len(v) for v in by_task.values()):
        out += [v[k] for v in by_task.values() if k < len(v)]
        k += 1
    return out


def err(T, T_true):
    return (
        float(np.degrees(geometry.rotation_angle(T[:3, :3], T_true[:3, :3]))),
        float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1000.0),
    )


def fmt(x, spec=".2f"):
    return "-" if x is None or not np.isfinite(x) else format(x, spec)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=96, help="Render and network size (px).")
    ap.add_argument("--max-steps", type=int, default=50)
    ap.add_argument("--train-episodes", type=int, default=3, help="Per training task.")
    ap.add_argument("--test-episodes", type=int, default=4, help="Per held-out task.")
    ap.add_argument("--steps", type=int, default=800, help="Detector training steps.")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--min-confidence", type=float, default=0.5)
    ap.add_argument("--cache", default="/tmp/e2data-bench-calibrate-fixed")
    report.add_argument(ap)
    args = ap.parse_args()
    cache = Path(args.cache) / f"s{args.size}-m{args.max_steps}"
    cache.mkdir(parents=True, exist_ok=True)
    train = store(cache / f"train-{args.train_episodes}.zarr", TRAIN_TASKS, args.train_episodes, TRAIN_CAMERAS, args)
    test = store(cache / f"test-{args.test_episodes}.zarr", HELD_OUT_TASKS, args.test_episodes, TEST_CAMERAS, args)

    ck = cache / f"det-{args.train_episodes}-{args.steps}.pt"
    t0 = time.perf_counter()
    if ck.exists():  # trained by an earlier run with these options
        det = detector.load(str(ck))
        summary = {"train_frames": "?", "validation": det.cfg.validation}
    else:
        opts = detector_train.TrainOptions(
            stores=[train], cameras=list(TRAIN_CAMERAS), size=args.size, steps=args.steps, threads=args.threads
        )
        det, summary = detector_train.train(opts)
        detector.save(str(ck), det.cfg, det.model)
    t_train = time.perf_counter() - t0

    s = open_store(test)
    order = interleaved(s)
    det_rows, cal_rows = [], []
    rng = np.random.default_rng(0)
    for c in TEST_CAMERAS:
        tracks, exact, errs, hit, false, truth = {}, {}, [], [], [], None
        for i in order:
            ep = s.episode(i)
            cam = ep.cameras[c]
            uv, conf = det.track(cam, 0.0)
            uv_true, in_view, _ = labels.camera_labels(cam, ep.ee_pose)
            ok = conf >= args.min_confidence
            errs.append(np.linalg.norm(uv - uv_true, axis=1)[in_view & ok])
            hit.append(ok[in_view])
            false.append(ok[~in_view])
            tracks[i] = pool.Track(i, ep.ee_pose[:, :3, 3], np.where(ok[:, None], uv, np.nan))
            noisy = uv_true + rng.normal(0.0, 1.0, uv_true.shape)  # scaled below to the detector's median error
            exact[i] = (ep.ee_pose[:, :3, 3], np.where(in_view[:, None], noisy, np.nan))
            truth, K, W, H = cam.pose[0], cam.K[0], cam.width, cam.height
        e = np.concatenate(errs)
        fa = np.concatenate(false)
        det_rows.append(
            [
                c,
                "trained on" if c in TRAIN_CAMERAS else "never seen",
                len(e),
                fmt(np.median(e)),
                fmt(np.percentile(e, 90)),
                f"{np.concatenate(hit).mean():.0%}",
                f"{fa.mean():.0%}" if len(fa) else "-",
            ]
        )
        bias = det.systematic_px(W)
        sigma = float(np.median(e)) / np.sqrt(2 * np.log(2))  # Gaussian 2D noise with the detectors' median
        oracle = {}
        for i, (p, uv) in exact.items():
            uv_true = geometry.project(K, truth, p)[0]
            oracle[i] = pool.Track(i, p, np.where(np.isfinite(uv), uv_true + (uv - uv_true) * sigma, np.nan))
        for n in GROUPS:
            groups = [order[k : k + n] for k in range(0, len(order) - n + 1, n)]
            if not groups:
                continue
            for estimate in (False, True):
                rot, tr, foc, passed, o_rot, o_tr = [], [], [], 0, [], []
                for g in groups:
                    o = pool.calibrate_group([oracle[i] for i in g], K, W, H, estimate, Gates(), "oracle", bias)
                    if o.T_base_cam is not None:
                        a, b = err(o.T_base_cam, truth)
                        o_rot.append(a)
                        o_tr.append(b)
                    r = pool.calibrate_group([tracks[i] for i in g], K, W, H, estimate, Gates(), f"{c}-{g[0]}", bias)
                    passed += r.ok
                    if r.T_base_cam is not None:
                        a, b = err(r.T_base_cam, truth)
                        rot.append(a)
                        tr.append(b)
                        foc.append(abs(r.K[0, 0] / K[0, 0] - 1) * 100)
                cal_rows.append(
                    [
                        c,
                        n,
                        "estimated" if estimate else "known",
                        f"{passed}/{len(groups)}",
                        fmt(np.median(rot) if rot else None),
                        fmt(np.median(tr) if tr else None, ".1f"),
                        fmt(np.median(foc) if (foc and estimate) else None, ".1f"),
                        f"{fmt(np.median(o_rot) if o_rot else None)} / {fmt(np.median(o_tr) if o_tr else None, '.1f')}",
                    ]
                )
    val = summary["validation"]
    body = (
        f"Detector: trained {args.steps} steps on {summary['train_frames']} frames ({', '.join(TRAIN_TASKS)}; "
        f"cameras {', '.join(TRAIN_CAMERAS)}) at {args.size} px, {t_train:.0f} s on {args.threads} thread(s); "
        f"held-out training episodes: median {fmt(val.get('median_px'))} px, p90 {fmt(val.get('p90_px'))} px. "
        f"Tested on {len(order)} episodes of {', '.join(HELD_OUT_TASKS)} (max {args.max_steps} steps).\n\n"
        + report.table(["camera", "view", "frames", "median px", "p90 px", "detected", "false detections"], det_rows)
        + "\n\n"
        + report.table(
            [
                "camera",
                "episodes pooled",
                "focal",
                "groups passing the gates",
                "rotation error deg",
                "translation error mm",
                "focal error %",
                "same groups, exact projections + noise: deg / mm",
            ],
            cal_rows,
        )
        + "\n\nErrors are medians over every group that produced a pose (passed or refused by the gates). The "
        "last column solves the same groups from the true projections with Gaussian noise of the detector's "
        "median error: what the pooled geometry allows without the detector's systematic error.\n"
    )
    report.emit(args, "bench_calibrate_fixed", "`calibrate`: fixed cameras from a learned end-effector detector", body)


if __name__ == "__main__":
    main()
