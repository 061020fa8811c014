"""Meta-world source on the real simulator: images agree with K and poses, semantics, seeds, flags."""

import numpy as np
import pytest
from conftest import make_metaworld_store

import e2data
from e2data import geometry
from e2data.converters import make_converter
from e2data.errors import E2DataError
from e2data.pipeline import run_conversion
from e2data.sim.metaworld import MetaworldSim
from e2data.validate import validate_episode


def _finger_geoms(model):
    """Geoms of the finger claws and pads, between which tcp_center lies."""
    import mujoco

    bodies = {
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("rightclaw", "rightpad", "leftclaw", "leftpad")
    }
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies]


def _distance_to(mask, u, v):
    """Distance to the nearest pixel of ``mask`` (0 when (u, v) lies inside the mask's bounding box)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return np.inf
    if xs.min() - 0.5 <= u <= xs.max() + 0.5 and ys.min() - 0.5 <= v <= ys.max() + 0.5:
        return 0.0  # tcp_center lies between the fingers, often over the gap: the box of the fingers is the target
    return float(np.min(np.hypot(xs - u, ys - v)))


@pytest.mark.parametrize("camera", ["corner", "corner2"])
def test_ee_projects_onto_the_gripper(metaworld_store, camera):
    """Project the stored T_base_ee (tcp_center) with the stored K and pose: at every step it lands between
    the fingers (inside their pixel box) in the simulator's own segmentation render of the same state, turned
    upright like the stored frames (180 degrees: both axes). Image orientation itself (a rotation, never a
    mirror) is checked against the stored frames and poses below."""
    import warnings

    from metaworld.policies import ENV_POLICY_MAP

    ep = e2data.open_store(metaworld_store).episode(0)
    cam = ep.cameras[camera]
    S = 192  # check at a higher resolution than stored: K scales, the pose does not depend on the size
    sim = MetaworldSim("reach-v3", cameras=[camera], size=S)
    env, renderer, ids = sim.env, sim.renderer, sim.camera_ids
    obs = sim.reset(0)
    assert sim.episode_seed(0) == ep.metadata["seed"]
    policy = ENV_POLICY_MAP["reach-v3"]()
    fingers = _finger_geoms(env.model)
    K = geometry.K_scale(cam.K[0], S / cam.width, S / cam.height)
    assert camera in sim.turned  # MuJoCo renders the corner cameras upside down
    hits = []
    for t in range(len(ep)):
        renderer.enable_segmentation_rendering()
        renderer.update_scene(env.data, camera=ids[camera])
        seg = renderer.render()[..., 0].copy()  # MuJoCo's raw view
        renderer.disable_segmentation_rendering()
        uv, z = geometry.project(K, cam.pose[t], ep.ee_pose[t, :3, 3])
        assert z > 0
        mask = np.isin(seg, fingers)
        hits.append(_distance_to(mask[::-1, ::-1], uv[0], uv[1]))  # turned upright: a 180 degree rotation
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, *_ = env.step(np.clip(policy.get_action(obs), -1, 1))
    hits = np.array(hits)
    assert hits.max() == 0.0, (
        f"the end-effector projects {hits.max():.1f} px outside the fingers (step {hits.argmax()})"
    )
    sim.close()


@pytest.mark.parametrize("camera", ["corner", "corner2"])
def test_upright_is_a_rotation_about_the_optical_axis(metaworld_store, camera):
    """The stored pose of a turned camera is MuJoCo's camera (OpenCV axes) rotated 180 degrees about its
    optical axis: det +1, the same optical axis and centre, x and y reversed; its image "down" axis now
    points down in the world. A mirror (det -1) or an unturned pose fails."""
    ep = e2data.open_store(metaworld_store).episode(0)
    with MetaworldSim("reach-v3", cameras=[camera], size=64, upright=False) as raw:
        raw.reset(0)
        T_raw = raw.camera_pose(camera)
    T = ep.cameras[camera].pose[0]
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(T[:3, 2], T_raw[:3, 2], atol=1e-9)  # optical axis
    np.testing.assert_allclose(T[:3, 3], T_raw[:3, 3], atol=1e-9)  # centre
    np.testing.assert_allclose(T[:3, :2], -T_raw[:3, :2], atol=1e-9)  # x and y reversed
    assert T[2, 1] < -0.4 < 0.4 < T_raw[2, 1]  # image "down" points down in the world, was up
    assert ep.cameras[camera].calibration["upright"] == geometry.UPRIGHT_NOTE


def test_stored_frames_are_the_renders(metaworld_store):
    """Stored frames are MuJoCo's renders, the turned cameras' rotated 180 degrees (never mirrored)."""
    ep = e2data.open_store(metaworld_store).episode(0)
    sim = MetaworldSim("reach-v3", cameras=list(ep.cameras), size=64)
    sim.reset(0)
    assert sim.turned == ["corner", "corner2"] and ep.metadata["upright"] == ["corner", "corner2"]
    for name in ep.cameras:
        sim.renderer.update_scene(sim.data, camera=sim.camera_ids[name])
        raw = sim.renderer.render().astype(int)
        stored = ep.cameras[name].frame(0)
        expected = raw[::-1, ::-1] if name in sim.turned else raw
        assert np.abs(expected - stored).mean() < 6  # JPEG q95 of the same render
        np.testing.assert_array_equal(sim.render(name), expected)
        others = [raw[::-1], raw[:, ::-1]] + ([raw] if name in sim.turned else [raw[::-1, ::-1]])
        assert all(np.abs(o - stored).mean() > 6 for o in others)  # not a mirror, not the other orientation
    sim.close()


def test_no_upright_keeps_the_raw_view_and_both_project_alike(metaworld_store, tmp_path):
    """--no-upright stores MuJoCo's raw view; the default store is the same episode turned: its frames are
    the raw frames rotated 180 degrees and every point projects to (W-1-u, H-1-v)."""
    up = e2data.open_store(metaworld_store).episode(0)
    make_metaworld_store(
        tmp_path / "raw.zarr", episodes=1, cameras=("corner", "gripperPOV"), max_steps=6, upright=False
    )
    raw = e2data.open_store(tmp_path / "raw.zarr").episode(0)
    assert "upright" not in raw.metadata and "upright" not in raw.cameras["corner"].calibration
    assert geometry.upside_down(raw.cameras["corner"].pose) and not geometry.upside_down(up.cameras["corner"].pose)
    p = raw.ee_pose[:6, :3, 3]
    uv_raw, z_raw = geometry.project(raw.cameras["corner"].K, raw.cameras["corner"].pose, p)
    uv_up, z_up = geometry.project(up.cameras["corner"].K[:6], up.cameras["corner"].pose[:6], p)
    np.testing.assert_allclose(z_up, z_raw, atol=1e-12)
    np.testing.assert_allclose(uv_up, 63 - uv_raw, atol=1e-9)
    for t in (0, 5):
        assert np.abs(up.cameras["corner"].frame(t).astype(int) - raw.cameras["corner"].frame(t)[::-1, ::-1]).mean() < 6
    np.testing.assert_allclose(raw.cameras["gripperPOV"].pose, up.cameras["gripperPOV"].pose[:6])  # never upside down


def test_store_validates_and_records(metaworld_store):
    s = e2data.open_store(metaworld_store)
    assert len(s) == 2
    for ep in s:
        assert validate_episode(ep, decode_frames="all") == []
        assert ep.source == "metaworld" and ep.task == "reach-v3" and ep.robot == "sawyer"
        assert ep.language == ["reach the goal position"]
        assert ep.success is True
        assert ep.cameras["gripperPOV"].wrist and not ep.cameras["corner"].wrist
        assert "upright" in ep.cameras["corner"].calibration and "upright" not in ep.cameras["gripperPOV"].calibration
        # gripperPOV is a MuJoCo "track" camera on the hand body: it keeps a fixed world-frame offset from
        # the hand and a fixed world orientation while the hand moves
        wrist = ep.cameras["gripperPOV"].pose
        assert np.ptp(wrist[:, :3, 3], axis=0).max() > 0.01  # it moves
        np.testing.assert_allclose(wrist[:, :3, :3], np.broadcast_to(wrist[0, :3, :3], (len(ep), 3, 3)), atol=1e-6)
        # fixed cameras do not move
        np.testing.assert_allclose(
            ep.cameras["corner"].pose, np.broadcast_to(ep.cameras["corner"].pose[0], (len(ep), 4, 4))
        )
        f = 0.5 * 64 / np.tan(np.deg2rad(45) / 2)
        np.testing.assert_allclose(ep.cameras["corner"].K[0], [[f, 0, 31.5], [0, f, 31.5], [0, 0, 1]])
        np.testing.assert_allclose(np.diff(ep.timestamps), 0.0125)
        assert ep.metadata["first_success_step"] is not None


def test_seeded_runs_reproduce(metaworld_store, tmp_path):
    ref = e2data.open_store(metaworld_store).episode(1)
    make_metaworld_store(tmp_path / "again.zarr", episodes="1:2", cameras=("corner",), max_steps=8)
    ep = e2data.open_store(tmp_path / "again.zarr").episode(0)
    assert ep.source_id == ref.source_id and len(ep) == 8
    np.testing.assert_allclose(ep.ee_pose, ref.ee_pose[:8])


def test_grasp_gripper_semantics_and_success_flags(tmp_path):
    """pick-place: the expert closes the gripper (commanded openness -> 0) and the measured openness follows;
    a run cut short is flagged unsuccessful and --success-only drops it."""
    r = make_metaworld_store(
        tmp_path / "pp.zarr", tasks=("pick-place-v3",), episodes=1, cameras=("corner",), size=32, max_steps=45
    )
    assert r.written == 1
    ep = e2data.open_store(tmp_path / "pp.zarr").episode(0)
    assert ep.gripper_cmd[0] >= 0.5 and ep.gripper_cmd.min() == 0.0
    closed_at = int(np.argmax(ep.gripper_cmd < 0.5))
    assert ep.gripper[-1] < ep.gripper[closed_at] - 0.05  # the fingers close after the close command
    assert ep.success is False  # 45 steps are too few to place
    conv = make_converter("metaworld", tasks=["pick-place-v3"], episodes=1, cameras=["corner"], size=32, max_steps=45)
    rep = run_conversion(conv, str(tmp_path / "only.zarr"), success_only=True)
    assert rep.written == 0 and rep.skipped_unsuccessful == 1


def test_bad_names_are_clear():
    with pytest.raises(E2DataError, match="unknown Meta-world task 'pick-plaec-v3'"):
        make_converter("metaworld", tasks=["pick-plaec-v3"])
    with pytest.raises(E2DataError, match="unknown Meta-world camera 'nocam'"):
        make_converter("metaworld", tasks=["reach-v3"], cameras=["nocam"], size=32)
    with pytest.raises(E2DataError, match="episodes '5:2'"):
        make_converter("metaworld", tasks=["reach-v3"], episodes="5:2")


def test_gripper_effort_convention_round_trips_and_closes_the_fingers():
    """The converter's openness = (1 - a[3]) / 2 and the evaluator's a[3] = 1 - 2 * openness are inverses, and
    executing openness 0 (closed) through ``action_towards`` closes Meta-world's fingers, openness 1 keeps them open."""
    from e2data.sim.metaworld import action_towards, effort_from_openness, openness_from_effort

    for effort in (-1.0, -0.3, 0.0, 0.6, 1.0):
        assert abs(effort_from_openness(openness_from_effort(effort)) - effort) < 1e-12
    assert openness_from_effort(1.0) == 0.0 and openness_from_effort(-1.0) == 1.0  # +1 closes
    measured = {}
    with MetaworldSim("reach-v3", cameras=["corner"], size=16, seed=0) as sim:
        for openness in (0.0, 1.0):
            obs = sim.reset(0)
            for _ in range(15):
                pose = sim.ee_pose()
                obs, _ = sim.step(action_towards(pose, openness, pose, sim.action_scale))
            measured[openness] = sim.observe(obs).gripper
    assert measured[0.0] < measured[1.0] - 0.3, measured


