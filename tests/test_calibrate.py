"""`e2data calibrate`: metric extrinsics from images + end-effector poses (real MuJoCo renders, real pycolmap).

Scenes: a procedurally textured MuJoCo scene (e2data.calibration.synthetic, true poses known) and the real
Meta-world scene. Pure-math parts (hand-eye, PnP, frame selection) run on exact synthetic poses in ms.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

import e2data
from e2data import geometry
from e2data.calibration import frames, gates, handeye, pnp, sfm, synthetic
from e2data.cli import app
from e2data.store import calibrations
from e2data.store.writer import RunInfo, StoreWriter
from e2data.validate import validate_store

runner = CliRunner()
ROT_TOL_DEG, TRANS_TOL_MM = 0.5, 10.0


def err(T, T_true):
    """(rotation error deg, translation error mm) between two poses."""
    return (
        float(np.degrees(geometry.rotation_angle(T[:3, :3], T_true[:3, :3]))),
        float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1000.0),
    )


def cli(*args, command="run"):
    res = runner.invoke(app, ["calibrate", command, *map(str, args)])
    return res


def cli_json(*args):
    res = cli(*args, "--json")
    assert res.stdout.strip(), res.output
    return res, json.loads(res.stdout)["results"][0]


# ------------------------------------------------------------------ pure math
def _poses(ee, X, Y, s):
    """SfM-frame T_cam_world consistent with T_base_ee X = Y S_s(T_world_cam)."""
    T_wc = geometry.inv(Y) @ (ee @ X)
    T_wc[:, :3, 3] /= s
    return geometry.inv(T_wc)


def test_handeye_recovers_mount_world_and_scale_from_noisy_poses():
    ee = synthetic.trajectory(40)
    X = synthetic.WRIST_MOUNT
    Y = geometry.make_pose(Rotation.from_euler("xyz", [30, -70, 110], degrees=True).as_matrix(), [0.3, -0.2, 0.5])
    Tcw = _poses(ee, X, Y, 0.37)
    he = handeye.solve(ee, Tcw)
    assert he.scale == pytest.approx(0.37, rel=1e-9)
    assert max(err(he.X, X)) < 1e-6 and max(err(he.Y, Y)) < 1e-6
    # the robot's poses carry 0.5 mm / 0.05 deg noise per axis
    rng = np.random.default_rng(0)
    noise = geometry.make_pose(
        Rotation.from_rotvec(rng.normal(0, np.radians(0.05), (40, 3))).as_matrix(), rng.normal(0, 5e-4, (40, 3))
    )
    he = handeye.solve(ee @ noise, Tcw)
    r, t = err(he.X, X)
    assert r < 0.3 and t < 3.0
    assert gates.handeye(he, gates.Gates()) is None
    # a mirrored model (negative scale) fails the gate
    bad = handeye.HandEye(he.X, he.Y, -0.3, he.rot_res_deg, he.trans_res_mm, 0.1, 0.1)
    assert "broken" in gates.handeye(bad, gates.Gates())


def test_mount_rotation_is_as_good_as_the_rotation_only_solutions():
    """SfM orientations are precise, SfM positions are not (noise, a 1 % scale drift): the recovered rotation must
    not be tilted by the position errors. A joint rotation+translation refinement (rotation weighted 0.1 m/rad)
    got 0.1-1.1 deg here, 20x worse than Park/Tsai on the same poses; the separable solve matches them."""
    import cv2

    X = synthetic.WRIST_MOUNT
    Y = geometry.make_pose(Rotation.from_euler("xyz", [30, -70, 110], degrees=True).as_matrix(), [0.3, -0.2, 0.5])
    ours, best_rotation_only = [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        ee = synthetic.trajectory(40, seed=seed)
        T_wc = geometry.inv(_poses(ee, X, Y, 0.37))
        T_wc[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(0.02), (40, 3))).as_matrix() @ T_wc[:, :3, :3]
        T_wc[:, :3, 3] *= 1 + 0.01 * np.linspace(-1, 1, 40)[:, None]
        T_wc[:, :3, 3] += rng.normal(0, 0.0015 / 0.37, (40, 3))
        Tcw = geometry.inv(T_wc)
        he = handeye.solve(ee, Tcw)
        ours.append(err(he.X, X)[0])
        rot_only = []
        for method in (cv2.CALIB_HAND_EYE_PARK, cv2.CALIB_HAND_EYE_TSAI, cv2.CALIB_HAND_EYE_HORAUD):
            R, _ = cv2.calibrateHandEye(
                list(ee[:, :3, :3]), list(ee[:, :3, 3]), list(Tcw[:, :3, :3]), list(Tcw[:, :3, 3]), method=method
            )
            rot_only.append(float(np.degrees(geometry.rotation_angle(R, X[:3, :3]))))
        best_rotation_only.append(min(rot_only))
        assert err(he.X, X)[1] < 12.0  # the translation still follows (1.5 mm position noise, 1 % drift)
    assert np.mean(ours) <= 1.1 * np.mean(best_rotation_only) and max(ours) < 0.05, (ours, best_rotation_only)


def test_pure_translation_leaves_the_mount_unobservable_but_known_mount_works():
    ee = synthetic.trajectory(30, rotate=False)
    Y = geometry.make_pose(np.eye(3), [0.1, 0.2, 0.3])
    Tcw = _poses(ee, synthetic.WRIST_MOUNT, Y, 2.0)
    assert handeye.rotation_diversity_deg(ee)[1] < 1e-6
    assert "degenerate trajectory" in gates.trajectory(handeye.rotation_diversity_deg(ee), gates.Gates())
    he = handeye.solve(ee, Tcw)
    assert he.score() == float("inf")  # nothing to rank: the gate message explains why
    kn = handeye.known_mount(ee @ synthetic.WRIST_MOUNT, Tcw)
    assert kn.scale == pytest.approx(2.0, rel=1e-9) and max(err(kn.Y, Y)) < 1e-6
    assert handeye.rotation_diversity_deg(synthetic.trajectory(30))[1] > 5.0


def test_frame_selection_follows_motion_and_skips_standstill():
    ee = synthetic.trajectory(60)
    ee = np.concatenate([ee[:20], np.repeat(ee[20:21], 40, axis=0), ee[20:]])  # 40 steps standing still
    sel = frames.select_wrist(ee, 20)
    assert len(sel) == 20 and np.all(np.diff(sel) > 0)
    assert np.sum((sel > 20) & (sel < 60)) <= 1  # the standstill gets (almost) nothing
    assert list(frames.select_fixed(100, 2)) == [25, 75]


def test_pnp_recovers_a_fixed_camera_from_an_end_effector_track():
    ee = synthetic.trajectory(150)
    p = ee[:, :3, 3]
    K = geometry.K_from_fovy(50.0, 320, 240)
    pos, target, _ = synthetic.FIXED_CAMERAS["front"]
    z = np.subtract(target, pos) / np.linalg.norm(np.subtract(target, pos))
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T_true = geometry.make_pose(np.stack([x, np.cross(z, x), z], axis=1), pos)
    uv, _ = geometry.project(K, T_true, p)
    rng = np.random.default_rng(1)
    uv = uv + rng.normal(0, 0.5, uv.shape)
    uv[::10] += 40.0  # wrong detections
    uv[5] = np.nan  # not detected
    r = pnp.calibrate_fixed(p, uv, K, 320, 240)
    rot, tr = err(r.T_base_cam, T_true)
    assert rot < ROT_TOL_DEG and tr < TRANS_TOL_MM
    assert (
        r.inliers >= 120
        and gates.pnp(r.inliers, r.detections, r.rms_px, r.track_spread_m, gates.Gates(), r.std_deg, r.std_mm) is None
    )
    # unknown focal length: sweep + calibrateCamera
    re = pnp.calibrate_fixed(p, uv, None, 320, 240)
    assert re.K[0, 0] == pytest.approx(K[0, 0], rel=0.03)
    # a straight-line track cannot fix the rotation about it
    line = np.linspace([0.0, -0.1, 0.3], [0.0, 0.1, 0.3], 50)
    uvl, _ = geometry.project(K, T_true, line)
    rl = pnp.calibrate_fixed(line, uvl + rng.normal(0, 0.5, uvl.shape), K, 320, 240)
    msg = gates.pnp(rl.inliers, rl.detections, rl.rms_px, rl.track_spread_m, gates.Gates(), rl.std_deg, rl.std_mm)
    assert "nearly a line" in msg


# ------------------------------------------------------------------ the textured MuJoCo scene
@pytest.fixture(scope="module")
def scene():
    """30 steps of a rotating hand and 12 steps of pure translation, rendered once."""
    sc = synthetic.make_scene(320, 240)
    try:
        ep, truth = synthetic.record(sc, synthetic.trajectory(30))
        ep_t, _ = synthetic.record(sc, synthetic.trajectory(12, rotate=False))
    finally:
        sc.close()
    return ep, truth, ep_t


def write_store(path, *episodes, remove=True, focal_scale=None):
    """Store of the episodes with every camera's calibration removed (calibrated=False, identity pose) and
    optionally the wrist focal length scaled (a wrong K)."""
    import copy

    w = StoreWriter(str(path), RunInfo("synthetic", "calibration-scene"))
    for i, ep in enumerate(episodes):
        ep = copy.deepcopy(ep)
        if len(episodes) > 1:  # one source id names one episode
            ep.source_id = f"{ep.source_id}-{i}"
        for cam in ep.cameras.values():
            if remove:
                cam.calibrated, cam.T_base_cam, cam.calibration = False, np.eye(4), {"K": "cam_fovy", "pose": "unknown"}
        if focal_scale:
            K = np.array(ep.cameras["wrist"].K, dtype=np.float64)
            K[..., 0, 0] *= focal_scale
            K[..., 1, 1] *= focal_scale
            ep.cameras["wrist"].K = K
        w.write(ep, f"scene-{i}", i)
    return str(path)


def test_static_mask_covers_the_fingers(scene):
    ep, _, _ = scene
    mask = sfm.static_mask(ep.cameras["wrist"].rgb)
    assert mask is not None and 0.03 < 1 - mask.mean() < 0.3  # the two finger geoms, and little else


def test_scene_calibration_removed_then_recovered(scene, tmp_path):
    ep, truth, ep_t = scene
    path = write_store(tmp_path / "scene.zarr", ep, ep_t)
    before = e2data.open_store(path)
    assert all(not cam.targets_mask.any() for e in before for cam in e.cameras.values())  # uncalibrated: masked
    # episode 1 only translates: it is refused, episode 0 is written (exit 3: some cameras failed)
    res = cli(
        "--store",
        path,
        "--episodes",
        "0:2",
        "--wrist",
        "wrist",
        "--fixed",
        "front,side",
        "--frames",
        30,
        "--write",
        "--json",
    )
    assert res.exit_code == 3, res.output
    assert "episode 1 (scene-1): wrist: degenerate trajectory" in res.output
    results = json.loads(res.stdout)["results"]
    assert json.loads(res.stdout)["written"] == "v001" and [r["episode"] for r in results] == [0, 1]
    r = results[0]
    assert not e2data.open_store(path).episode(1).cameras["wrist"].calibrated
    cams = r["cameras"]
    assert all(c["ok"] for c in cams.values()), cams
    rot, tr = err(np.array(cams["wrist"]["T_ee_cam"]), synthetic.WRIST_MOUNT)
    assert rot < ROT_TOL_DEG and tr < TRANS_TOL_MM, (rot, tr)
    for c in ("front", "side"):
        rot, tr = err(np.array(cams[c]["T_base_cam"]), truth[c][0])
        assert rot < ROT_TOL_DEG and tr < TRANS_TOL_MM, (c, rot, tr)
    assert cams["wrist"]["registered"] == "30/30" and cams["wrist"]["residual_rot_deg"] < 0.2
    # the store now serves the recovered calibration, with targets recomputed; the converted data is untouched
    s = e2data.open_store(path)
    e = s.episode(0)
    assert len(s.episode(1).cameras["front"].pose) == len(ep_t)
    for c, cam in e.cameras.items():
        assert cam.calibrated and cam.calibration["version"] == "v001"
        rot = np.degrees(geometry.rotation_angle(cam.pose[:, :3, :3], truth[c][:, :3, :3])).max()
        tr = np.linalg.norm(cam.pose[:, :3, 3] - truth[c][:, :3, 3], axis=1).max() * 1000
        assert rot < ROT_TOL_DEG and tr < TRANS_TOL_MM
        seg = s.root[f"segments/{e.segment}/cameras/{c}/pose"]
        assert np.allclose(seg[e.record["start"] : e.record["stop"]], np.eye(4))
    assert validate_store(s) == []
    _targets_became_valid_and_true(s, truth)
    # a training step runs on the calibrated episode; episode 1's cameras (still uncalibrated) are skipped and counted
    res = runner.invoke(
        app,
        [
            "train",
            "--store",
            path,
            "--out",
            str(tmp_path / "run"),
            "--steps",
            "1",
            "--batch-size",
            "4",
            "--hidden",
            "16",
            "--image-size",
            "32",
            "--horizon",
            "8",
            "--threads",
            "1",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    skipped = json.loads(res.stdout)["uncalibrated_skipped"]
    assert skipped == {"cameras": {"wrist": 1, "front": 1, "side": 1}, "episodes": 1, "samples": len(ep_t) - 1}
    info = runner.invoke(app, ["info", "--store", path, "--json"])
    summary = json.loads(info.stdout)
    assert summary["calibration_in_force"] == "v001" and summary["calibration"]["wrist: v001"] == 1
    assert summary["calibration"]["wrist: uncalibrated"] == 1
    assert runner.invoke(app, ["validate", "--store", path]).exit_code == 0
    # versions: listed, switchable, never destroyed
    lst = json.loads(cli("--store", path, "--json", command="list").stdout)
    assert [v["name"] for v in lst] == ["v001"] and lst[0]["in_force"]
    listed = cli("--store", path, command="list")
    assert listed.exit_code == 0 and "v001" in listed.stdout
    assert cli("source", "--store", path, command="activate").exit_code == 0
    assert not e2data.open_store(path).episode(0).cameras["front"].calibrated
    res = cli("v001", "--store", path, "--json", command="activate")
    assert res.exit_code == 0 and json.loads(res.stdout) == {"store": path, "in_force": "v001"}
    assert e2data.open_store(path).episode(0).cameras["front"].calibrated
    bad = cli("v009", "--store", path, command="activate")
    assert bad.exit_code == 1 and "no calibration version 'v009'" in bad.output


def _targets_became_valid_and_true(s, truth):
    """After `calibrate run --write`: episode 0's cameras have valid targets (the horizon mask) that match the
    targets of the TRUE camera poses to the calibration's accuracy, where the placeholder's targets do not
    (a version that kept or mis-oriented the placeholder would fail); episode 1 stays masked."""
    from e2data import targets

    e = s.episode(0)
    g = targets.gripper_for_targets(e.gripper, e.gripper_cmd)
    spec = targets.TargetSpec.from_attrs(e.target_spec)
    for c, cam in e.cameras.items():
        assert np.array_equal(cam.targets_mask, e.horizon_mask) and cam.targets_mask.any()
        true = targets.compute_targets(truth[c], e.ee_pose, g, spec)
        got = np.asarray(cam.targets, dtype=np.float64)
        assert np.abs(got - true)[..., targets.ROTATION].max() < 0.02, c  # ~1 deg
        assert np.abs(got - true)[..., targets.TRANSLATION].max() < 0.002, c  # 2 mm
        placeholder = s.root[f"segments/{e.segment}/cameras/{c}/targets"][e.entry.start : e.entry.stop]
        assert np.abs(placeholder - true)[..., targets.ROTATION].max() > 0.1, c
    assert all(not cam.targets_mask.any() for cam in s.episode(1).cameras.values())


def test_wrong_focal_is_rejected_and_estimate_recovers_it(scene, tmp_path):
    ep, truth, _ = scene
    path = write_store(tmp_path / "wrongf.zarr", ep, focal_scale=0.85)
    res = cli("--store", path, "--episodes", 0, "--wrist", "wrist", "--fixed", "front,side", "--frames", 30, "--write")
    assert res.exit_code == 1
    assert "wrist: hand-eye residual" in res.output and "nothing written" in res.output
    assert calibrations.list_versions(e2data.open_store(path).root) == []
    # --intrinsics estimate: the focal sweep finds the true focal length (the wrong K only seeds nothing but cx, cy)
    res, r = cli_json(
        "--store",
        path,
        "--episodes",
        0,
        "--wrist",
        "wrist",
        "--fixed",
        "front,side",
        "--frames",
        30,
        "--intrinsics",
        "estimate",
        "--write",
    )
    assert res.exit_code == 0, res.output
    cams = r["cameras"]
    f_true = {
        "wrist": geometry.K_from_fovy(synthetic.WRIST_FOVY, 320, 240)[0, 0],
        "front": geometry.K_from_fovy(50, 320, 240)[0, 0],
    }
    f_true["side"] = f_true["front"]
    for c, d in cams.items():
        assert d["ok"] and d["focal_estimated"]
        assert d["focal_px"] == pytest.approx(f_true[c], rel=0.02), c
    rot, tr = err(np.array(cams["wrist"]["T_ee_cam"]), synthetic.WRIST_MOUNT)
    assert rot < ROT_TOL_DEG and tr < TRANS_TOL_MM
    for c in ("front", "side"):
        rot, tr = err(np.array(cams[c]["T_base_cam"]), truth[c][0])
        assert rot < ROT_TOL_DEG and tr < TRANS_TOL_MM, (c, rot, tr)
    s = e2data.open_store(path)
    assert s.episode(0).cameras["wrist"].K[0, 0, 0] == pytest.approx(f_true["wrist"], rel=0.02)
    assert validate_store(s) == []


def test_pure_translation_is_rejected_and_not_written(scene, tmp_path):
    _, _, ep_t = scene
    path = write_store(tmp_path / "translation.zarr", ep_t)
    res = cli("--store", path, "--episodes", 0, "--wrist", "wrist", "--fixed", "front", "--write")
    assert res.exit_code == 1
    assert "wrist: degenerate trajectory" in res.output and "front: needs the wrist reconstruction" in res.output
    assert calibrations.list_versions(e2data.open_store(path).root) == []


def test_user_mistakes_are_one_line(scene, tmp_path):
    _, _, ep_t = scene
    path = write_store(tmp_path / "m.zarr", ep_t)
    for args, text in (
        (["--episodes", 0, "--wrist", "nope"], "no camera 'nope'"),
        (["--episodes", 0], "nothing to calibrate"),
        (["--wrist", "wrist"], "give --episodes 12"),
        (["--episodes", 0, "--wrist", "wrist", "--intrinsics", "guess"], "expected known or estimate"),
        (["--episodes", 5, "--wrist", "wrist"], "episode 5 does not exist"),
    ):
        res = cli("--store", path, *args)
        assert res.exit_code == 1 and text in res.output and "Traceback" not in res.output, (args, res.output)


# ------------------------------------------------------------------ Meta-world
def test_metaworld_converted_store_is_rejected_with_reasons(metaworld_store, tmp_path):
    """Converted Meta-world stores: the scripted experts never rotate the hand (wrist mount unobservable) and
    the fixed cameras share no view with the wrist camera; reach tracks are straight lines, so even given
    detections (here the true projections) PnP cannot fix the camera. Every camera is refused, nothing written."""
    path = tmp_path / "mw.zarr"
    shutil.copytree(metaworld_store, path)
    ep = e2data.open_store(path).episode(0)
    dets = {
        c: geometry.project(ep.cameras[c].K, ep.cameras[c].pose, ep.ee_pose[:, :3, 3])[0] for c in ("corner", "corner2")
    }
    np.savez(tmp_path / "det.npz", **{f"0/{c}": v for c, v in dets.items()})
    res = cli(
        "--store",
        path,
        "--episodes",
        0,
        "--wrist",
        "gripperPOV",
        "--fixed",
        "corner,corner2",
        "--detections",
        tmp_path / "det.npz",
        "--write",
    )
    assert res.exit_code == 1
    assert "gripperPOV: degenerate trajectory" in res.output
    assert "corner: the end-effector track is nearly a line" in res.output
    assert calibrations.list_versions(e2data.open_store(path).root) == []


def test_metaworld_scene_wrist_perturbed_then_recovered(tmp_path):
    """Real Meta-world renders with the hand rotating and the wrist camera rigidly on the hand: a store with
    a perturbed wrist calibration is recovered (--compare sees the perturbation, --write fixes it)."""
    ep, X = synthetic.metaworld_rotating(steps=30, size=240)
    X_true = X[0]
    dP = geometry.make_pose(
        Rotation.from_euler("xyz", [2.0, -1.5, 1.0], degrees=True).as_matrix(), [0.02, -0.015, 0.01]
    )
    ep.cameras["gripperPOV"].T_base_cam = ep.ee_pose @ X_true @ dP  # a wrong mount
    path = str(tmp_path / "mwrot.zarr")
    StoreWriter(path, RunInfo("metaworld", "rotating-hand")).write(ep, "rot-0", 0)
    res, r = cli_json("--store", path, "--episodes", 0, "--wrist", "gripperPOV", "--compare", "--write")
    assert res.exit_code == 0, res.output
    d = r["cameras"]["gripperPOV"]
    rot, tr = err(np.array(d["T_ee_cam"]), X_true)
    assert rot < ROT_TOL_DEG and tr < TRANS_TOL_MM, (rot, tr)
    p_rot, p_tr = err(dP, np.eye(4))
    assert d["compare"]["against"] == "source"
    assert abs(d["compare"]["rot_deg"] - p_rot) < ROT_TOL_DEG and abs(d["compare"]["trans_mm"] - p_tr) < TRANS_TOL_MM
    s = e2data.open_store(path)
    cam = s.episode(0).cameras["gripperPOV"]
    X_rec = geometry.inv(s.episode(0).ee_pose) @ cam.pose
    for k in (0, -1):
        rot, tr = err(X_rec[k], X_true)
        assert rot < ROT_TOL_DEG and tr < TRANS_TOL_MM
    assert validate_store(s) == []
