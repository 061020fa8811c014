"""Robot masks (e2data.sim.masks) rendered by the real simulators on EGL: robosuite Lift with a Panda and a UR5e,
a LIBERO scene, Meta-world reach with a turned corner camera and the gripperPOV wrist camera.

Ground truth never comes from the mask code: the recorded end-effector is projected through the recorded K and
T_base_cam (``geometry.project``), and a geom's pixels are where a depth render changes when that geom alone is
hidden (its geom group switched off), a pass other than the segmentation one.
"""

from __future__ import annotations

import gc
import importlib.util

import numpy as np
import pytest

from e2data import geometry
from e2data.sim.masks import ARM, GRIPPER, SCENE

SIZE = 64
STEPS = 14
RADIUS = 3.0  # px: the projected end-effector is this close to the gripper's pixels (see gripper_distance)


def installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


needs_robosuite = [
    pytest.mark.robosuite,
    pytest.mark.skipif(not installed("robosuite"), reason="needs the robosuite extra"),
]
needs_metaworld = pytest.mark.skipif(not installed("metaworld"), reason="needs the metaworld extra")


def robosuite_test(fn):
    for mark in needs_robosuite:
        fn = mark(fn)
    return fn


def libero_available() -> bool:
    from e2data.converters.libero_setup import available

    return available()


# --------------------------------------------------------------------------- checks
def gripper_distance(mask: np.ndarray, uv: np.ndarray) -> float:
    """Distance (px) from ``uv`` to the gripper's pixels: 0 inside the box they span (the grip point lies between
    the fingertips, over what is seen between them: 12 px from either pad in Meta-world's gripperPOV at 64 px),
    else to the centre of the nearest one; inf when there is none."""
    rows, cols = np.nonzero(mask == GRIPPER)
    if not len(rows):
        return np.inf
    if cols.min() - 0.5 <= uv[0] <= cols.max() + 0.5 and rows.min() - 0.5 <= uv[1] <= rows.max() + 0.5:
        return 0.0
    return float(np.min(np.hypot(cols - uv[0], rows - uv[1])))


def ee_distances(masks: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, ee_pose: np.ndarray) -> list[float]:
    """Per step where the end-effector projects into the image in front of the camera: the distance from its
    pixel to the nearest gripper label. ``masks`` (T,H,W), ``T_base_cam`` and ``ee_pose`` (T,4,4)."""
    T, H, W = masks.shape
    out = []
    for t in range(T):
        uv, z = geometry.project(K, T_base_cam[t], ee_pose[t, :3, 3])
        if z > 0 and -0.5 <= uv[0] <= W - 0.5 and -0.5 <= uv[1] <= H - 0.5:
            out.append(gripper_distance(masks[t], uv))
    return out


def assert_labels(masks: np.ndarray) -> None:
    assert masks.dtype == np.uint8
    assert set(np.unique(masks).tolist()) <= {SCENE, ARM, GRIPPER}


def hidden_geom_pixels(depth_of, model, geoms) -> np.ndarray:
    """(H,W) bool: the pixels whose depth changes when ``geoms`` are hidden (geom group 5, off in every
    renderer here), i.e. where those geoms are the nearest surface. ``depth_of()`` renders the depth."""
    before = depth_of()
    groups = model.geom_group[geoms].copy()
    model.geom_group[geoms] = 5
    try:
        after = depth_of()
    finally:
        model.geom_group[geoms] = groups
    return np.abs(after - before) > 1e-4 * np.maximum(np.abs(before), 1e-6)


def interior(pixels: np.ndarray) -> np.ndarray:
    """The pixels of ``pixels`` whose four neighbours are in it too (an edge pixel's depth and its segment can
    come from different surfaces: the depth buffer is multisampled, the segmentation pass is not)."""
    p = np.pad(pixels, 1)
    return pixels & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]


