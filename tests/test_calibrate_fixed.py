"""Fixed cameras without a wrist camera: the end-effector detector learned from calibrated stores (labels, their
check, augmentation, the weights-only checkpoint) and pooled PnP over the episodes of a group (a moved camera,
a wrong focal length), end to end on real Meta-world renders through the CLI.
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
from e2data.calibration import detector, labels, pnp, pool, synthetic
from e2data.calibration.gates import Gates
from e2data.cli import app
from e2data.errors import E2DataError
from e2data.store import calibrations

runner = CliRunner()


def err(T, T_true):
    """(rotation error deg, translation error mm) between two poses."""
    return (
        float(np.degrees(geometry.rotation_angle(T[:3, :3], T_true[:3, :3]))),
        float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1000.0),
    )


# ------------------------------------------------------------------ label geometry and its check
def _with_calibration(src, dst, change):
    """A copy of the store ``src`` whose calibration version in force gives camera ``corner`` the poses and K
    ``change(K, pose, width, height)`` returns (a wrong calibration, as a real store could hold)."""
    shutil.copytree(src, dst)
    s = e2data.open_store(dst)
    items = []
    for ep in s:
        cam = ep.cameras["corner"]
        K, pose = change(np.array(cam.K, dtype=np.float64), np.array(cam.pose, dtype=np.float64), cam.width, cam.height)
        items.append((ep, {"corner": {"poses": pose, "K": K, "record": {"method": "test"}}}))
    calibrations.write_version(str(dst), items, {"method": "test"})
    return str(dst)


def rows_flipped(K, pose, W, H):  # K of the image upside down: v -> H-1-v
    K = K.copy()
    K[:, 1, 1] *= -1
    K[:, 1, 2] = (H - 1) - K[:, 1, 2]
    return K, pose


def principal_point_at_origin(K, pose, W, H):  # c given as the top-left corner
    K = K.copy()
    K[:, 0, 2] = K[:, 1, 2] = 0.0
    return K, pose


def transposed(K, pose, W, H):  # R^T stored instead of R (the world-to-camera rotation, say)
    pose = pose.copy()
    pose[:, :3, :3] = np.swapaxes(pose[:, :3, :3], -1, -2)
    return K, pose


def inverted(K, pose, W, H):  # T_cam_base stored instead of T_base_cam
    return K, geometry.inv(pose)


def test_labels_are_the_stored_end_effector_projected():
    K = geometry.K_from_fovy(45.0, 64, 48)
    pos, target, _ = synthetic.FIXED_CAMERAS["front"]
    T = _look_at(pos, target)
    ee = synthetic.trajectory(20)
    uv, vis = labels.project_ee(np.broadcast_to(K, (20, 3, 3)), np.broadcast_to(T, (20, 4, 4)), ee, 64, 48)
    p_cam = geometry.transform_points(geometry.inv(T), ee[:, :3, 3])
    assert np.allclose(uv[:, 0], K[0, 0] * p_cam[:, 0] / p_cam[:, 2] + K[0, 2])
    assert np.allclose(uv[:, 1], K[1, 1] * p_cam[:, 1] / p_cam[:, 2] + K[1, 2])
    assert vis.all()
    behind = geometry.make_pose(T[:3, :3] @ np.diag([1.0, -1.0, -1.0]), T[:3, 3])  # looking away
    assert not labels.project_ee(K, behind, ee, 64, 48)[1].any()
    # a robot mask decides occlusion: the gripper (label 2) within MASK_RADIUS px of the label
    mask = np.zeros((3, 48, 64), np.uint8)
    mask[0, 20, 30] = labels.GRIPPER
    mask[1, 20, 30] = 1  # another robot part
    mask[2] = labels.UNLABELLED  # a frame without a mask
    on = labels.unoccluded(mask, np.array([[31.0, 21.0]] * 3), np.array([True, True, True]))
    assert on.tolist() == [True, False, True]
    # between the fingers: gripper pixels 4 px left and right of the label (the grip site of an open gripper),
    # seen there; only on one side, or the label's own pixel an arm pixel, not
    fingers = np.zeros((4, 48, 64), np.uint8)
    fingers[:, 18:24, 26] = fingers[:, 18:24, 36] = labels.GRIPPER
    fingers[1, 18:24, 36] = 0  # one finger only
    fingers[2, 21, 31] = 1  # the arm in front of the grip site
    fingers[3] = 0
    fingers[3, 16, 29:34] = fingers[3, 26, 29:34] = labels.GRIPPER  # above and below it
    on = labels.unoccluded(fingers, np.array([[31.0, 21.0]] * 4), np.ones(4, bool))
    assert on.tolist() == [True, False, False, True]


def _look_at(pos, target):
    z = np.subtract(target, pos) / np.linalg.norm(np.subtract(target, pos))
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    return geometry.make_pose(np.stack([x, np.cross(z, x), z], axis=1), pos)


def test_label_check_passes_the_true_calibration_and_refuses_wrong_ones(metaworld_store, tmp_path):
    """Real Meta-world renders: the stored calibration puts the labels on the moving gripper; a K with its rows
    flipped or its principal point misplaced, or a transposed or inverted pose, does not (or puts no label in
    view), and training refuses the camera with one line."""
    from e2data.calibration.detector_train import TrainOptions, gather

    smp = gather(TrainOptions(stores=[str(metaworld_store)], cameras=["corner"], size=64, frames_per_episode=60))
    (check,) = smp.checks
    assert check["ok"] and check["method"] == "motion", check
    assert check["score"] - check["chance"] >= labels.required_lift(check["chance"], check["pairs"])
    assert smp.visible.mean() > 0.9 and np.isfinite(smp.uv[smp.visible]).all()
    for change in (rows_flipped, principal_point_at_origin, transposed, inverted):
        path = _with_calibration(metaworld_store, tmp_path / f"{change.__name__}.zarr", change)
        with pytest.raises(E2DataError, match="camera corner: its stored calibration does not put the end-effector"):
            gather(TrainOptions(stores=[path], cameras=["corner"], size=64, frames_per_episode=60))


def test_motion_check_measures_its_lift_against_chance():
    """The motion check asks for a score clearly above its chance level, not for a fixed score: right labels
    of a small hand seen from far away follow it in few moves, but far more often than chance; a lift that a
    few moves could give by luck does not pass."""
    check = labels.LabelCheck
    assert check("motion", 0.23, 0.06, 422).ok  # Meta-world corner2, a drawn view at 128 px
    assert check("motion", 0.81, 0.43, 21).ok  # the real renders of the test above
    assert not check("motion", 0.45, 0.30, 12).ok  # 0.15 over chance in 12 moves: within 3 standard errors
    assert not check("motion", 0.08, 0.01, 2000).ok  # significant, but under MIN_LIFT
    assert not check("motion", 0.9, 0.1, labels.MIN_PAIRS - 1).ok  # too few moves
    assert not check("motion", 0.0, 0.02, 21).ok  # the flipped K of the test above


def test_metaworld_drawn_views_keep_the_end_effector_on_the_gripper():
    """Meta-world with ``randomize_cameras``: each episode draws its own view of every fixed camera (the same
    idx the same view), stored upright, and the stored K and pose still put the end-effector on the gripper
    pixels of the robot mask rendered with the frame. A drawn view written without the turn of an upside-down
    camera would show the gripper 180 deg away from its label, and this fails."""
    from e2data.sim.metaworld import MetaworldSim
    from e2data.sim.robosuite_env import CameraRandomization

    ranges = CameraRandomization(yaw_deg=30.0, pitch_deg=20.0, distance_frac=0.15, target_m=0.05, roll_deg=5.0)
    cams = ["corner", "corner2"]
    with MetaworldSim("reach-v3", cameras=cams, size=64, robot_mask=True, randomize_cameras=ranges) as sim:
        assert sim.turned == cams  # both upside down in the MJCF: the turn must survive the draw
        views, hits = [], []
        for idx in (0, 1, 0):
            obs = sim.reset(idx)
            policy = sim.expert()
            views.append({c: sim.camera_pose(c) for c in cams})
            for _ in range(12):
                ob = sim.observe(obs)
                for c in cams:
                    assert ob.T_base_cam[c][2, 1] < 0  # image "down" points down in the world: upright
                    assert np.allclose(ob.T_base_cam[c], sim.camera_draw[c]["T_world_cam"], atol=1e-6)
                    uv, vis = labels.project_ee(ob.K[c][None], ob.T_base_cam[c][None], ob.ee_pose[None], 64, 64)
                    if vis[0]:
                        hits.append(labels.unoccluded(ob.robot_mask[c][None], uv, vis, radius=2)[0])
                obs, _ = sim.step(np.clip(policy.get_action(obs), -1.0, 1.0))
    # 0.8-0.9 of the frames (a drawn view can hide the fingers behind the hand); that turn left out: 0.0-0.4
    assert len(hits) >= 48 and np.mean(hits) >= 0.7, (len(hits), np.mean(hits))
    for c in cams:
        assert np.allclose(views[0][c], views[2][c])  # the same idx draws the same view
        angle = np.degrees(geometry.rotation_angle(views[0][c][:3, :3], views[1][c][:3, :3]))
        assert angle > 0.5 or np.linalg.norm(views[0][c][:3, 3] - views[1][c][:3, 3]) > 0.01
    with MetaworldSim("reach-v3", cameras=cams, size=32) as plain:  # off: the MJCF views
        plain.reset(0)
        for c in cams:
            assert np.allclose(plain.camera_pose(c), geometry.rotate_image_180(plain.nominal[c]))


def test_augmentation_moves_the_label_with_the_image():
    import torch

    from e2data.calibration import augment

    S = 64
    gen = torch.Generator().manual_seed(3)
    uv = torch.tensor([[20.0, 41.0], [50.0, 9.0], [32.0, 32.0], [5.0, 60.0]])
    x = torch.zeros(4, 3, S, S)
    for b, (u, v) in enumerate(uv.tolist()):
        yy, xx = torch.meshgrid(torch.arange(S), torch.arange(S), indexing="ij")
        x[b] = torch.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 1.5**2))  # a blob at the label
    yy, xx = torch.meshgrid(torch.arange(S), torch.arange(S), indexing="ij")
    for mirror in (0.0, 1.0):  # never / always mirrored left-right as well
        y, uv2, vis = augment.affine(x, uv, torch.ones(4, dtype=torch.bool), gen, mirror=mirror)
        for b in range(4):
            if vis[b]:  # the blob is at the moved label: bright there, centred on it
                heat = y[b, 0]
                u, v = uv2[b]
                near = ((xx - u) ** 2 + (yy - v) ** 2) <= 16
                centre = torch.stack([(heat * near * xx).sum(), (heat * near * yy).sum()]) / (heat * near).sum()
                assert torch.linalg.norm(centre - uv2[b]) < 0.35, (mirror, b, centre, uv2[b])
                assert float(heat[int(round(float(v))), int(round(float(u)))]) > 0.5
        assert not torch.equal(uv2, uv)  # it did move them
    out, _, _ = augment.augment(x, uv, torch.ones(4, dtype=torch.bool), gen)
    assert out.shape == x.shape and 0.0 <= float(out.min()) and float(out.max()) <= 1.0


def test_decode_and_pixel_mapping_are_exact():
    import torch

    from e2data.calibration.detector import decode, to_input, to_stored

    S = 64
    logits = torch.full((1, (S // 2) ** 2 + 1), -30.0)
    logits[0, 10 * (S // 2) + 7] = 10.0  # cell (x=7, y=10): input px centre (14.5, 20.5)
    uv, conf = decode(logits, S)
    assert torch.allclose(uv, torch.tensor([[14.5, 20.5]], dtype=uv.dtype)) and float(conf) > 0.99
    logits[0, -1] = 20.0  # "not visible" wins: confidence ~0
    assert float(decode(logits, S)[1]) < 1e-3
    p = np.array([[0.0, 0.0], [127.0, 95.0], [40.3, 17.9]])
    q = to_input(p, 128, 96, S)
    assert np.allclose(q[0], [-0.25, (0.5 * S / 96) - 0.5]) and np.allclose(to_stored(q, 128, 96, S), p)


def test_test_time_flip_maps_the_mirror_detection_back_exactly():
    """``Detector.predict`` with ``flip``: a network that finds the bright 2x2 block of the image answers at its
    centre on the image and on its mirror image; mapped back (u -> S-1-u) the two agree to float precision, so
    their mean is that centre (a mapping half a pixel off, u -> S-u, would move it by 0.5 px)."""
    import torch

    S = 32

    class Brightest(torch.nn.Module):  # heatmap logits: 40 x the mean intensity of each 2x2 cell
        def forward(self, x):
            cells = torch.nn.functional.avg_pool2d(x.mean(1, keepdim=True), 2).flatten(1) * 40.0
            return torch.cat([cells, torch.full((len(x), 1), -50.0)], 1)

    x = torch.zeros(2, 3, S, S)
    x[0, :, 10:12, 4:6] = 1.0  # cell (x=2, y=5): centre (4.5, 10.5) input px
    x[1, :, 20:22, 26:28] = 1.0  # cell (x=13, y=10): centre (26.5, 20.5)
    cfg = detector.DetectorConfig(size=S, width=8, flip=True)
    uv, conf = detector.Detector(cfg, Brightest()).predict(x)
    assert torch.allclose(uv, torch.tensor([[4.5, 10.5], [26.5, 20.5]], dtype=uv.dtype), atol=1e-4), uv
    assert (conf > 0.99).all()
    mirrored = detector.Detector(cfg, Brightest()).predict(torch.flip(x, dims=[3]))[0]
    assert torch.allclose(mirrored[:, 0], (S - 1) - uv[:, 0], atol=1e-4) and torch.allclose(mirrored[:, 1], uv[:, 1])


# ------------------------------------------------------------------ the weights-only checkpoint
class _Payload:
    """Unpickling this creates a file: what a malicious checkpoint would do."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_detector_checkpoint_loads_weights_only_and_refuses_pickled_objects(tmp_path):
    import torch

    cfg = detector.DetectorConfig(size=32, width=8, cameras=["corner"])
    model = detector.build(cfg)
    path = str(tmp_path / "det.pt")
    detector.save(path, cfg, model)
    det = detector.load(path)
    assert det.cfg.size == 32 and det.cfg.cameras == ["corner"]
    uv, conf = det.detect(np.zeros((3, 48, 40, 3), np.uint8))
    assert uv.shape == (3, 2) and conf.shape == (3,) and ((conf >= 0) & (conf <= 1)).all()
    for k, v in model.state_dict().items():
        assert torch.equal(det.model.state_dict()[k], v)
    # a pickled object anywhere in the file is refused before it runs
    touched = tmp_path / "ran"
    bad = tmp_path / "bad.pt"
    torch.save(
        {"format": detector.FORMAT, "config": {"size": 32}, "model": model.state_dict(), "x": _Payload(str(touched))},
        bad,
    )
    with pytest.raises(E2DataError, match="holds objects other than tensors and plain data"):
        detector.load(str(bad))
    assert not touched.exists()
    res = runner.invoke(
        app,
        ["calibrate", "run", "--store", str(tmp_path), "--episodes", "0", "--fixed", "corner", "--detector", str(bad)],
    )
    assert res.exit_code == 1 and "refused without loading them" in res.output and not touched.exists()
    # other torch files and other files: one line each
    torch.save({"model": model.state_dict()}, tmp_path / "policy.pt")
    with pytest.raises(E2DataError, match="not an e2data end-effector detector"):
        detector.load(str(tmp_path / "policy.pt"))
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(E2DataError, match="not a readable torch file"):
        detector.load(str(tmp_path / "text.pt"))
    wrong = detector.DetectorConfig(size=32, width=16)
    torch.save({"format": detector.FORMAT, "config": wrong.__dict__, "model": model.state_dict()}, tmp_path / "w.pt")
    with pytest.raises(E2DataError, match="weights do not match its config"):
        detector.load(str(tmp_path / "w.pt"))


