"""Fixed cameras without a wrist camera: the end-effector detector's pixel error and the pooled calibration's
error against the simulator's truth (docs/calibrate.md, "Fixed cameras without a wrist camera").

One detector (``calibration.detector_train``) is trained on calibrated, simulated stores of some arms and
scenes and tested on others it never saw:

* training: Meta-world ``TRAIN_TASKS`` seen by ``TRAIN_CAMERAS`` (``--mw-views drawn``, the default: each
  camera's view drawn per episode around its MJCF pose, ``MW_VIEWS``; ``fixed``: the MJCF views), and
  robosuite Lift generated with each of ``TRAIN_ROBOTS`` and the agentview camera drawn per episode
  (``--randomize-camera``'s ranges);
* Meta-world: the episodes of ``HELD_OUT_TASKS`` (other scenes) seen by corner (a view trained on) and
  corner3 (a view never seen), tasks interleaved;
* robosuite: Lift with ``TEST_ROBOT`` (an arm never seen), the agentview camera drawn once per block of
  ``--robosuite-block`` episodes (``SharedCameraSim``), so a block is one fixed camera shared by its scenes.

Reported: the detector's pixel error (median, 90th percentile and the mean error vector, stored px) over the
test frames where the end-effector is in view, with and without the test-time flip, and the share detected at
``--min-confidence``; then the test episodes in disjoint groups of 1, 5, 20 and 50 (within one camera), each
solved by ``calibration.pool.calibrate_group`` from the detections, K known and the focal length estimated:
how many groups passed the gates (and the gate that refused most of the others), the median rotation /
translation error against the simulator's pose (over every group that produced a pose, passed or not), the
focal error, the error of the groups that passed, the same groups with the within-track scale error their
detections show taken out (``fit_scale``, ``calibrate run --fit-track-scale``), and the same groups solved
from the true projections plus Gaussian noise of the detector's median error (what the pooled geometry
allows without the detector's systematic error).

Stores are generated once into ``--cache`` and reused (training stores in chunks of ``MW_CHUNK`` episodes per
task and ``RS_CHUNK`` per robot: a larger count adds stores), as is the detector (``--checkpoint``, with its
training's frame count and CPU time in a JSON file beside it) and its detections on each test set (``dets-*.npz``
in the cache, named by the checkpoint's content: a rerun pools again without detecting). Run (the defaults;
docs/calibrate.md's table: ``--size 192 --train-episodes 6 --robosuite-train-episodes 8 --steps 3000 --coord-weight 0.5
--test-episodes 30 --robosuite-block 50``, about 2 CPU-hours):
``python benchmarks/bench_calibrate_fixed.py [--size 96 --max-steps 50 --train-episodes 3 --test-episodes 12
--robosuite-train-episodes 4 --robosuite-blocks 3 --robosuite-block 20 --steps 1500 --mw-views drawn
--coord-weight 0.05 --seed 0 --train-robots Panda,IIWA,UR5e,Jaco]
[--write-docs]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import report  # noqa: E402

from e2data import geometry, open_store  # noqa: E402
from e2data.calibration import detector, detector_train, labels, pool  # noqa: E402
from e2data.calibration.gates import Gates  # noqa: E402

TRAIN_TASKS = (
    "pick-place-v3",
    "push-v3",
    "drawer-open-v3",
    "button-press-v3",
    "assembly-v3",
    "coffee-push-v3",
    "dial-turn-v3",
    "faucet-open-v3",
    "hammer-v3",
    "lever-pull-v3",
    "plate-slide-v3",
    "shelf-place-v3",
)
HELD_OUT_TASKS = ("reach-v3", "door-open-v3", "window-open-v3", "basketball-v3", "sweep-into-v3")
TRAIN_CAMERAS, TEST_CAMERAS = ("corner", "corner2", "corner4"), ("corner", "corner3")
TRAIN_ROBOTS, TEST_ROBOT = ("Panda", "IIWA", "UR5e", "Jaco"), "Kinova3"
GROUPS = (1, 5, 20, 50)  # episodes pooled per group (a group size that no camera's episodes fill is left out)


# Meta-world training views drawn per episode (``--mw-views drawn``) around corner, corner2 and corner4
# (``MetaworldSim(randomize_cameras=...)``); pitch +-15 deg keeps corner (16 deg above the table) above it.
MW_VIEWS = dict(yaw_deg=30.0, pitch_deg=15.0, distance_frac=0.15, target_m=0.05, roll_deg=5.0)


MW_CHUNK, RS_CHUNK = 3, 4  # training episodes per store (per task, per robot): a larger count adds stores


def chunks(n: int, k: int) -> list[tuple[str, int | str]]:
    """(cache name, ``episodes`` option) of the stores holding episodes 0..n-1 in chunks of ``k``: ``"k"``, ``k``
    for the first, then ``"a-b"``, ``"a:b"``; episode i is the same in any chunk (generation is seeded by
    index), so a larger count reuses the smaller count's stores."""
    return [(str(b), b) if a == 0 else (f"{a}-{b}", f"{a}:{b}") for a in range(0, n, k) for b in [min(a + k, n)]]


