"""Why the end-effector detector's error varies along a track: per detection of ``bench_calibrate_fixed``'s
three test sets, the error against the label, set beside the visible gripper's pixel centroid and the
end-effector's orientation relative to the camera (docs/calibrate.md, "Where the error comes from").

Per frame where the label is in view, the detection confident (``--min-confidence``) and the robot mask shows
a gripper pixel: ``e`` = detection - label (stored px; the label: the end-effector point projected through
the stored K and ``T_base_cam``), beside the ``FEATURES``: ``c`` = centroid of the frame's ``GRIPPER``
pixels - label (px); ``R`` = ``R_cam_ee`` = ``R_base_cam^T R_base_ee`` (the end-effector's axes in camera
axes); ``view``, the unit ray camera -> end-effector in the end-effector frame; ``uv``, the label; ``grip``,
the gripper's openness.

``e`` is regressed on each feature (and on all) by least squares with an intercept, two ways: *pooled* (every
detection of the set) and *within episodes* (each quantity minus its episode's mean: the error that varies
along each track, which ``bench_calibrate_fixed``'s decomposition found to be what limits the pose). ``R^2``
is the share of the variance of ``e`` (both components together) the regression explains; the slope is the
scalar least-squares ``k`` of ``e`` on ``c`` (1: the detection follows the centroid's offset one to one).
Then the set's 20-episode group is solved as the benchmark does (``pool.calibrate_group``, K known) from:
the detections (the benchmark's number); the detections minus the part a within-episode regression predicts
(on ``c``, ``R``, ``view`` or all: what a detector free of that dependence would give, an oracle since the
regression is fitted on the truth); the true projections plus the part all features predict; and the
gripper centroid itself as the detection.

The test stores are the benchmark's, generated once more with robot masks (``-mask`` in the cache name; the
generation is seeded, so frames, poses and labels equal the benchmark's, which the script checks on the
first episode). The detector is the benchmark's cached checkpoint unless ``--checkpoint`` names another.
Run: ``python benchmarks/analyse_calibrate_fixed.py --size 128 [--checkpoint det.pt] [--write-docs]``. Cost: the
two mask stores' generation once (a few CPU minutes), then one detection pass over the test frames.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_calibrate_fixed as bench  # noqa: E402  (sets MUJOCO_GL, the repository on sys.path)
import report  # noqa: E402

from e2data import geometry, open_store  # noqa: E402
from e2data.calibration import detector, labels, pool  # noqa: E402
from e2data.calibration.gates import Gates  # noqa: E402

BLOCK = 20  # robosuite test episodes of one camera draw (bench_calibrate_fixed's default --robosuite-block)
FEATURES = {  # name: what it is (per frame)
    "c": "the visible gripper centroid - label (px)",
    "R": "R_cam_ee, 9 entries",
    "view": "the viewing ray (camera -> end-effector) in the end-effector frame, unit",
    "uv": "the label's position in the image (px)",
    "grip": "the gripper's openness (0 closed .. 1 open)",
}


def per_frame(s, camera: str, episodes: list[int], det, min_confidence: float) -> dict:
    """Per episode of one camera (``{episode: track}``): ``det`` (T,2) the detector's detections (NaN: below
    ``min_confidence``), ``e`` (T,2) detection - label, ``ok`` (T,) the frames of the regressions (label in
    view, detection confident, a gripper pixel in the mask), each of ``FEATURES`` (T,p), ``centroid`` (T,2)
    (NaN: no gripper pixel), ``p_base`` (T,3) m; and ``K``, ``T`` (the truth), ``W``, ``H`` of the camera."""
    tracks = {}
    for i in episodes:
        ep = s.episode(i)
        cam = ep.cameras[camera]
        mask = getattr(cam, "robot_mask", None)
        if mask is None:
            raise SystemExit(f"episode {i}: camera {camera}: no robot_mask in {s}")
        mask = np.asarray(mask)
        uv, conf = det.track(cam, 0.0)
        uv_true, in_view, _ = labels.camera_labels(cam, ep.ee_pose)
        ys, xs = np.mgrid[: mask.shape[1], : mask.shape[2]]
        g = mask == labels.GRIPPER
        n = g.sum(axis=(1, 2))
        cen = np.stack([(g * xs).sum(axis=(1, 2)), (g * ys).sum(axis=(1, 2))], 1) / np.maximum(n, 1)[:, None]
        cen[n == 0] = np.nan
        T_cam_ee = geometry.inv(cam.pose[0]) @ ep.ee_pose
        ray = T_cam_ee[:, :3, 3] / np.linalg.norm(T_cam_ee[:, :3, 3], axis=1, keepdims=True)
        tracks[i] = dict(
            det=np.where((conf >= min_confidence)[:, None], uv, np.nan),
            e=uv - uv_true,
            ok=in_view & (conf >= min_confidence) & (n > 0),
            c=cen - uv_true,
            R=T_cam_ee[:, :3, :3].reshape(-1, 9),
            view=np.einsum("tji,tj->ti", T_cam_ee[:, :3, :3], ray),
            uv=uv_true,
            grip=np.asarray(ep.gripper, dtype=np.float64).reshape(-1, 1),
            centroid=cen,
            p_base=ep.ee_pose[:, :3, 3],
        )
        K, T, W, H = cam.K[0], cam.pose[0], cam.width, cam.height
    return dict(tracks=tracks, K=K, T=T, W=W, H=H)


def regress(X: np.ndarray, Y: np.ndarray) -> tuple[float, np.ndarray]:
    """Least squares ``Y (N,2) ~ [X (N,p), 1] B``: (R^2 over both components of Y, B (p+1,2))."""
    A = np.concatenate([X, np.ones((len(X), 1))], 1)
    B = np.linalg.lstsq(A, Y, rcond=None)[0]
    return float(1.0 - ((Y - A @ B) ** 2).sum() / ((Y - Y.mean(axis=0)) ** 2).sum()), B


def slope(x: np.ndarray, y: np.ndarray) -> float:
    """Scalar least-squares ``y ~ k x`` of centred 2D vectors (N,2)."""
    x, y = x - x.mean(axis=0), y - y.mean(axis=0)
    return float((x * y).sum() / (x * x).sum())


def solve(d: dict, which) -> str:
    """The set's group solved from ``which(track)`` (T,2) per episode, K known: 'deg / mm' against the truth."""
    tracks = [pool.Track(i, t["p_base"], which(t)) for i, t in d["tracks"].items()]
    r = pool.calibrate_group(tracks, d["K"], d["W"], d["H"], False, Gates(), "analysis", None)
    if r.T_base_cam is None:
        return "no pose"
    a, b = bench.err(r.T_base_cam, d["T"])
    return f"{a:.2f}° / {b:.0f} mm"