# ------------------------------------------------------------------ pooling (exact tracks + noise)
K_FRONT = geometry.K_from_fovy(50.0, 320, 240)
T_FRONT = _look_at(*synthetic.FIXED_CAMERAS["front"][:2])


def _tracks(n, moved=None, K=K_FRONT, noise=0.5, seed=0):
    """``n`` episodes of different end-effector tracks seen by the front camera, each projected with ``noise``
    px; episode ``moved`` (if any) is seen by a camera turned 1.5 deg and shifted 2 cm."""
    rng = np.random.default_rng(seed)
    move = geometry.make_pose(Rotation.from_euler("xyz", [1.0, -1.0, 0.5], degrees=True).as_matrix(), [0.02, 0.0, 0.0])
    out = []
    for e in range(n):
        ee = synthetic.trajectory(40, seed=e)
        p = ee[:, :3, 3] + rng.uniform(-0.25, 0.25, 3) * [1, 1, 0.4]
        T = T_FRONT @ move if e == moved else T_FRONT
        uv, _ = geometry.project(K, T, p)
        uv = uv + rng.normal(0, noise, uv.shape)
        uv[rng.random(len(uv)) < 0.05] += 30.0  # a few wrong detections
        out.append(pool.Track(e, p, uv))
    return out


def test_pooling_sets_aside_an_episode_whose_camera_moved():
    res = pool.calibrate_group(_tracks(6, moved=3), K_FRONT, 320, 240, False, Gates(), "scene-a")
    assert res.ok, res.message
    assert res.outliers == [3] and not res.fits[3].agrees and res.fits[3].median_px > Gates().max_episode_px
    rot, tr = err(res.T_base_cam, T_FRONT)
    assert rot < 3 * res.std_deg + 0.05 and tr < 3 * res.std_mm + 1.0, (rot, tr, res.std_deg, res.std_mm)
    single = pool.calibrate_group(_tracks(6)[:1], K_FRONT, 320, 240, False, Gates(), "one")
    assert single.std_deg > 2 * res.std_deg and single.std_mm > 2 * res.std_mm  # pooling is what determines it
    # the camera moved for most of the group: the majority's pose wins, the others are set aside
    tracks = _tracks(2, moved=1) + [t for t in _tracks(6, moved=None, seed=1)[2:]]
    for t in tracks[2:]:
        t.uv = geometry.project(K_FRONT, T_FRONT @ geometry.make_pose(np.eye(3), [0.0, 0.05, 0.0]), t.p_base)[0]
    res = pool.calibrate_group(tracks, K_FRONT, 320, 240, False, Gates(), "mixed")
    assert res.ok and sorted(res.outliers) == [0, 1]  # the majority's camera; the other two reported


