"""Rotation accuracy of `e2data calibrate` against the rotation-only hand-eye solutions on the same reconstruction.

The paper's stable target uses only the camera rotation, so the wrist mount's rotation is what matters most.
The scene is not the one the tests use: the procedural MuJoCo scene of ``e2data.calibration.synthetic`` with
other textures (seed 7) and other trajectories (seeds 11, 12, ...), a wrist camera on a rotating tool and ONE
fixed camera (``front``). The store's wrist calibration is perturbed by 8 deg / 20 mm (a wrong mount; the
solve does not use it). Per run: the error of the recovered mount R_X, t_X and of the fixed camera against
the truth, and, the baseline, the R_X error of cv2's rotation-only solutions (Park, Tsai, Horaud) computed on
exactly the reconstruction e2data used (the same SfM poses and frames), with the ratio e2data / best
rotation-only. Accuracy, not time, is measured; wall times are printed for reference.

    python benchmarks/bench_calibrate_rotation.py [--runs 3] [--frames 40] [--steps 60] [--write-docs]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np
from scipy.spatial.transform import Rotation

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)


def err(T, T_true) -> tuple[float, float]:
    from e2data import geometry

    return (
        float(np.degrees(geometry.rotation_angle(T[:3, :3], T_true[:3, :3]))),
        float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1000.0),
    )


def rotation_only(ee: np.ndarray, T_cam_world: np.ndarray) -> dict[str, np.ndarray]:
    """R_X from cv2.calibrateHandEye's rotation-only (separable) methods on the same correspondences."""
    import cv2

    out = {}
    for name, method in (
        ("park", cv2.CALIB_HAND_EYE_PARK),
        ("tsai", cv2.CALIB_HAND_EYE_TSAI),
        ("horaud", cv2.CALIB_HAND_EYE_HORAUD),
    ):
        R, _ = cv2.calibrateHandEye(
            list(ee[:, :3, :3]),
            list(ee[:, :3, 3]),
            list(T_cam_world[:, :3, :3]),
            list(T_cam_world[:, :3, 3]),
            method=method,
        )
        out[name] = np.asarray(R, dtype=np.float64)
    return out


def run_once(scene, traj_seed: int, steps: int, frames: int, workdir: str) -> dict:
    import e2data
    from e2data import geometry
    from e2data.calibration import synthetic
    from e2data.calibration.episode import Options, calibrate_episode
    from e2data.store.writer import RunInfo, StoreWriter

    poses = synthetic.trajectory(steps, seed=traj_seed)
    ep, truth = synthetic.record(scene, poses)
    del ep.cameras["side"]  # one fixed camera
    X_true = geometry.inv(ep.ee_pose) @ truth["wrist"]
    dP = geometry.make_pose(
        Rotation.from_rotvec(np.radians(8.0) * np.array([0.6, -0.64, 0.48])).as_matrix(), [0.012, -0.012, 0.0105]
    )  # 8.0 deg, 20 mm
    ep.cameras["wrist"].T_base_cam = ep.ee_pose @ X_true[0] @ dP
    path = os.path.join(workdir, f"rot{traj_seed}.zarr")
    StoreWriter(path, RunInfo("synthetic", f"rotation-bench-{traj_seed}")).write(ep, "e0", 0)
    t0 = time.perf_counter()
    r = calibrate_episode(e2data.open_store(path).episode(0), Options(wrist="wrist", fixed=("front",), frames=frames))
    took = time.perf_counter() - t0
    w, f = r.cameras["wrist"], r.cameras["front"]
    if not w.ok:
        return {"seed": traj_seed, "failed": w.message}
    steps_reg = sorted(s for c, s in r.sfm_poses if c == "wrist")
    Tcw = np.stack([r.sfm_poses[("wrist", s)] for s in steps_reg])
    ro = rotation_only(np.asarray(ep.ee_pose)[steps_reg], Tcw)
    res = {
        "seed": traj_seed,
        "mount": err(w.T, X_true[0]),
        "front": err(f.T, truth["front"][0]) if f.ok else None,
        "residual": (w.residual_rot_deg, w.residual_trans_mm),
        "seconds": took,
        "rotation_only_deg": {
            k: float(np.degrees(geometry.rotation_angle(R, X_true[0][:3, :3]))) for k, R in ro.items()
        },
    }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--steps", type=int, default=60)
    add_argument(ap)
    args = ap.parse_args()
    from e2data.calibration import synthetic

    scene = synthetic.make_scene(320, 240, seed=7)
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(args.runs):
                rows.append(run_once(scene, 11 + k, args.steps, args.frames, tmp))
    finally:
        scene.close()
    cells = []
    for r in rows:
        if "failed" in r:
            cells.append([r["seed"], f"failed: {r['failed']}", "", "", "", "", ""])
            continue
        ro = r["rotation_only_deg"]
        cells.append(
            [
                r["seed"],
                f"{r['mount'][0]:.3f} / {r['mount'][1]:.2f}",
                f"{r['front'][0]:.3f} / {r['front'][1]:.1f}" if r["front"] else "rejected",
                f"{ro['park']:.3f} / {ro['tsai']:.3f} / {ro['horaud']:.3f}",
                f"{r['mount'][0] / min(ro.values()):.2f}",
                f"{r['residual'][0]:.3f} / {r['residual'][1]:.2f}",
                f"{r['seconds']:.0f} s",
            ]
        )
    header = [
        "trajectory",
        "mount (deg / mm)",
        "fixed camera (deg / mm)",
        "Park / Tsai / Horaud (deg)",
        "e2data / best rotation-only",
        "hand-eye residual (deg / mm)",
        "wall time",
    ]
    body = table(header, cells) + f"\n\nErrors against the true poses; {args.frames} frames of {args.steps} steps.\n"
    title = "`calibrate`: the wrist mount's rotation against the rotation-only hand-eye solutions"
    emit(args, "bench_calibrate_rotation", title, body)


if __name__ == "__main__":
    main()