def analyse(name: str, d: dict) -> tuple[list, list]:
    """The set's regression row and pose row (see the module docstring)."""
    tr = list(d["tracks"].values())

    def stack(key, within=False):  # over the regression frames; within: minus each episode's mean
        parts = [t[key][t["ok"]] for t in tr if t["ok"].any()]
        return np.concatenate([p - p.mean(axis=0) if within else p for p in parts])

    def X(names, within=False):
        return np.concatenate([stack(k, within) for k in names], 1)

    e, ew = stack("e"), stack("e", True)
    combos = [("c",), ("R",), ("view",), ("uv",), ("grip",), tuple(FEATURES)]
    r2 = {k: (regress(X(k), e)[0], regress(X(k, True), ew)[0]) for k in combos}
    reg_row = [
        name,
        len(e),
        f"{np.median(np.linalg.norm(e, axis=1)):.2f}",
        f"{np.median(np.linalg.norm(stack('c'), axis=1)):.2f}",
        f"{(ew**2).sum() / ((e - e.mean(axis=0)) ** 2).sum():.0%}",
        f"{slope(stack('c'), e):.2f} / {slope(stack('c', True), ew):.2f}",
    ] + [f"{r2[k][0]:.2f} / {r2[k][1]:.2f}" for k in combos]

    def part(names):  # per track: the within-episode regression's prediction of e (0 outside its frames)
        B = regress(X(names, True), ew)[1][:-1]

        def f(t):
            ok = t["ok"]
            x = np.concatenate([t[k] for k in names], 1)
            if not ok.any():
                return np.zeros((len(x), 2))
            return np.where(ok[:, None], x - x[ok].mean(axis=0), 0.0) @ B

        return f

    def truth(t):
        return geometry.project(d["K"], d["T"], t["p_base"])[0]

    parts = {k: part(k) for k in (("c",), ("R",), ("view",), tuple(FEATURES))}
    pose_row = [name, solve(d, lambda t: t["det"])]
    pose_row += [solve(d, lambda t, f=f: t["det"] - f(t)) for f in parts.values()]
    pose_row += [
        solve(
            d, lambda t: np.where(np.isfinite(t["det"]).all(1)[:, None], truth(t) + parts[tuple(FEATURES)](t), np.nan)
        ),
        solve(d, lambda t: np.where(t["ok"][:, None], t["centroid"], np.nan)),
    ]
    return reg_row, pose_row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128, help="The benchmark's render and network size (px).")
    ap.add_argument("--max-steps", type=int, default=50, help="The benchmark's Meta-world episode length.")
    ap.add_argument("--test-episodes", type=int, default=4, help="Per held-out Meta-world task (the benchmark's).")
    ap.add_argument("--checkpoint", help="Detector checkpoint (default: the benchmark's cached one, 1500 steps).")
    ap.add_argument("--min-confidence", type=float, default=0.5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cache", default="/tmp/e2data-bench-calibrate-fixed")
    report.add_argument(ap)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    cache = Path(args.cache) / f"s{args.size}-m{args.max_steps}"
    ck = args.checkpoint or str(cache / "det-3-4-1500-drawn.pt")
    det = detector.load(ck)
    n = args.test_episodes
    mw = bench.metaworld_store(
        cache / f"test-{n}-mask.zarr", bench.HELD_OUT_TASKS, n, bench.TEST_CAMERAS, args, mask=True
    )
    rs = bench.robosuite_store(cache / f"rs-test-{bench.TEST_ROBOT}-{BLOCK}-mask.zarr", bench.TEST_ROBOT,
                               BLOCK, args, seed=2, block=BLOCK, mask=True)  # fmt: skip
    for masked_path, plain, camera in (
        (mw, f"test-{n}.zarr", "corner"),
        (rs, f"rs-test-{bench.TEST_ROBOT}-20.zarr", "agentview"),
    ):
        if (cache / plain).exists():  # the benchmark's store: the same first episode, frame for frame
            a, b = open_store(masked_path).episode(0), open_store(str(cache / plain)).episode(0)
            same = np.array_equal(a.ee_pose, b.ee_pose) and all(
                np.array_equal(a.cameras[camera].frame(t), b.cameras[camera].frame(t)) for t in range(len(a.ee_pose))
            )
            if not same:
                raise SystemExit(f"{masked_path}: episode 0 differs from the benchmark's {plain}")
    t0 = time.process_time()
    reg_rows, pose_rows = [], []
    s = open_store(mw)
    order = bench.interleaved(s)
    for c in bench.TEST_CAMERAS:
        rows = analyse(f"Meta-world {c}", per_frame(s, c, order, det, args.min_confidence))
        reg_rows.append(rows[0])
        pose_rows.append(rows[1])
    s = open_store(rs)
    rows = analyse(f"robosuite {bench.TEST_ROBOT}", per_frame(s, "agentview", list(range(BLOCK)), det,
                                                              args.min_confidence))  # fmt: skip
    reg_rows.append(rows[0])
    pose_rows.append(rows[1])
    body = (
        f"Detector `{Path(ck).name}` ({det.cfg.steps} steps, {det.cfg.size} px); {time.process_time() - t0:.0f} s "
        "CPU. Per detection in view and confident: e = detection - label, c = visible gripper centroid - label "
        "(stored px). Each pair: pooled / within episodes (each quantity minus its episode's mean). Features: "
        + "; ".join(f"{k}: {v}" for k, v in FEATURES.items())
        + ".\n\n"
        + report.table(
            ["test set", "detections", "median \\|e\\| px", "median \\|c\\| px", "variance of e within episodes"]
            + ["slope k of e on c"]
            + [f"R^2 of e on {k}" for k in ("c", "R", "view", "uv", "grip", "all")],
            reg_rows,
        )
        + "\n\n"
        + report.table(
            ["test set (20 episodes, K known)", "the detector"]
            + [f"minus the part {k} predicts" for k in ("c", "R", "view", "all")]
            + ["label + the part all predict", "the gripper centroid as the detection"],
            pose_rows,
        )
        + "\n\nA part is the within-episode regression of e on those features, applied to each track's features "
        "minus their episode mean (fitted on the truth: a diagnosis, not a detector).\n"
    )
    report.emit(args, "analyse_calibrate_fixed", "`calibrate`: what the fixed-camera detector's error follows", body)


if __name__ == "__main__":
    main()