def test_pooled_focal_length_wrong_is_refused_and_estimated_is_recovered():
    tracks = _tracks(6)
    K_wrong = K_FRONT.copy()
    K_wrong[0, 0] *= 1.08
    K_wrong[1, 1] *= 1.08
    res = pool.calibrate_group(tracks, K_wrong, 320, 240, False, Gates(), "scene-a")
    assert not res.ok and "contradict the store's focal length" in res.message, res.message
    est = pool.calibrate_group(tracks, K_wrong, 320, 240, True, Gates(), "scene-a")
    assert est.ok, est.message
    assert est.K[0, 0] == pytest.approx(K_FRONT[0, 0], rel=0.01) and est.focal_std_rel < Gates().max_focal_std
    rot, tr = err(est.T_base_cam, T_FRONT)
    assert rot < 0.2 and tr < 5.0, (rot, tr)
    good = pool.calibrate_group(tracks, K_FRONT, 320, 240, False, Gates(), "scene-a")
    assert good.ok and abs(good.focal_check["detections_px"] / K_FRONT[0, 0] - 1) < 0.01


def _shrunk(tracks, k):
    """The exact projections of ``tracks``, each scaled by ``1 + k`` about its own mean (k < 0: shrunk), as a
    detector that reads every track smaller than it is."""
    out = []
    for t in tracks:
        uv = geometry.project(K_FRONT, T_FRONT, t.p_base)[0]
        out.append(pool.Track(t.episode, t.p_base, uv + k * (uv - uv.mean(axis=0))))
    return out


