"""Why the end-effector detector's error varies along a track: per detection of ``bench_calibrate_fixed``'s
three test sets, the error against the label, set beside the visible gripper's pixel centroid and the
end-effector's orientation relative to the camera (docs/calibrate.md, "Where the error comes from").

Per frame where the label is in view and the detection confident (``--min-confidence``), all in stored px:

* ``e`` = detection - label (the label: the end-effector point projected through the stored K, ``T_base_cam``);
* ``c`` = centroid of the frame's ``GRIPPER`` pixels of the robot mask - label (frames with no gripper pixel
  are left out);
* ``R_cam_ee`` = ``R_base_cam^T R_base_ee`` (the end-effector frame's axes in camera axes), and the label's
  position in the image.

Each is regressed on ``e`` by least squares with an intercept, two ways: *pooled* (every detection of the set)
and *within episodes* (each quantity minus its episode's mean: the error that varies along each track, which
``bench_calibrate_fixed``'s decomposition found to be what limits the pose). ``R^2`` is the share of the
variance of ``e`` (both components together) the regression explains; ``k`` is the scalar least-squares slope
of ``e`` on ``c`` (1: the detection follows the centroid's offset one to one). Then the set's 20-episode group
is solved as the benchmark does (``pool.calibrate_group``, K known) from the label plus: the detector's error
(the benchmark's case), the part of it that the within-episode centroid regression predicts, and the rest
(the error with that part taken out: what a detector free of the centroid's bias would give, an oracle since
the regression is fitted on the truth); and from the gripper centroid itself as the detection.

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


def per_frame(s, camera: str, episodes: list[int], det, min_confidence: float) -> dict:
    """The arrays of the module docstring over ``episodes`` of one camera, concatenated: ``e``, ``c`` (N,2)
    px, ``R`` (N,3,3) ``R_cam_ee``, ``uv`` (N,2) label px, ``episode`` (N,); ``tracks``: per episode the
    detector's (T,2) detections (NaN: none), ``label``/``centroid`` (T,2) (NaN: not in view / no gripper
    pixel), ``p_base`` (T,3) m; ``K``, ``T`` (the truth), ``W``, ``H``."""
    out = {k: [] for k in ("e", "c", "R", "uv", "episode")}
    out["tracks"] = {}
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
        R_cam_ee = np.einsum("ji,tjk->tik", cam.pose[0][:3, :3], ep.ee_pose[:, :3, :3])
        ok = in_view & (conf >= min_confidence) & (n > 0)
        out["e"].append((uv - uv_true)[ok])
        out["c"].append((cen - uv_true)[ok])
        out["R"].append(R_cam_ee[ok])
        out["uv"].append(uv_true[ok])
        out["episode"].append(np.full(int(ok.sum()), i))
        det_uv = np.where((conf >= min_confidence)[:, None], uv, np.nan)
        out["tracks"][i] = dict(
            det=det_uv, label=np.where(in_view[:, None], uv_true, np.nan), centroid=cen, p_base=ep.ee_pose[:, :3, 3]
        )
        out["K"], out["T"], out["W"], out["H"] = cam.K[0], cam.pose[0], cam.width, cam.height
    for k in ("e", "c", "R", "uv", "episode"):
        out[k] = np.concatenate(out[k])
    return out


def demean(x: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """``x`` (N,...) minus the mean of its group (``groups`` (N,))."""
    x = np.array(x, dtype=np.float64)
    for gid in np.unique(groups):
        x[groups == gid] -= x[groups == gid].mean(axis=0)
    return x


def regress(X: np.ndarray, Y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least squares ``Y (N,2) ~ [X (N,p), 1] B``: (R^2 over both components of Y, B (p+1,2), fitted (N,2))."""
    A = np.concatenate([X.reshape(len(X), -1), np.ones((len(X), 1))], 1)
    B = np.linalg.lstsq(A, Y, rcond=None)[0]
    fit = A @ B
    ss_tot = ((Y - Y.mean(axis=0)) ** 2).sum()
    return float(1.0 - ((Y - fit) ** 2).sum() / ss_tot), B, fit


def slope(x: np.ndarray, y: np.ndarray) -> float:
    """Scalar least-squares ``y ~ k x`` of centred 2D vectors (N,2)."""
    x, y = x - x.mean(axis=0), y - y.mean(axis=0)
    return float((x * y).sum() / (x * x).sum())


def solve(d: dict, which) -> str:
    """The set's group solved from ``which(track)`` (T,2) per episode, K known: 'deg / mm' against the truth."""
    tracks = [pool.Track(i, t["p_base"], which(i, t)) for i, t in d["tracks"].items()]
    r = pool.calibrate_group(tracks, d["K"], d["W"], d["H"], False, Gates(), "analysis", None)
    if r.T_base_cam is None:
        return "no pose"
    a, b = bench.err(r.T_base_cam, d["T"])
    return f"{a:.2f}° / {b:.0f} mm"