def grown(pixels: np.ndarray) -> np.ndarray:
    """``pixels`` and their eight neighbours."""
    p = np.pad(pixels, 1)
    H, W = pixels.shape
    return np.any([p[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)


def assert_geom_label(mask: np.ndarray, pixels: np.ndarray, label: int, what: str) -> None:
    """Every inner pixel of a geom carries ``label``; each of its edge pixels is within one pixel of it."""
    inner = interior(pixels)
    assert inner.sum() >= 3, f"{what} is not in view"
    lacking = int((mask[inner] != label).sum())
    assert lacking == 0, f"{what}: {lacking} of its inner pixels lack label {label}"
    far = pixels & ~grown(mask == label)
    assert not far.any(), f"{what}: {far.sum()} of its pixels are more than a pixel from label {label}"


# --------------------------------------------------------------------------- robosuite
ROBOSUITE_CAMERAS = ("agentview", "robot0_eye_in_hand", "frontview")


def current(sim) -> None:
    """robosuite renders into whichever GL context is current: make the scene's own current."""
    sim.env.sim._render_context_offscreen.gl_ctx.make_current()


def close(thing, gl=None) -> None:
    """Close a simulator or renderer with its GL context ``gl`` current and free its GL objects now. robosuite
    1.4 (``MjRenderContext.__del__``) and ``mujoco.Renderer.close`` free their GL objects in whichever context is
    current: another simulator's would lose its framebuffers."""
    if gl is not None:
        gl.make_current()
    thing.close()
    gc.collect()


def record_lift(robot: str):
    from e2data.sim.robosuite import SceneRecorder
    from e2data.sim.robosuite_sim import RobosuiteSim

    sim = RobosuiteSim("Lift", robot, cameras=ROBOSUITE_CAMERAS, size=SIZE)
    sim.reset(0)
    recorder = SceneRecorder(sim.env, sim.cameras, SIZE, fingers=sim.recorder.fingers, robot_mask=True)
    expert = sim.expert(0)
    for _ in range(STEPS):
        recorder.record()
        sim.step(expert.act(recorder.recording.ee_world[-1]))
    recorder.record()
    cameras = recorder.episode_cameras(sim.T_base_world)
    ee = sim.T_base_world @ np.stack(recorder.recording.ee_world)
    return sim, recorder, cameras, recorder.episode_masks(), ee


@pytest.fixture(scope="module", params=["Panda", "UR5e"])
def lift(request):
    sim, recorder, cameras, masks, ee = record_lift(request.param)
    yield request.param, sim, recorder, cameras, masks, ee
    close(sim, sim.env.sim._render_context_offscreen.gl_ctx)


@robosuite_test
@pytest.mark.parametrize("camera", ["agentview", "robot0_eye_in_hand"])
def test_robosuite_ee_projects_onto_the_gripper_label(lift, camera):
    robot, _, _, cameras, masks, ee = lift
    cam = cameras[camera]
    assert_labels(masks[camera])
    d = ee_distances(masks[camera], cam.K, cam.T_base_cam, ee)
    assert len(d) == STEPS + 1, f"{robot} {camera}: the end-effector leaves the image"
    assert max(d) <= RADIUS, f"{robot} {camera}: gripper label {max(d):.1f} px from the end-effector"
    # the flip that turns robosuite's render upright is applied to the mask too: without it the check fails
    flipped = ee_distances(masks[camera][:, ::-1], cam.K, cam.T_base_cam, ee)
    assert min(flipped) > RADIUS, f"{robot} {camera}: the unflipped mask passes too"


@robosuite_test
def test_robosuite_masks_label_arm_and_gripper(lift):
    robot, _, _, _, masks, _ = lift
    front = masks["frontview"]
    assert_labels(front)
    for label in (SCENE, ARM, GRIPPER):
        assert (front == label).any(axis=(1, 2)).all(), f"{robot} frontview: label {label} missing in some step"
    assert not (masks["robot0_eye_in_hand"] == ARM).all()


def robosuite_depth(sim, camera: str) -> np.ndarray:
    """(SIZE, SIZE) depth buffer of robosuite's own render, row 0 = top."""
    current(sim)
    _, depth = sim.env.sim.render(camera_name=camera, height=SIZE, width=SIZE, depth=True)
    return depth[::-1].copy()


def body_geoms(model, prefix: str, visible_group: int = 1) -> list[int]:
    """The visual geoms (group 1: robosuite shows groups 1 and 2) of the bodies named ``prefix``*."""
    return [
        g
        for g in range(model.ngeom)
        if (model.body_id2name(int(model.geom_bodyid[g])) or "").startswith(prefix)
        and model.geom_group[g] == visible_group
    ]


@robosuite_test
def test_robosuite_known_geoms_carry_their_label(lift):
    """A link of the arm, the gripper's fingers and the table: their pixels (from depth, hidden one by one)
    carry label 1, 2 and 0."""
    robot, sim, recorder, _, _, _ = lift
    model = sim.env.sim.model
    current(sim)
    recorder.sync()
    mask = recorder.render_mask("frontview")
    link = {"Panda": "robot0_link4", "UR5e": "robot0_forearm_link"}[robot]
    for prefix, label in ((link, ARM), ("gripper0_", GRIPPER), ("table", SCENE)):
        geoms = body_geoms(model, prefix)
        assert geoms, prefix
        pixels = hidden_geom_pixels(lambda: robosuite_depth(sim, "frontview"), model, geoms)
        assert_geom_label(mask, pixels, label, f"{robot} {prefix}")


def robosuite_segment_ids(sim, camera: str) -> tuple[np.ndarray, dict]:
    """robosuite's own segmentation render (its context, ``segmentation=True``), decoded here (robosuite 1.4's
    decoder overflows uint8 under NumPy 2): (H,W) segment colour, row 0 = top, and colour -> (objtype, objid)."""
    import mujoco

    context = sim.env.sim._render_context_offscreen
    current(sim)
    context.render(width=SIZE, height=SIZE, camera_id=sim.env.sim.model.camera_name2id(camera), segmentation=True)
    rgb = np.empty((SIZE, SIZE, 3), dtype=np.uint8)
    mujoco.mjr_readPixels(rgb=rgb, depth=None, viewport=mujoco.MjrRect(0, 0, SIZE, SIZE), con=context.con)
    ids = rgb[..., 0].astype(np.int64) + (rgb[..., 1].astype(np.int64) << 8) + (rgb[..., 2].astype(np.int64) << 16)
    scene = context.scn
    table = {
        scene.geoms[i].segid + 1: (int(scene.geoms[i].objtype), int(scene.geoms[i].objid)) for i in range(scene.ngeom)
    }
    return ids[::-1], table


@robosuite_test
def test_robosuite_hidden_sites_are_not_in_the_mask(lift):
    """robosuite hides its sites by a negative alpha: MuJoCo's segmentation pass still draws them (robosuite's own
    segmentation shows them), the frame does not; the mask equals the mask of the model with those sites removed
    (alpha 0: MuJoCo leaves them out of the scene)."""
    import mujoco

    robot, sim, recorder, _, _, _ = lift
    model = sim.env.sim.model
    hidden = np.nonzero(model.site_rgba[:, 3] < 0)[0]
    ids, table = robosuite_segment_ids(sim, "robot0_eye_in_hand")
    site = int(mujoco.mjtObj.mjOBJ_SITE)
    drawn = sum(int((ids == c).sum()) for c, (kind, i) in table.items() if kind == site and i in set(hidden))
    assert drawn > 0, f"{robot}: no hidden site drawn by the segmentation pass (the check below would be empty)"
    current(sim)
    mask = recorder.render_mask("robot0_eye_in_hand")
    rgba = model.site_rgba.copy()
    model.site_rgba[hidden, 3] = 0.0
    try:
        removed = recorder.render_mask("robot0_eye_in_hand")
    finally:
        model.site_rgba[:] = rgba
    np.testing.assert_array_equal(mask, removed)


@robosuite_test
def test_robosuite_frames_are_the_same_with_masks(lift):
    """A recorder without masks and one with them read the same frames; a mask render between two frame
    renders leaves the second one unchanged."""
    from e2data.sim.robosuite import SceneRecorder

    robot, sim, recorder, _, _, _ = lift
    current(sim)
    plain = SceneRecorder(sim.env, sim.cameras, SIZE, fingers=recorder.fingers)
    assert not plain.robot_mask and "mask" not in plain.snapshot()
    plain.record()
    assert plain.recording.masks == {} and plain.episode_masks() == {}
    for camera in sim.cameras:
        before = plain.render(camera)
        recorder.render_mask(camera)
        np.testing.assert_array_equal(plain.render(camera), before)
        np.testing.assert_array_equal(recorder.render(camera), before)
        np.testing.assert_array_equal(plain.recording.frames[camera][-1], before)


@robosuite_test
def test_robosuite_body_labels():
    """Arm, mount and gripper bodies by their robosuite prefixes, everything under the gripper's root labelled
    gripper, the objects and the table scene."""
    from e2data.sim.masks import label_lookup, robosuite_bodies
    from e2data.sim.robosuite_env import make_env

    env = make_env("Lift", "Panda")
    model = env.sim.model
    lookup = label_lookup(model, robosuite_bodies())
    names = {model.body_id2name(b): int(lookup.body[b]) for b in range(model.nbody)}
    assert names["robot0_base"] == names["robot0_link7"] == names["robot0_right_hand"] == ARM
    assert names["mount0_pedestal"] == names["mount0_base"] == ARM
    assert names["gripper0_right_gripper"] == names["gripper0_finger_joint1_tip"] == GRIPPER
    assert names["cube_main"] == names["table"] == names["world"] == SCENE
    assert set(names.values()) == {SCENE, ARM, GRIPPER}
    site = model.site_name2id("gripper0_grip_site")
    assert lookup.site[site] == GRIPPER and lookup.geom.shape == (model.ngeom,)
    close(env, env.sim._render_context_offscreen.gl_ctx)


@pytest.mark.libero
@pytest.mark.skipif(not installed("robosuite") or not libero_available(), reason="needs the LIBERO extra")
def test_libero_ee_projects_onto_the_gripper_label():
    """A LIBERO scene (libero_spatial task 0, robosuite 1.4 model with LIBERO's mounted Panda) recorded by the
    replay core with masks, moved by a few actions."""
    import libero_fixtures

    from e2data import geometry as geo
    from e2data.sim.robosuite import SceneRecorder, hide_camera_observables

    _, bddl, init_states = libero_fixtures.task_paths()
    env = libero_fixtures.make_env(bddl, SIZE)
    try:
        env.seed(0)
        env.reset()
        cams = ["agentview", "robot0_eye_in_hand"]
        hide_camera_observables(env.env, cams)
        env.set_init_state(init_states[0])
        recorder = SceneRecorder(env.env, cams, SIZE, robot_mask=True)
        for action in [libero_fixtures.move(dz=0.4, rz=0.3)] * 4 + [libero_fixtures.move(dy=0.3)] * 4:
            recorder.record()
            env.step(action)
        recorder.record()
        T_base_world = geo.inv(recorder.T_world_base())
        cameras = recorder.episode_cameras(T_base_world)
        ee = T_base_world @ np.stack(recorder.recording.ee_world)
        masks = recorder.episode_masks()
        for camera in cams:
            assert_labels(masks[camera])
            d = ee_distances(masks[camera], cameras[camera].K, cameras[camera].T_base_cam, ee)
            assert len(d) == len(ee) and max(d) <= RADIUS, (camera, d)
            assert min(ee_distances(masks[camera][:, ::-1], cameras[camera].K, cameras[camera].T_base_cam, ee)) > RADIUS
        assert (masks["agentview"] == ARM).any() and (masks["agentview"] == GRIPPER).any()
    finally:
        close(env, env.env.sim._render_context_offscreen.gl_ctx)


# --------------------------------------------------------------------------- Meta-world
METAWORLD_CAMERAS = ("corner", "gripperPOV", "corner2")


def run_reach(upright: bool = True, robot_mask: bool = True):
    """Meta-world reach-v3 episode 0 under its scripted expert: the simulator and one observation per step."""
    import warnings

    from e2data.sim.metaworld import MetaworldSim

    sim = MetaworldSim("reach-v3", cameras=METAWORLD_CAMERAS, size=SIZE, upright=upright, robot_mask=robot_mask)
    obs = sim.reset(0)
    policy = sim.expert()
    seen = []
    for _ in range(STEPS):
        seen.append(sim.observe(obs))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, _ = sim.step(np.clip(policy.get_action(obs), -1, 1))
    seen.append(sim.observe(obs))
    return sim, seen


@pytest.fixture(scope="module")
def reach():
    sim, seen = run_reach()
    yield sim, seen
    close(sim, sim.renderer._gl_context)


def stacked(seen, camera: str):
    masks = np.stack([o.robot_mask[camera] for o in seen])
    poses = np.stack([o.T_base_cam[camera] for o in seen])
    return masks, seen[0].K[camera], poses, np.stack([o.ee_pose for o in seen])


@needs_metaworld
@pytest.mark.parametrize("camera", ["corner", "gripperPOV"])
def test_metaworld_ee_projects_onto_the_gripper_label(reach, camera):
    sim, seen = reach
    assert ("corner" in sim.turned) and ("gripperPOV" not in sim.turned)
    masks, K, poses, ee = stacked(seen, camera)
    assert_labels(masks)
    d = ee_distances(masks, K, poses, ee)
    assert len(d) == len(seen) and max(d) <= RADIUS, f"{camera}: gripper label {max(d):.1f} px from the end-effector"


@needs_metaworld
def test_metaworld_turned_mask_is_the_raw_mask_rotated(reach):
    """The mask of a camera turned upright is MuJoCo's raw mask rotated 180 degrees, exactly like its frame (and
    differs from the raw mask: the gripper is near the middle of the corner view, where the end-effector check
    alone would not see a missing turn)."""
    sim, seen = reach
    raw_sim, raw = run_reach(upright=False)
    try:
        assert raw_sim.turned == [] and "corner" in sim.turned
        for up, down in zip(seen, raw):
            np.testing.assert_array_equal(up.rgb["corner"], down.rgb["corner"][::-1, ::-1])
            np.testing.assert_array_equal(up.robot_mask["corner"], down.robot_mask["corner"][::-1, ::-1])
            np.testing.assert_array_equal(up.robot_mask["gripperPOV"], down.robot_mask["gripperPOV"])
        masks, K, poses, ee = stacked(seen, "corner")
        raw_masks = np.stack([o.robot_mask["corner"] for o in raw])
        assert not np.array_equal(masks, raw_masks)
        assert max(ee_distances(masks, K, poses, ee)) <= RADIUS
    finally:
        close(raw_sim, raw_sim.renderer._gl_context)


@needs_metaworld
def test_metaworld_known_geoms_carry_their_label(reach):
    """An arm link and the table in the turned corner2 view (depth rotated 180 degrees like the frame), the finger
    pads in gripperPOV (not turned)."""
    import mujoco

    sim, _ = reach
    model, data = sim.model, sim.data
    assert "corner2" in sim.turned and "gripperPOV" not in sim.turned
    depth = mujoco.Renderer(model, height=SIZE, width=SIZE)
    depth.enable_depth_rendering()

    def depth_of(camera):
        depth.update_scene(data, camera=sim.camera_ids[camera])
        image = depth.render()
        return (image[::-1, ::-1] if camera == "corner2" else image).copy()  # the frame's 180 degree turn

    def geoms_of(*bodies):
        ids = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies}
        return [g for g in range(model.ngeom) if model.geom_bodyid[g] in ids and model.geom_group[g] <= 2]

    cases = (
        ("corner2", ("right_l2",), ARM),
        ("gripperPOV", ("rightpad", "leftpad"), GRIPPER),
        ("corner2", ("tablelink",), SCENE),
    )
    try:
        for camera, bodies, label in cases:
            pixels = hidden_geom_pixels(lambda c=camera: depth_of(c), model, geoms_of(*bodies))
            assert_geom_label(sim.render_mask(camera), pixels, label, f"{camera} {bodies}")
    finally:
        close(depth, depth._gl_context)


@needs_metaworld
def test_metaworld_body_labels_follow_the_tree(reach):
    import mujoco

    from e2data.sim.masks import METAWORLD_BODIES, label_lookup

    sim, _ = reach
    model = sim.model
    lookup = label_lookup(model, METAWORLD_BODIES)

    def label(body):
        return int(lookup.body[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)])

    for body in ("pedestal", "head", "right_l0", "right_l6", "right_hand"):
        assert label(body) == ARM, body
    for body in ("hand", "rightclaw", "rightpad", "leftpad"):
        assert label(body) == GRIPPER, body
    for body in ("world", "tablelink", "obj", "mocap"):
        assert label(body) == SCENE, body