def test_track_scale_is_the_within_track_least_squares_scale():
    from e2data.calibration.detector_train import track_scale

    rng = np.random.default_rng(0)
    true = rng.uniform(0, 100, (60, 2))
    track = np.repeat([0, 1, 2], 20)
    offset = rng.normal(0, 3, (3, 2))[track]  # one bias per track: not a scale
    pred = true + offset.copy()
    for t in range(3):
        m = track == t
        pred[m] += -0.04 * (true[m] - true[m].mean(axis=0))
    k, n = track_scale(pred, true, track)
    assert n == 3 and k == pytest.approx(-0.04, abs=1e-12)
    assert track_scale(true + offset, true, track)[0] == pytest.approx(0.0, abs=1e-12)


def test_distortion_gate_sizes_a_shared_track_shrink():
    """Every track read 3 % smaller about its own middle (a detector's shrink, shared by every episode): the
    pooled camera moves back along its axis, by what the within-track scale field predicts. The group's own
    detections show the shrink (the track layout keeps its size), and the gate sizes its scale field by it;
    a detector's held-out scale error sizes it where the detections show none."""
    k = -0.03
    exact = _tracks(20, noise=0.0)
    tracks = _shrunk(exact, k)
    obj = np.concatenate([t.p_base for t in tracks])
    img = np.concatenate([t.uv for t in tracks])
    ids = np.repeat([t.episode for t in tracks], [len(t.p_base) for t in tracks])
    T_cam_base = geometry.inv(T_FRONT)
    rvec, tvec = Rotation.from_matrix(T_cam_base[:3, :3]).as_rotvec(), T_cam_base[:3, 3]
    T = pool._pose(pnp.refine(obj, img, K_FRONT, rvec, tvec, scale_px=0.5))
    rot, tr = err(T, T_FRONT)
    axis = T_FRONT[:3, 2] @ (T[:3, 3] - T_FRONT[:3, 3])
    assert axis < 0 and abs(axis) * 1000 > 0.8 * tr  # placed farther back, mostly along the optical axis
    pred_deg, pred_mm = pnp.distortion_sensitivity(obj, K_FRONT, rvec, tvec, 1e-9, scale_rel=abs(k), tracks=ids)
    assert tr == pytest.approx(pred_mm, rel=0.15) and rot <= pred_deg * 1.15 + 1e-3, (rot, tr, pred_deg, pred_mm)
    # the pose free beside k: the shrink is found, not absorbed by the camera's distance
    fit, fit_std = pnp.track_scale_fit(obj, img, ids, K_FRONT, rvec, tvec, 0.5)
    assert fit == pytest.approx(k, abs=1e-3) and fit_std < 1e-3, (fit, fit_std)
    g = Gates(max_bias=0.75 * tr / Gates().max_pnp_std_mm, max_pnp_std_deg=5.0)  # the shrink exceeds its mm limit
    res = pool.calibrate_group(tracks, K_FRONT, 320, 240, False, g, "s")
    assert not res.ok and "scale error of each track" in res.message, res.message
    assert res.bias_mm > 0.8 * tr and res.record()["track_scale"] == pytest.approx(k, abs=1e-3)
    assert res.systematic_scale == pytest.approx(abs(k), abs=2e-3)
    # exact tracks show no shrink and pass; a detector's measured scale error is assumed all the same
    ok = pool.calibrate_group(exact, K_FRONT, 320, 240, False, g, "s")
    assert ok.ok and abs(ok.track_scale) < 1e-3 and ok.systematic_scale is None, ok.message
    prior = pool.calibrate_group(exact, K_FRONT, 320, 240, False, g, "s", systematic_scale=0.03)
    assert not prior.ok and prior.record()["systematic_scale"] == pytest.approx(0.03), prior.message