def analyse(name: str, d: dict) -> tuple[list, list]:
    """The set's regression row and pose row (see the module docstring)."""
    e, c, ep = d["e"], d["c"], d["episode"]
    R = d["R"].reshape(len(e), 9)
    pos = d["uv"]
    ew, cw, Rw, pw = demean(e, ep), demean(c, ep), demean(R, ep), demean(pos, ep)
    r2 = {
        "c": regress(c, e)[0],
        "R": regress(R, e)[0],
        "uv": regress(pos, e)[0],
        "c+R": regress(np.concatenate([c, R], 1), e)[0],
    }
    r2w_c, Bw, fit_w = regress(cw, ew)
    r2w = {
        "c": r2w_c,
        "R": regress(Rw, ew)[0],
        "uv": regress(pw, ew)[0],
        "c+R": regress(np.concatenate([cw, Rw], 1), ew)[0],
    }
    A = Bw[:2].T  # e_w ~ A c_w
    var_w = float((ew**2).sum() / ((e - e.mean(axis=0)) ** 2).sum())
    reg_row = [
        name,
        len(e),
        f"{np.median(np.linalg.norm(e, axis=1)):.2f}",
        f"{np.median(np.linalg.norm(c, axis=1)):.2f}",
        f"{var_w:.0%}",
        f"{r2['c']:.2f} / {r2w['c']:.2f}",
        f"{slope(c, e):.2f} / {slope(cw, ew):.2f}",
        f"{r2['R']:.2f} / {r2w['R']:.2f}",
        f"{r2['uv']:.2f} / {r2w['uv']:.2f}",
        f"{r2['c+R']:.2f} / {r2w['c+R']:.2f}",
    ]

    def predicted(i, t):  # A (c - c's episode mean) along the track: the within-episode centroid part
        ok = np.isfinite(t["centroid"]).all(1) & np.isfinite(t["label"]).all(1)
        c_t = t["centroid"] - t["label"]
        c_t = c_t - np.nanmean(np.where(ok[:, None], c_t, np.nan), axis=0)
        return np.where(ok[:, None], c_t @ A.T, 0.0)

    det_ok = {i: np.isfinite(t["det"]).all(1) for i, t in d["tracks"].items()}

    def truth(t):
        return geometry.project(d["K"], d["T"], t["p_base"])[0]

    def masked(i, uv):  # the frames the detector detected in (the benchmark's tracks)
        return np.where(det_ok[i][:, None], uv, np.nan)

    pose_row = [
        name,
        solve(d, lambda i, t: masked(i, t["det"])),
        solve(d, lambda i, t: masked(i, truth(t) + predicted(i, t))),
        solve(d, lambda i, t: masked(i, t["det"] - predicted(i, t))),
        solve(d, lambda i, t: np.where(np.isfinite(t["label"]).all(1)[:, None], t["centroid"], np.nan)),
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
    rs = bench.robosuite_store(cache / f"rs-test-{bench.TEST_ROBOT}-{bench.BLOCK}-mask.zarr", bench.TEST_ROBOT,
                               bench.BLOCK, args, seed=2, block=bench.BLOCK, mask=True)  # fmt: skip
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
    rows = analyse(f"robosuite {bench.TEST_ROBOT}", per_frame(s, "agentview", list(range(bench.BLOCK)), det,
                                                              args.min_confidence))  # fmt: skip
    reg_rows.append(rows[0])
    pose_rows.append(rows[1])
    body = (
        f"Detector `{Path(ck).name}` ({det.cfg.steps} steps, {det.cfg.size} px); {time.process_time() - t0:.0f} s "
        "CPU. Per detection in view and confident: e = detection - label, c = visible gripper centroid - label "
        "(stored px). R^2 and slopes: pooled / within episodes (each quantity minus its episode's mean).\n\n"
        + report.table(
            ["test set", "detections", "median \\|e\\| px", "median \\|c\\| px", "variance of e within episodes"]
            + ["R^2 of e on c", "slope k of e on c", "R^2 on R_cam_ee", "R^2 on the label's (u, v)"]
            + ["R^2 on c and R_cam_ee"],
            reg_rows,
        )
        + "\n\n"
        + report.table(
            ["test set (20 episodes, K known)", "label + e (the detector)", "label + the centroid-predicted part"]
            + ["label + the rest (e minus that part)", "the gripper centroid as the detection"],
            pose_rows,
        )
        + "\n\nThe centroid-predicted part is the within-episode regression of e on c applied to each track's "
        "centroid offsets (fitted on the truth: a diagnosis, not a detector).\n"
    )
    report.emit(args, "analyse_calibrate_fixed", "`calibrate`: what the fixed-camera detector's error follows", body)


if __name__ == "__main__":
    main()