@pytest.mark.parametrize("drawn", [False, True])
def test_a_point_renders_where_its_projection_lies(drawn):
    """Sub-pixel check of K (focal, principal point at the pixel centre) and T_base_cam (upright turn and drawn
    views included): a small sphere drawn into MuJoCo's scene at points across the workspace renders with its
    centroid where ``geometry.project`` puts it (no shadow or reflection, so only the sphere's own pixels
    change). A half-pixel principal-point slip, a focal length 1 % off or a mirrored axis fails."""
    import mujoco

    from e2data.sim.robosuite_env import CameraRandomization

    S, cams = 256, ["corner", "corner2", "corner3"]
    ranges = CameraRandomization(yaw_deg=30.0, pitch_deg=15.0, distance_frac=0.15, target_m=0.05, roll_deg=5.0)
    rng = np.random.default_rng(0)
    with MetaworldSim("reach-v3", cameras=cams, size=S, randomize_cameras=ranges if drawn else None) as sim:
        sim.reset(0)
        r = sim.renderer
        for cam in cams:
            K, T = sim.K[cam], sim.camera_pose(cam)
            errs, offsets = [], []
            for _ in range(16):
                p = np.array([rng.uniform(-0.3, 0.3), rng.uniform(0.45, 0.9), rng.uniform(0.1, 0.35)])
                shots = []
                for marker in (False, True):
                    r.update_scene(sim.data, camera=sim.camera_ids[cam])
                    r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = r.scene.flags[
                        mujoco.mjtRndFlag.mjRND_REFLECTION
                    ] = 0
                    if marker:
                        g = r.scene.geoms[r.scene.ngeom]
                        size, rgba = np.array([0.02, 0.0, 0.0]), np.array([1.0, 0.0, 1.0, 1.0], np.float32)
                        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, size, p, np.eye(3).ravel(), rgba)
                        r.scene.ngeom += 1
                    shots.append(sim.orient(cam, r.render()).astype(int))
                vs, us = np.nonzero(np.abs(shots[1] - shots[0]).sum(-1) > 30)
                uv, z = geometry.project(K, T, p[None])
                if len(us) < 10 or z[0] <= 0:
                    continue  # hidden behind the arm or out of view
                errs.append([us.mean() - uv[0, 0], vs.mean() - uv[0, 1]])
                offsets.append(uv[0] - K[:2, 2])
            errs, offsets = np.array(errs), np.array(offsets)
            assert len(errs) >= 8, cam
            assert np.median(np.linalg.norm(errs, axis=1)) < 0.25, (cam, errs)
            scale = np.sum(errs * offsets) / np.sum(offsets**2)  # the renders' scale about the principal point - 1
            assert abs(scale) < 0.004, (cam, scale)