def test_fit_track_scale_takes_a_shared_shrink_out():
    """With ``fit_scale`` the group's within-track scale error is fitted beside the pose and taken out of every
    track: the camera a 3 % shrink placed farther back comes back to the truth, and the record says what was
    removed, unless one track alone leaves it undetermined; a wrist run refuses the flag in one line."""
    tracks = _shrunk(_tracks(20, noise=0.0), -0.03)
    g = Gates(max_pnp_std_deg=5.0)
    plain = pool.calibrate_group(tracks, K_FRONT, 320, 240, False, g, "s")
    fitted = pool.calibrate_group(tracks, K_FRONT, 320, 240, False, g, "s", fit_scale=True)
    before, after = err(plain.T_base_cam, T_FRONT)[1], err(fitted.T_base_cam, T_FRONT)[1]
    assert before > 5.0 and after < 0.1 * before, (before, after)
    assert fitted.record()["track_scale_removed"] == pytest.approx(-0.03, abs=1e-3)
    assert abs(fitted.track_scale) < 1e-3 and plain.track_scale_removed is None
    # one track cannot tell its scale about its own mean from the camera's distance: nothing is taken out
    one = pool.calibrate_group(tracks[:1], K_FRONT, 320, 240, False, g, "one", fit_scale=True)
    assert one.track_scale_removed is None and one.track_scale_std > pool.FIT_SCALE_MAX_STD
    res = runner.invoke(
        app, ["calibrate", "run", "--store", "x.zarr", "--episodes", "0", "--wrist", "w", "--fit-track-scale"]
    )
    assert res.exit_code != 0 and "name them with --fixed" in res.output, res.output