@needs_metaworld
def test_metaworld_frames_are_the_same_with_masks(reach):
    from e2data.errors import E2DataError

    _, seen = reach
    plain, plain_seen = run_reach(robot_mask=False)
    try:
        assert plain.mask_renderer is None and all(o.robot_mask is None for o in plain_seen)
        for a, b in zip(seen, plain_seen):
            for camera in METAWORLD_CAMERAS:
                np.testing.assert_array_equal(a.rgb[camera], b.rgb[camera])
        with pytest.raises(E2DataError, match="robot_mask=False"):
            plain.render_mask("corner")
    finally:
        close(plain, plain.renderer._gl_context)


@robosuite_test
# --------------------------------------------------------------------------- size
def test_mask_bytes_per_frame_against_jpeg(lift, reach):
    """Prints (asserts no size): mean bytes per frame of a mask as one (1,H,W) zstd chunk at levels 1 and 3 (the
    store's per-frame chunk and codec) and of the frame as JPEG (quality 95, the store's default) and PNG."""
    from numcodecs import Zstd

    from e2data.images import encode

    robot, _, recorder, _, masks, _ = lift
    rows = [(f"robosuite Lift {robot}", c, masks[c], np.stack(recorder.recording.frames[c])) for c in masks]
    _, seen = reach
    for c in METAWORLD_CAMERAS:
        rows.append(
            ("Meta-world reach", c, np.stack([o.robot_mask[c] for o in seen]), np.stack([o.rgb[c] for o in seen]))
        )
    print(f"\n{SIZE}x{SIZE} px, {STEPS + 1} frames: bytes/frame  mask zstd-1 | zstd-3 | frame JPEG q95 | PNG")
    for source, camera, m, rgb in rows:
        z1 = np.mean([len(Zstd(level=1).encode(np.ascontiguousarray(f))) for f in m])
        z3 = np.mean([len(Zstd(level=3).encode(np.ascontiguousarray(f))) for f in m])
        jpeg = np.mean([len(encode(f, "jpeg", 95)) for f in rgb])
        png = np.mean([len(encode(f, "png")) for f in rgb])
        print(f"{source:24s} {camera:20s} {z1:7.0f} | {z3:7.0f} | {jpeg:7.0f} | {png:7.0f}")
        assert z1 < m[0].nbytes