def metaworld_store(path: Path, tasks, episodes: int | str, cameras, args, drawn=False, mask=False) -> str:
    """Meta-world expert episodes of ``tasks``; ``drawn``: each fixed camera's view drawn per episode
    (``MW_VIEWS``); ``mask``: robot masks stored too (the same episodes and frames: generation is seeded)."""
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion
    from e2data.sim.metaworld import MetaworldSim
    from e2data.sim.robosuite_env import CameraRandomization

    if not path.exists():
        conv = make_converter(
            "metaworld", tasks=list(tasks), episodes=episodes, cameras=list(cameras), size=args.size,
            max_steps=args.max_steps, robot_mask=mask,
        )  # fmt: skip
        if drawn:
            o = conv.options
            conv._make_env = lambda task: MetaworldSim(
                task, cameras=o["cameras"], size=o["size"], seed=o["seed"], upright=o["upright"], robot_mask=mask,
                randomize_cameras=CameraRandomization(**MW_VIEWS),
            )  # fmt: skip
        t0 = time.process_time()
        rep = run_conversion(conv, str(path))
        print(f"{path}: {rep.written} episodes, {time.process_time() - t0:.0f} s CPU", file=sys.stderr)
    return str(path)


def shared_camera_sim(block: int):
    """A ``RobosuiteSim`` whose randomised agentview camera is drawn once per ``block`` consecutive episodes
    (episode i: the draw of block i // block), where ``--randomize-camera`` draws it per episode."""
    from e2data.sim.robosuite_env import randomize_camera
    from e2data.sim.robosuite_sim import RANDOMIZED_CAMERA, RobosuiteSim

    class SharedCameraSim(RobosuiteSim):
        def reset(self, idx: int) -> None:
            super().reset(idx)
            rng = np.random.default_rng([self.seed, 1_000_000 + int(idx) // block])
            self.camera_draw = randomize_camera(
                self.env.sim, RANDOMIZED_CAMERA, self.nominal, rng, self.randomize, self.table_z
            )
            self.recorder.sync()
            self.T_base_world = geometry.inv(self.recorder.T_world_base())

    return SharedCameraSim


def robosuite_store(
    path: Path, robot: str, episodes: int | str, args, seed: int, block: int | None = None, mask: bool = False
) -> str:
    """Lift with ``robot``, the agentview camera drawn per episode (``block`` None) or per block; ``mask``:
    robot masks stored too (the same episodes and frames: generation is seeded)."""
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion
    from e2data.sim.robosuite_env import CameraRandomization

    if not path.exists():
        opts = dict(generate=True, robot=robot, task="Lift", episodes=str(episodes), cameras=["agentview"])
        if mask:
            opts["robot_mask"] = True
        conv = make_converter("robosuite", **opts, size=args.size, randomize_camera=True, seed=seed)
        if block:
            conv._env = shared_camera_sim(block)(
                "Lift",
                robot,
                cameras=["agentview"],
                size=args.size,
                seed=seed,
                randomize=CameraRandomization(),
                robot_mask=mask,
            )
        t0 = time.process_time()
        rep = run_conversion(conv, str(path))
        print(f"{path}: {rep.written} episodes, {time.process_time() - t0:.0f} s CPU", file=sys.stderr)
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


def med(xs, spec=".2f"):
    return fmt(float(np.median(xs)) if len(xs) else None, spec)


def gate_name(message: str) -> str:
    """A short name of the gate a refusal message comes from (its first words)."""
    for key, name in (
        ("1-sigma uncertainty", "1-sigma"),
        ("systematic error", "distortion"),
        ("contradict the store's focal", "focal vs K"),
        ("focal length is poorly", "focal 1-sigma"),
        ("nearly a line", "line"),
        ("reprojection error", "reprojection"),
        ("detections, expected", "count"),
        ("agrees with a common", "no agreement"),
        ("field of view", "focal range"),
        ("inliers", "inliers"),
        ("no pose", "no pose"),
    ):
        if key in message:
            return name
    return message[:30]


def detections(det, s, camera, episodes, path: Path) -> dict:
    """Episode -> (uv, confidence) with the test-time flip and (uv, confidence) without it, every frame of
    ``camera``; kept in ``path`` (npz) so that a rerun with the same detector pools again without detecting."""
    if path.exists():
        z = np.load(path)
        return {i: tuple(z[f"{i}/{k}"] for k in ("uv", "conf", "uv0", "conf0")) for i in episodes}
    plain = detector.Detector(detector.DetectorConfig(**{**det.cfg.__dict__, "flip": False}), det.model)
    out = {}
    for i in episodes:
        cam = s.episode(i).cameras[camera]
        out[i] = (*det.track(cam, 0.0), *plain.track(cam, 0.0))
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{f"{i}/{k}": a for i, v in out.items() for k, a in zip(("uv", "conf", "uv0", "conf0"), v)})
    os.replace(tmp, path)
    return out


def evaluate_set(name, s, camera, blocks, det, args, det_rows, cal_rows, rng, dets_path: Path):
    """Detector rows and calibration rows of one test set: ``blocks`` lists of episode indices sharing one
    fixed camera; the detections are kept in ``dets_path``."""
    tracks, oracle_noise, truth_of, errs, vecs, errs_noflip, hit, K = {}, {}, {}, [], [], [], [], None
    spread = ([], [], [])  # detected and true uv, episode, of the visible frames (track_scale)
    found = detections(det, s, camera, [i for b in blocks for i in b], dets_path)
    for i in [i for b in blocks for i in b]:
        ep = s.episode(i)
        cam = ep.cameras[camera]
        uv, conf, uv0, conf0 = found[i]
        uv_true, in_view, _ = labels.camera_labels(cam, ep.ee_pose)
        ok = conf >= args.min_confidence
        errs.append(np.linalg.norm(uv - uv_true, axis=1)[in_view & ok])
        vecs.append((uv - uv_true)[in_view & ok])
        for part, a in zip(spread, (uv[in_view & ok], uv_true[in_view & ok], np.full((in_view & ok).sum(), i))):
            part.append(a)
        errs_noflip.append(np.linalg.norm(uv0 - uv_true, axis=1)[in_view & (conf0 >= args.min_confidence)])
        hit.append(ok[in_view])
        tracks[i] = pool.Track(i, ep.ee_pose[:, :3, 3], np.where(ok[:, None], uv, np.nan), ep.task)
        oracle_noise[i] = np.where(in_view[:, None], rng.normal(0.0, 1.0, uv_true.shape), np.nan)
        truth_of[i], K, W, H = cam.pose[0], cam.K[0], cam.width, cam.height
    e, v, e0 = np.concatenate(errs), np.concatenate(vecs), np.concatenate(errs_noflip)
    det_rows.append(
        [
            name,
            len(e),
            f"{np.median(e):.2f} / {np.percentile(e, 90):.2f}",
            f"{v[:, 0].mean():+.2f}, {v[:, 1].mean():+.2f}",
        ]
        + [f"{np.median(e0):.2f} / {np.percentile(e0, 90):.2f}", f"{np.concatenate(hit).mean():.0%}"]
        + [f"{detector_train.track_scale(*(np.concatenate(p) for p in spread))[0]:+.1%}"]
    )
    bias, scale = det.systematic(W)
    sigma = float(np.median(e)) / np.sqrt(2 * np.log(2))  # 2D Gaussian noise with the detector's median error
    oracle = {}
    for i, t in tracks.items():
        uv_true = geometry.project(K, truth_of[i], t.p_base)[0]
        oracle[i] = pool.Track(i, t.p_base, uv_true + oracle_noise[i] * sigma, t.task)
    for n in GROUPS:
        groups = [b[k : k + n] for b in blocks for k in range(0, len(b) - n + 1, n)]
        if not groups:
            continue
        for estimate in (False, True):
            rot, tr, foc, ok_err, o_rot, o_tr, o_foc, refused = [], [], [], [], [], [], [], Counter()
            depth = []  # the camera centre's error along the true optical axis (mm; < 0: placed farther back)
            f_rot, f_tr, f_foc, f_ok = [], [], [], 0  # the same groups with fit_scale (--fit-track-scale)
            for g in groups:
                truth = truth_of[g[0]]
                o = pool.calibrate_group([oracle[i] for i in g], K, W, H, estimate, Gates(), "oracle", bias, scale)
                if o.T_base_cam is not None:
                    a, b = err(o.T_base_cam, truth)
                    o_rot.append(a)
                    o_tr.append(b)
                    o_foc.append(abs(o.K[0, 0] / K[0, 0] - 1) * 100)
                r = pool.calibrate_group(
                    [tracks[i] for i in g], K, W, H, estimate, Gates(), f"{name}-{g[0]}", bias, scale
                )
                if not r.ok:
                    refused[gate_name(r.message)] += 1
                if r.T_base_cam is not None:
                    a, b = err(r.T_base_cam, truth)
                    rot.append(a)
                    tr.append(b)
                    depth.append(float(truth[:3, 2] @ (r.T_base_cam[:3, 3] - truth[:3, 3])) * 1000.0)
                    foc.append(abs(r.K[0, 0] / K[0, 0] - 1) * 100)
                    if r.ok:  # and is it within what its record promises (1-sigma + distortion sensitivity)?
                        beyond = a > r.std_deg + r.bias_deg or b > r.std_mm + r.bias_mm
                        ok_err.append((a, b, foc[-1], beyond))
                f = pool.calibrate_group(
                    [tracks[i] for i in g], K, W, H, estimate, Gates(), f"{name}-{g[0]}", bias, scale, fit_scale=True
                )
                f_ok += f.ok
                if f.T_base_cam is not None:
                    a, b = err(f.T_base_cam, truth)
                    f_rot.append(a)
                    f_tr.append(b)
                    f_foc.append(abs(f.K[0, 0] / K[0, 0] - 1) * 100)
                if n >= 20:  # one line per large group on stderr: its error beside its record, plain and fitted
                    cells = [f"{name} | {n} | {'estimated' if estimate else 'known'} | episode {g[0]}"]
                    for x in (r, f):
                        e = err(x.T_base_cam, truth) if x.T_base_cam is not None else (np.nan, np.nan)
                        cells.append(
                            f"{'passed' if x.ok else 'refused'} {e[0]:.2f} deg / {e[1]:.1f} mm, 1-sigma "
                            f"{fmt(x.std_deg)} / {fmt(x.std_mm, '.1f')}, distortion {fmt(x.bias_deg)} / "
                            f"{fmt(x.bias_mm, '.1f')}, focal {abs(x.K[0, 0] / K[0, 0] - 1):.1%}"
                            if x.T_base_cam is not None
                            else "no pose"
                        )
                    print(" | ".join(cells), file=sys.stderr, flush=True)
            passed = len(groups) - sum(refused.values())
            ok_s = "-"
            if ok_err:
                a = np.array(ok_err)
                ok_s = f"{a[:, 0].max():.2f} / {a[:, 1].max():.1f}" + (f" / {a[:, 2].max():.1f} %" if estimate else "")
                ok_s += f" ({int(a[:, 3].sum())} beyond)"
            oracle_s = f"{med(o_rot)} / {med(o_tr, '.1f')}" + (f" / {med(o_foc, '.1f')} %" if estimate else "")
            fit_s = f"{med(f_rot)} / {med(f_tr, '.1f')}" + (f" / {med(f_foc, '.1f')} %" if estimate else "")
            cal_rows.append(
                [name, n, "estimated" if estimate else "known", f"{passed}/{len(groups)}"]
                + [", ".join(f"{k} {m}" for k, m in refused.most_common(2)) or "-"]
                + [med(rot), med(tr, ".1f"), med(depth, "+.1f"), med(foc, ".1f") if estimate else "-", ok_s]
                + [f"{fit_s} ({f_ok}/{len(groups)})", oracle_s]
            )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=96, help="Render and network size (px).")
    ap.add_argument("--max-steps", type=int, default=50, help="Meta-world episode length.")
    ap.add_argument("--train-episodes", type=int, default=3, help="Per Meta-world training task.")
    ap.add_argument("--test-episodes", type=int, default=12, help="Per held-out Meta-world task.")
    ap.add_argument("--robosuite-train-episodes", type=int, default=4, help="Per training robot.")
    ap.add_argument("--robosuite-blocks", type=int, default=3, help="Test camera draws.")
    ap.add_argument("--robosuite-block", type=int, default=20, help="Test episodes sharing one camera draw.")
    ap.add_argument("--steps", type=int, default=1500, help="Detector training steps.")
    ap.add_argument("--seed", type=int, default=0, help="Detector training seed.")
    ap.add_argument(
        "--coord-weight", type=float, default=detector_train.COORD_WEIGHT, help="Weight of the L1 coordinate loss."
    )
    ap.add_argument(
        "--train-robots", default=",".join(TRAIN_ROBOTS), help=f"robosuite arms trained on (never {TEST_ROBOT})."
    )
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--min-confidence", type=float, default=0.5)
    ap.add_argument(
        "--mw-views",
        choices=("fixed", "drawn"),
        default="drawn",
        help="Meta-world training views: drawn per episode around the MJCF's (MW_VIEWS), or the MJCF's.",
    )
    ap.add_argument("--cache", default="/tmp/e2data-bench-calibrate-fixed")
    ap.add_argument(
        "--checkpoint", help="The detector: read when it exists, else trained and saved there (default: in --cache)."
    )
    report.add_argument(ap)
    args = ap.parse_args()
    robots = [r for r in args.train_robots.split(",") if r]
    if TEST_ROBOT in robots:
        ap.error(f"--train-robots: {TEST_ROBOT} is the test arm")
    cache = Path(args.cache) / f"s{args.size}-m{args.max_steps}"
    cache.mkdir(parents=True, exist_ok=True)
    mw = "".join(c[6:] or "0" for c in TRAIN_CAMERAS)
    drawn = args.mw_views == "drawn"
    tag = "-drawn" if drawn else ""
    train = [
        metaworld_store(cache / f"mw-train-{name}-c{mw}{tag}.zarr", TRAIN_TASKS, arg, TRAIN_CAMERAS, args, drawn=drawn)
        for name, arg in chunks(args.train_episodes, MW_CHUNK)
    ]
    train += [
        robosuite_store(cache / f"rs-train-{r}-{name}.zarr", r, arg, args, seed=1)
        for r in robots
        for name, arg in chunks(args.robosuite_train_episodes, RS_CHUNK)
    ]
    mw_test = metaworld_store(cache / f"test-{args.test_episodes}.zarr", HELD_OUT_TASKS, args.test_episodes,
                              TEST_CAMERAS, args)  # fmt: skip
    n_rs, block = args.robosuite_block * args.robosuite_blocks, args.robosuite_block
    rs_name = f"rs-test-{TEST_ROBOT}-{n_rs}" + ("" if block == 20 else f"-b{block}")
    rs_test = robosuite_store(cache / f"{rs_name}.zarr", TEST_ROBOT, n_rs, args, seed=2, block=block)

    seed = f"-seed{args.seed}" if args.seed else ""
    name = f"det-{args.train_episodes}-{args.robosuite_train_episodes}-{args.steps}{tag}{seed}.pt"
    ck = Path(args.checkpoint or cache / name)
    t0 = time.process_time()
    trained = ck.with_suffix(".json")  # beside the checkpoint: what its training cost (frames, CPU s)
    if ck.exists():  # trained by an earlier run with these options
        det = detector.load(str(ck))
        summary = {"train_frames": None, "validation": det.cfg.validation}
        if trained.exists():
            summary.update(json.loads(trained.read_text()))
    else:
        opts = detector_train.TrainOptions(
            stores=train,
            size=args.size,
            steps=args.steps,
            seed=args.seed,
            threads=args.threads,
            coord_weight=args.coord_weight,
        )
        det, summary = detector_train.train(opts)
        summary["cpu_s"] = time.process_time() - t0
        detector.save(str(ck), det.cfg, det.model)
        trained.write_text(json.dumps({"train_frames": summary["train_frames"], "cpu_s": summary["cpu_s"]}))

    det_rows, cal_rows = [], []
    rng = np.random.default_rng(0)
    key = f"{ck.stem}-{hashlib.sha1(ck.read_bytes()).hexdigest()[:8]}"  # a retrained checkpoint detects anew
    s = open_store(mw_test)
    order = interleaved(s)
    for c in TEST_CAMERAS:
        view = "trained on" if c in TRAIN_CAMERAS else "never seen"
        dets = cache / f"dets-{key}-{Path(mw_test).stem}-{c}.npz"
        evaluate_set(f"Meta-world {c} ({view})", s, c, [order], det, args, det_rows, cal_rows, rng, dets)
    s = open_store(rs_test)
    blocks = [list(range(k, min(k + block, len(s)))) for k in range(0, len(s), block)]
    dets = cache / f"dets-{key}-{rs_name}-agentview.npz"
    evaluate_set(f"robosuite {TEST_ROBOT} agentview", s, "agentview", blocks, det, args, det_rows, cal_rows, rng, dets)

    val = summary["validation"]
    views = ", each view drawn per episode around them" if drawn else ""
    cpu = f", {summary['cpu_s']:.0f} s CPU" if summary.get("cpu_s") else ""
    body = (
        f"Detector: trained {args.steps} steps on {summary['train_frames'] or 'the'} frames at {args.size} px{cpu} "
        f"({args.threads} thread): Meta-world {', '.join(TRAIN_TASKS)} ({args.train_episodes} episodes each, "
        f"cameras {', '.join(TRAIN_CAMERAS)}{views}) and robosuite Lift with {', '.join(robots)} "
        f"({args.robosuite_train_episodes} episodes each, agentview drawn per episode); held-out training "
        f"episodes: median {fmt(val.get('median_px'))} px, p90 {fmt(val.get('p90_px'))} px. Tested on "
        f"Meta-world {', '.join(HELD_OUT_TASKS)} ({args.test_episodes} episodes each, max {args.max_steps} "
        f"steps) and robosuite Lift with {TEST_ROBOT} ({n_rs} episodes, one agentview draw per {block}).\n\n"
        + report.table(
            ["test set", "frames", "median / p90 px", "mean error (u, v) px", "without the flip: median / p90 px"]
            + ["detected", "track scale error within episodes"],
            det_rows,
        )
        + "\n\n"
        + report.table(
            ["test set", "episodes pooled", "focal", "groups passing the gates", "refused by"]
            + ["rotation error deg", "translation error mm", "of it along the optical axis mm", "focal error %"]
            + ["worst passed: deg / mm (/ focal) (beyond the record)"]
            + ["with the track scale fitted: deg / mm (/ focal) (passing)"]
            + ["exact projections + noise: deg / mm (/ focal)"],
            cal_rows,
        )
        + "\n\nErrors are medians over every group that produced a pose (passed or refused by the gates); "
        "'Along the optical axis': the signed median of the camera centre's error along its true viewing direction "
        "(< 0: placed farther back). 'Track scale error': the within-episode least-squares k of the detection error "
        "on the label (each minus its episode's mean; < 0: the detected tracks are smaller than the true ones). "
        "'worst passed' is the largest error among the groups the gates passed, and how many of them are beyond "
        "their record (an error above the recorded 1-sigma plus distortion sensitivity, in degrees or mm). "
        "'With the track scale fitted': the "
        "same groups solved with the within-track scale error the group's detections show taken out "
        "(`calibrate run --fit-track-scale`), and how many of them pass. The last column solves the same "
        "groups from the true projections with Gaussian noise of the detector's median error: what the pooled "
        "geometry allows without the detector's systematic error.\n"
    )
    report.emit(args, "bench_calibrate_fixed", "`calibrate`: fixed cameras from a learned end-effector detector", body)


if __name__ == "__main__":
    main()