def _task_tracks(seed, n_tasks=5, per=4, bias_px=1.0):
    """``per`` episodes of each of ``n_tasks`` tasks, seen by the front camera: the episodes of a task move
    alike (its trajectory, 1 cm apart) and their detections share the task's offset (``bias_px`` per axis,
    a detector's error on how the hand looks there), each with 0.3 px noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_tasks):
        base = synthetic.trajectory(40, seed=k)[:, :3, 3] + rng.uniform(-0.25, 0.25, 3) * [1, 1, 0.4]
        off = rng.normal(0, bias_px, 2)
        for j in range(per):
            p = base + rng.normal(0, 0.01, 3)
            uv = geometry.project(K_FRONT, T_FRONT, p)[0] + off + rng.normal(0, 0.3, (len(p), 2))
            out.append(pool.Track(k * per + j, p, uv, f"task-{k}"))
    return out


def test_the_uncertainty_holds_an_error_shared_by_the_episodes_of_a_task():
    """A detector errs alike on every episode of one task: leaving out one episode at a time barely moves the
    pose, so the 1-sigma of an episode jackknife promises several times less than the error; leaving out one
    task at a time holds it."""
    by_episode, by_task = [], []
    for seed in range(8):
        tracks = _task_tracks(seed)
        res = pool.calibrate_group(tracks, K_FRONT, 320, 240, False, Gates(), "scene")
        assert res.jackknife == ["episodes", "tasks"] and res.record()["jackknife"] == ["episodes", "tasks"]
        by_task.append(err(res.T_base_cam, T_FRONT)[1] / res.std_mm)
        for t in tracks:
            t.task = ""  # no task named: episodes only
        old = pool.calibrate_group(tracks, K_FRONT, 320, 240, False, Gates(), "scene")
        assert old.jackknife == ["episodes"]
        by_episode.append(err(old.T_base_cam, T_FRONT)[1] / old.std_mm)
    assert np.median(by_episode) > 3.0 and max(by_task) < 2.5, (by_episode, by_task)


# ------------------------------------------------------------------ end to end: Meta-world, detector, pooled PnP
TASKS = ("reach-v3", "door-open-v3", "pick-place-v3", "push-v3", "drawer-open-v3", "button-press-v3")
SIZE, STEPS = 96, 40
# Six 40-step tracks at 96 px pin the corner camera to about 1 deg / 20 mm (1-sigma), twice the default gate:
# the test loosens it (--max-std-deg/-mm) and checks the error against what the detections imply instead.
LOOSE = ["--max-std-deg", "1.5", "--max-std-mm", "40"]


@pytest.fixture(scope="module")
def fixed_store(tmp_path_factory):
    """A Meta-world store of the corner camera at 96 px: episode 0 of six tasks calibrated (converted by the
    CLI), episode 1 of each with the corner camera uncalibrated (identity pose, calibrated=False, as from a
    source without extrinsics). Returns (path, the true T_base_cam of the corner camera)."""
    from e2data.converters import make_converter
    from e2data.episode import Episode
    from e2data.pipeline import run_conversion

    path = str(tmp_path_factory.mktemp("fixed") / "mw.zarr")
    common = ["--cameras", "corner", "--size", SIZE, "--max-steps", STEPS, "--out", path]
    res = runner.invoke(app, ["convert", "metaworld", "--tasks", ",".join(TASKS), "--count", "1", *map(str, common)])
    assert res.exit_code == 0, res.output
    conv = make_converter(
        "metaworld", tasks=list(TASKS), episodes="1:2", cameras=["corner"], size=SIZE, max_steps=STEPS
    )
    truth = []
    produce = conv.episodes

    def uncalibrated(items):
        for item, ep in produce(items):
            if isinstance(ep, Episode):
                cam = ep.cameras["corner"]
                truth.append(np.array(cam.T_base_cam, dtype=np.float64).reshape(-1, 4, 4)[0])
                cam.calibrated, cam.T_base_cam, cam.calibration = False, np.eye(4), {"K": "cam_fovy", "pose": "unknown"}
            yield item, ep

    conv.episodes = uncalibrated
    report = run_conversion(conv, path)
    assert report.written == len(TASKS), report.failed
    assert all(np.allclose(t, truth[0]) for t in truth)  # one fixed camera
    return path, truth[0]


def test_detector_train_records_its_coordinate_weight(fixed_store, tmp_path):
    path, _ = fixed_store
    det = str(tmp_path / "det.pt")
    base = ["calibrate", "detector", "train", "--store", path, "--out", det, "--image-size", str(SIZE)]
    res = runner.invoke(app, base + ["--steps", "1", "--batch-size", "4", "--coord-weight", "0.7", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["coord_weight"] == 0.7
    assert detector.load(det).cfg.coord_weight == 0.7  # the checkpoint says how it was trained
    res = runner.invoke(app, base + ["--coord-weight", "-1"])
    assert res.exit_code == 2 and "--coord-weight" in res.output


def test_fixed_camera_recovered_by_a_detector_learned_from_calibrated_episodes(fixed_store, tmp_path):
    path, T_true = fixed_store
    s = e2data.open_store(path)
    held = [e.index for e in s if not e.cameras["corner"].calibrated]
    assert len(held) == len(TASKS)
    det = str(tmp_path / "det.pt")
    res = runner.invoke(
        app,
        ["calibrate", "detector", "train", "--store", path, "--out", det, "--image-size", str(SIZE), "--steps", "200"]
        + ["--batch-size", "16", "--threads", "1", "--json"],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["cameras"] == ["corner"] and summary["label_checks"][0]["ok"]
    assert summary["train_frames"] < summary["frames"]  # one of the six calibrated episodes held out
    px = summary["validation"]["median_px"]
    assert px < 1.0, summary["validation"]
    # the uncalibrated episodes' camera, all six pooled (one scene: --group-by source)
    res = runner.invoke(
        app,
        ["calibrate", "run", "--store", path, "--where", "NOT calibrated", "--fixed", "corner", "--detector", det]
        + ["--group-by", "source", *LOOSE, "--write", "--json"],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["written"] == "v001" and [r["episode"] for r in out["results"]] == held
    rec = out["results"][0]["cameras"]["corner"]
    assert rec["ok"] and rec["group"] == "metaworld" and rec["group_episodes"] == len(held)
    # the detector's measured error carried into the gates (or the group's own residual, where larger), and
    # its held-out track scale error (or the group's own, beyond its noise)
    assert rec["systematic_px"] >= px - 1e-9
    k = summary["validation"]["track_scale"]
    assert np.isfinite(k) and summary["validation"]["track_scale_tracks"] >= 1
    shown = abs(rec["track_scale"]) - pool.SCALE_SIGMAS * rec["track_scale_std"]
    assert rec["systematic_scale"] == pytest.approx(max(abs(k), shown)), rec
    rot, tr = err(np.array(rec["T_base_cam"]), T_true)
    # Tolerance from the detector's measured pixel error: bias_deg / bias_mm is how far the camera moves when
    # every detection carries an error as large as the detector's held-out median error (a shift, scale or
    # shear of the pooled track, the kind of error a detector makes alike in every frame); std_deg / std_mm is
    # the 1-sigma of the per-frame noise left in the residuals. The recovered camera must be within their sum.
    assert rot < rec["bias_deg"] + rec["std_deg"] and tr < rec["bias_mm"] + rec["std_mm"], (rot, tr, rec)
    # the store serves it: calibrated, targets valid, validate counts nothing uncalibrated any more
    s = e2data.open_store(path)
    cam = s.episode(held[0]).cameras["corner"]
    assert cam.calibrated and cam.calibration["version"] == "v001" and cam.targets_mask.any()
    info = json.loads(runner.invoke(app, ["info", "--store", path, "--json"]).stdout)
    assert "corner: uncalibrated" not in info["calibration"], info["calibration"]
    assert runner.invoke(app, ["validate", "--store", path]).exit_code == 0
    # given tracks pool the same way: the true projections, one episode's camera moved (shifted 6 px)
    K = cam.K[0]
    tracks = {}
    for i in held:
        uv, _ = geometry.project(K, T_true, s.episode(i).ee_pose[:, :3, 3])
        tracks[f"{i}/corner"] = uv + (np.array([6.0, -4.0]) if i == held[2] else 0.0)
    np.savez(tmp_path / "tracks.npz", **tracks)
    res = runner.invoke(
        app,
        ["calibrate", "run", "--store", path, "--where", f"index IN {tuple(held)}", "--fixed", "corner"]
        + ["--detections", str(tmp_path / "tracks.npz"), "--group-by", "source", *LOOSE, "--json"],
    )
    assert res.exit_code == 3, res.output
    assert f"episode {held[2]} ({s.episode(held[2]).source_id}): corner: its " in res.output
    assert "did the camera move?" in res.output
    ok = [r for r in json.loads(res.stdout)["results"] if r["cameras"]["corner"]["ok"]]
    assert len(ok) == len(held) - 1
    rot, tr = err(np.array(ok[0]["cameras"]["corner"]["T_base_cam"]), T_true)
    assert rot < 0.05 and tr < 2.0, (rot, tr)  # exact tracks: only the solver's precision
