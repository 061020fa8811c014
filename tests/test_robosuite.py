"""robosuite source: real demonstration files (tests/data/robosuite, see its PROVENANCE.md), a file written by
robosuite's own DataCollectionWrapper + demo gatherer, generated episodes for several arms, and the one-line
errors for what the installed robosuite/MuJoCo cannot load.

Ground truth comes from robosuite itself (``camera_utils``, the simulator's sites and segmentation renders),
never from e2data's geometry code.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from e2data import action_spaces, geometry

DATA = Path(__file__).parent / "data" / "robosuite"
SIZE = 32

pytestmark = [
    pytest.mark.robosuite,
    pytest.mark.skipif(importlib.util.find_spec("robosuite") is None, reason="needs the robosuite extra"),
]


def cli(*args):
    from typer.testing import CliRunner

    from e2data.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def by_key(store):
    return {store.episode(i).source_id: store.episode(i) for i in range(len(store))}


def test_nothing_imports_robosuite_before_it_runs():
    code = (
        "import sys, e2data.cli, e2data.converters.robosuite, e2data.converters.robosuite_files, "
        "e2data.converters.robosuite_generate, e2data.commands.convert_robosuite, e2data.sim.robosuite, "
        "e2data.sim.robosuite_env, e2data.sim.robosuite_sim, e2data.sim.robosuite_experts\n"
        "print(','.join(m for m in ('robosuite', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


# --------------------------------------------------------------------------- real files
@pytest.fixture(scope="module")
def real_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("robosuite_real") / "store.zarr"
    res = cli(
        "convert",
        "robosuite",
        "--input",
        DATA,
        "--cameras",
        "agentview",
        "--size",
        SIZE,
        "--out",
        out,
        "--image-format",
        "png",
    )
    return res, out


def test_real_files_replay_from_the_env_or_their_own_model(real_store):
    """The 1.4 file replays through the installed task environment; the 1.0 Lift/Stack files, whose models the
    installed 1.4 tasks cannot bind, replay from their own model (``replay: model``), with the reason kept."""
    import e2data

    res, out = real_store
    text = " ".join(res.output.split())
    assert res.exit_code == 0, text
    assert "Traceback" not in res.output
    assert "5 episodes written" in text and "one-step replay qpos error " in text
    assert "lift_v14_2022/demo/demo_1 " in text.split("one-step replay qpos error ", 1)[1]
    eps = by_key(e2data.open_store(out))
    assert sorted(eps) == sorted(
        [f"lift_v14_2022/demo/demo_{i}" for i in (1, 2, 3)] + ["lift_panda/demo/demo_1", "stack_panda/demo/demo_1"]
    )
    for name, missing in (("lift_panda", "cube_g0_vis"), ("stack_panda", "cubeA_g0_vis")):
        e = eps[f"{name}/demo/demo_1"]
        assert e.metadata["replay"] == "model" and e.success is None
        assert f"no geom named '{missing}'" in e.metadata["replay_reason"]
    for i in (1, 2, 3):
        e = eps[f"lift_v14_2022/demo/demo_{i}"]
        assert e.metadata["replay"] == "env"
        assert e.success is True and e.task == "Lift" and e.robot == "panda" and e.language == ["lift the cube"]
        assert e.metadata["file_robosuite_version"] == "1.4.0" and e.metadata["model_file"] == "inline"
        # the installed simulator reproduces the recorded human demo step by step (to < 1 cm, most steps far closer)
        assert 0 <= e.metadata["max_qpos_error"] < 0.01
        np.testing.assert_allclose(np.diff(e.timestamps), 0.05)
    assert cli("validate", "--store", out, "--decode-frames", "all").exit_code == 0


def test_real_file_poses_match_robosuite_on_the_recorded_states(real_store):
    """Set recorded states in a bare MjSim built from the file's own XML and read everything with robosuite."""
    import h5py
    from robosuite.utils import camera_utils
    from robosuite.utils.binding_utils import MjSim

    import e2data
    from e2data.sim.robosuite_env import resolve_assets

    e = by_key(e2data.open_store(real_store[1]))["lift_v14_2022/demo/demo_2"]
    with h5py.File(DATA / "lift_v14_2022" / "demo.hdf5", "r") as f:
        g = f["data/demo_2"]
        states, actions = g["states"][()], g["actions"][()]
        sim = MjSim.from_xml_string(resolve_assets(g.attrs["model_file"])[0])
    assert len(e) == len(states)
    model = sim.model
    site, base = model.site_name2id("gripper0_grip_site"), model.body_name2id("robot0_base")
    fingers = [model.get_joint_qpos_addr(j) for j in ("gripper0_finger_joint1", "gripper0_finger_joint2")]
    cam = e.cameras["agentview"]
    for t in range(0, len(states), 37):
        sim.set_state_from_flattened(states[t])
        sim.forward()
        T_world_base = geometry.make_pose(sim.data.body_xmat[base].reshape(3, 3), sim.data.body_xpos[base])
        ee = T_world_base @ e.ee_pose[t]
        np.testing.assert_allclose(ee[:3, 3], sim.data.site_xpos[site], atol=1e-9)
        np.testing.assert_allclose(ee[:3, :3], sim.data.site_xmat[site].reshape(3, 3), atol=1e-9)
        # camera -> world from robosuite's own utility; K in OpenCV's pixel-centre convention = robosuite's - 0.5
        np.testing.assert_allclose(
            T_world_base @ cam.pose[t], camera_utils.get_camera_extrinsic_matrix(sim, "agentview"), atol=1e-9
        )
        K_robosuite = camera_utils.get_camera_intrinsic_matrix(sim, "agentview", SIZE, SIZE)
        np.testing.assert_allclose(cam.K[t], K_robosuite - np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]), atol=1e-9)
        q1, q2 = sim.data.qpos[fingers[0]], sim.data.qpos[fingers[1]]
        # gripper is stored float32: a number in [0, 1] within half a float32 ulp at 1 (2**-25)
        np.testing.assert_allclose(e.gripper[t], np.clip((q1 - q2) / 0.08, 0, 1), rtol=0, atol=2**-24)
    # commanded pose: the OSC_POSE goal of the recorded action (0.05 m per unit, world axes = base axes here)
    R_base_world = np.linalg.inv(np.array(e.metadata["T_world_base"]))[:3, :3]
    dp = e.ee_pose_cmd[:, :3, 3] - e.ee_pose[:, :3, 3]
    np.testing.assert_allclose(dp, (np.clip(actions[:, :3], -1, 1) * 0.05) @ R_base_world.T, atol=1e-12)
    np.testing.assert_allclose(e.gripper_cmd, (1 - np.clip(actions[:, 6], -1, 1)) / 2, rtol=0, atol=2**-24)  # float32


# --------------------------------------------------------------------------- a file written by robosuite itself
def robosuite_gatherer():
    """robosuite's own ``gather_demonstrations_as_hdf5``, compiled from the installed
    ``robosuite/scripts/collect_human_demonstrations.py``: importing that script would import its keyboard
    device (``pynput``, which needs a display), so only the function's definition is taken from it."""
    import ast
    import datetime
    import glob
    import os

    import h5py
    import robosuite

    path = Path(robosuite.__file__).parent / "scripts" / "collect_human_demonstrations.py"
    tree = ast.parse(path.read_text())
    function = next(
        n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "gather_demonstrations_as_hdf5"
    )
    namespace = {"os": os, "glob": glob.glob, "h5py": h5py, "np": np, "datetime": datetime, "suite": robosuite}
    exec(compile(ast.Module([function], type_ignores=[]), str(path), "exec"), namespace)
    return namespace["gather_demonstrations_as_hdf5"]


def _replay_qpos_bound(env) -> float:
    """How far a correct replay's qpos may be from the recorded one after one control step of ``env``.

    The converter sets each recorded state (time, qpos, qvel) and steps the recorded action, but a file holds
    no MuJoCo solver warm start (``qacc_warmstart``): each physics substep's constraint solve starts from
    another point and stops within the model's tolerance, not at float64 rounding (restoring the warm start
    too makes the replay bit-exact). The solver stops once scale * |grad| < ``opt.tolerance``, scale =
    1 / (meaninertia * nv), and the cost's Hessian is at least the mass matrix M, so qacc is off by at most
    tol * meaninertia * nv / lambda_min(M) (the cube's rotation, the lightest dof); n substeps of dt
    (semi-implicit Euler) integrate that to dt^2 * n(n+1)/2 of qpos. Lift: 1.4e-5 (a correct replay gives
    up to 2.4e-6, depending on the CPU); a replay fault moves qpos by about a step's motion (the converter
    on this demo with its actions or its states shifted by one step: 1.7e-2; qpos in the wrong order: 1.6)."""
    import mujoco

    model, data = env.sim.model._model, env.sim.data._data
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, M, data.qM)
    n = round(env.control_timestep / model.opt.timestep)
    dqacc = model.opt.tolerance * model.stat.meaninertia * model.nv / np.linalg.eigvalsh(M).min()
    return float(dqacc * model.opt.timestep**2 * n * (n + 1) / 2)


def test_data_collection_wrapper_file_replays(tmp_path):
    """A Lift demo collected through robosuite's DataCollectionWrapper and gathered into demo.hdf5 by its own
    collect_human_demonstrations.gather_demonstrations_as_hdf5 (the scripted expert plays the human)."""
    import h5py
    import robosuite
    from robosuite import load_controller_config
    from robosuite.wrappers import DataCollectionWrapper

    import e2data
    from e2data.sim.robosuite_control import OscMap
    from e2data.sim.robosuite_experts import LiftExpert

    config = {
        "env_name": "Lift",
        "robots": "Panda",
        "controller_configs": load_controller_config(default_controller="OSC_POSE"),
    }
    env = robosuite.make(
        **config,
        has_renderer=False,
        has_offscreen_renderer=False,
        ignore_done=True,
        use_camera_obs=False,
        reward_shaping=True,
        control_freq=20,
    )
    raw = tmp_path / "raw"
    env = DataCollectionWrapper(env, str(raw))
    np.random.seed(3)
    env.reset()
    controller = env.robots[0].controller
    expert = LiftExpert(
        env.env,
        OscMap.from_limits(controller.input_max, controller.input_min, controller.output_max, controller.output_min),
        np.random.default_rng(3),
    )
    site = env.sim.model.site_name2id("gripper0_grip_site")
    for _ in range(120):
        T = geometry.make_pose(env.sim.data.site_xmat[site].reshape(3, 3), env.sim.data.site_xpos[site])
        env.step(expert.act(T))
        if env._check_success() and expert.done:
            break
    replay_bound, nq = _replay_qpos_bound(env.env), env.sim.model.nq
    env.close()
    demo_dir = tmp_path / "demo"
    demo_dir.mkdir()
    robosuite_gatherer()(str(raw), str(demo_dir), json.dumps(config))
    out = tmp_path / "s.zarr"
    res = cli(
        "convert",
        "robosuite",
        "--input",
        demo_dir / "demo.hdf5",
        "--cameras",
        "agentview,robot0_eye_in_hand",
        "--size",
        SIZE,
        "--out",
        out,
        "--instruction",
        "pick the red cube up",
    )
    assert res.exit_code == 0, res.output
    (e,) = by_key(e2data.open_store(out)).values()
    assert e.success is True and e.language == ["pick the red cube up"] and e.metadata["layout"] == "robosuite"
    # recorded and replayed by the same robosuite: step for step, within the constraint solver's stopping rule
    assert e.metadata["max_qpos_error"] < replay_bound, (e.metadata["max_qpos_error"], replay_bound)
    with h5py.File(demo_dir / "demo.hdf5", "r") as f:
        qpos = f["data/demo_1/states"][:, 1 : 1 + nq]
    assert replay_bound < 1e-2 * np.abs(np.diff(qpos, axis=0)).max()  # a step off by one would stand out
    assert e.cameras["robot0_eye_in_hand"].wrist and not e.cameras["agentview"].wrist
    closing = int(np.argmax(e.gripper_cmd < 0.5))  # the first close command
    assert e.gripper[:closing].max() > 0.9 and e.gripper[-1] < 0.7  # opens first, closed on the cube at the end


# --------------------------------------------------------------------------- versions and models that cannot load
def test_version_mismatch_and_rejected_models_are_one_line(tmp_path):
    import h5py

    import e2data

    old = tmp_path / "old.hdf5"
    shutil.copy(DATA / "lift_v14_2022" / "demo.hdf5", old)
    with h5py.File(old, "a") as f:
        f["data"].attrs["repository_version"] = "0.3.0"
    res = cli(
        "convert", "robosuite", "--input", old, "--out", tmp_path / "a.zarr", "--size", SIZE, "--cameras", "agentview"
    )
    text = " ".join(res.output.split())
    # a 0.x file has no installed environment: it replays from its own model
    assert res.exit_code == 0, text
    assert "Traceback" not in res.output
    assert {e.metadata["replay"] for e in (e2data.open_store(tmp_path / "a.zarr").episode(i) for i in range(3))} == {
        "model"
    }

    legacy = tmp_path / "legacy.hdf5"
    shutil.copy(DATA / "lift_v14_2022" / "demo.hdf5", legacy)
    with h5py.File(legacy, "a") as f:
        for name in ("demo_2", "demo_3"):
            del f[f"data/{name}"]
        g = f["data/demo_1"]
        # an MJCF attribute of the 0.x/1.0 era that MuJoCo >= 2.3.3 removed
        g.attrs["model_file"] = g.attrs["model_file"].replace("<compiler ", '<compiler coordinate="global" ', 1)
    res = cli(
        "convert",
        "robosuite",
        "--input",
        legacy,
        "--out",
        tmp_path / "b.zarr",
        "--size",
        SIZE,
        "--cameras",
        "agentview",
    )
    text = " ".join(res.output.split())
    assert res.exit_code == 3, text
    assert (
        "demo_1: model_file: a model that the installed robosuite 1.4.0 loads (file from robosuite 1.4.0): "
        "MuJoCo 3.3.0 rejects the model XML" in text
    )
    assert "coordinate" in text and "Traceback" not in res.output

    res = cli("convert", "robosuite", "--input", tmp_path / "missing.hdf5", "--out", tmp_path / "c.zarr")
    assert res.exit_code == 1 and "no such file or folder" in res.output
    res = cli("convert", "robosuite", "--generate", "--robot", "Baxter2", "--out", tmp_path / "d.zarr")
    assert res.exit_code == 1 and "--robot 'Baxter2'" in res.output


# --------------------------------------------------------------------------- generated episodes
def segmentation(sim, camera: str) -> np.ndarray:
    """(SIZE, SIZE, 2) [object type, object id] per pixel, row 0 = top: MuJoCo's segmentation render
    (mjRND_SEGMENT + mjRND_IDCOLOR: segid + 1 coded in the RGB bytes) in robosuite's own render context.
    robosuite 1.4's ``read_pixels(segmentation=True)`` overflows uint8 under NumPy 2, so the ids are decoded here."""
    import mujoco

    context = sim._render_context_offscreen
    context.render(width=SIZE, height=SIZE, camera_id=sim.model.camera_name2id(camera), segmentation=True)
    rgb = np.empty((SIZE, SIZE, 3), dtype=np.uint8)
    mujoco.mjr_readPixels(rgb=rgb, depth=None, viewport=mujoco.MjrRect(0, 0, SIZE, SIZE), con=context.con)
    ids = rgb[..., 0].astype(np.int64) + rgb[..., 1].astype(np.int64) * 256 + rgb[..., 2].astype(np.int64) * 65536
    table = np.full((context.scn.ngeom + 1, 2), -1, dtype=np.int64)
    for i in range(context.scn.ngeom):
        geom = context.scn.geoms[i]
        if geom.segid != -1:
            table[geom.segid + 1] = (geom.objtype, geom.objid)
    ids[ids >= len(table)] = 0
    return table[ids][::-1]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """Panda Lift with the agentview camera randomised, through the converter API, with ground truth read
    from the simulator at every recorded step (robosuite's camera utilities and segmentation render)."""
    import mujoco
    from robosuite.utils import camera_utils

    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    truth = {}

    def hook(env, key, t):
        sim = env.sim
        model = sim.model
        site = model.site_name2id("gripper0_grip_site")
        base = model.body_name2id("robot0_base")
        body_names = np.array([model.body_id2name(b) or "" for b in range(model.nbody)])
        rec = {
            "T_world_base": geometry.make_pose(sim.data.body_xmat[base].reshape(3, 3), sim.data.body_xpos[base]),
            "site": geometry.make_pose(sim.data.site_xmat[site].reshape(3, 3), sim.data.site_xpos[site]),
            "cams": {},
        }
        for cam in ("agentview", "robot0_eye_in_hand"):
            c = {"T_world_cam": camera_utils.get_camera_extrinsic_matrix(sim, cam)}
            if t % 10 == 0:
                seg = segmentation(sim, cam)
                is_geom = seg[..., 0] == int(mujoco.mjtObj.mjOBJ_GEOM)
                bodies = model.geom_bodyid[np.clip(seg[..., 1], 0, model.ngeom - 1)]
                c["gripper_mask"] = is_geom & np.char.startswith(body_names[bodies], "gripper0_")
            rec["cams"][cam] = c
        truth[(key, t)] = rec

    conv = make_converter(
        "robosuite",
        generate=True,
        robot="Panda",
        task="Lift",
        episodes=2,
        randomize_camera=True,
        size=SIZE,
        step_hook=hook,
    )
    out = tmp_path_factory.mktemp("robosuite_gen") / "store.zarr"
    report = run_conversion(conv, str(out), encoding="png")
    conv.close()
    return report, out, truth


def test_generated_poses_and_projection_agree_with_robosuite(generated):
    import e2data

    report, out, truth = generated
    assert report.written == 2 and not report.failed, report.failed
    s = e2data.open_store(out)
    checked = 0
    for e in by_key(s).values():
        assert e.success is True and e.robot == "panda" and e.language == ["lift the cube"]
        for t in range(len(e)):
            gt = truth[(e.source_id, t)]
            np.testing.assert_allclose(np.array(e.metadata["T_world_base"]), gt["T_world_base"], atol=1e-9)
            np.testing.assert_allclose(gt["T_world_base"] @ e.ee_pose[t], gt["site"], atol=1e-9)
            for name, cam in e.cameras.items():
                c = gt["cams"][name]
                np.testing.assert_allclose(gt["T_world_base"] @ cam.pose[t], c["T_world_cam"], atol=1e-9)
                if "gripper_mask" in c:
                    uv, z = geometry.project(cam.K[t], cam.pose[t], e.ee_pose[t][:3, 3])
                    rows, cols = np.nonzero(c["gripper_mask"])
                    assert z > 0 and len(rows), (name, t)
                    assert (
                        cols.min() - 1.5 <= uv[0] <= cols.max() + 1.5 and rows.min() - 1.5 <= uv[1] <= rows.max() + 1.5
                    ), (name, t, uv)
                    checked += 1
    assert checked >= 8
    assert cli("validate", "--store", out, "--decode-frames", "all").exit_code == 0


def test_camera_randomisation_is_seeded_within_its_range(generated, tmp_path):
    import e2data
    from e2data.sim.robosuite_env import CameraRandomization

    s = e2data.open_store(generated[1])
    eps = by_key(s)
    ranges = CameraRandomization()
    poses = []
    for e in eps.values():
        draw = e.metadata["camera_randomization"]["draw"]
        assert abs(draw["yaw_deg"]) <= ranges.yaw_deg and abs(draw["pitch_deg"]) <= ranges.pitch_deg
        assert abs(draw["distance_scale"] - 1) <= ranges.distance_frac and abs(draw["roll_deg"]) <= ranges.roll_deg
        T = np.array(e.metadata["T_world_base"]) @ e.cameras["agentview"].pose[0]
        poses.append(T)
        # fixed during the episode
        np.testing.assert_allclose(
            e.cameras["agentview"].pose, e.cameras["agentview"].pose[:1].repeat(len(e), 0), atol=1e-12
        )
    assert np.linalg.norm(poses[0][:3, 3] - poses[1][:3, 3]) > 0.01  # a new camera per episode
    # episode 1 alone, in another store: the same scene, camera and expert
    out = tmp_path / "again.zarr"
    res = cli(
        "convert",
        "robosuite",
        "--generate",
        "--robot",
        "Panda",
        "--task",
        "Lift",
        "--start",
        "1",
        "--count",
        "1",
        "--randomize-camera",
        "--size",
        SIZE,
        "--out",
        out,
        "--image-format",
        "png",
    )
    assert res.exit_code == 0, res.output
    (again,) = by_key(e2data.open_store(out)).values()
    first = eps["Lift/Panda/00001"]
    np.testing.assert_allclose(again.cameras["agentview"].pose, first.cameras["agentview"].pose, atol=1e-12)
    np.testing.assert_allclose(again.ee_pose, first.ee_pose, atol=1e-9)
    # resumable: asking for 0:2 afterwards adds only episode 0
    res = cli(
        "convert",
        "robosuite",
        "--generate",
        "--robot",
        "Panda",
        "--task",
        "Lift",
        "--count",
        "2",
        "--randomize-camera",
        "--size",
        SIZE,
        "--out",
        out,
        "--image-format",
        "png",
    )
    assert res.exit_code == 0 and "1 episodes written" in " ".join(res.output.split()), res.output
    assert len(e2data.open_store(out)) == 2


@pytest.mark.parametrize("robot,task", [("UR5e", "Lift"), ("Jaco", "Lift"), ("Kinova3", "PickPlaceCan")])
def test_scripted_experts_succeed_on_other_arms(robot, task, tmp_path):
    import e2data

    out = tmp_path / "s.zarr"
    res = cli(
        "convert",
        "robosuite",
        "--generate",
        "--robot",
        robot,
        "--task",
        task,
        "--count",
        "1",
        "--cameras",
        "agentview",
        "--size",
        16,
        "--out",
        out,
    )
    assert res.exit_code == 0, res.output
    (e,) = by_key(e2data.open_store(out)).values()
    assert e.success is True and e.robot == robot.lower() and e.task == task
    closing = int(np.argmax(e.gripper_cmd < 0.5))  # the first close command
    assert closing > 0 and e.gripper[:closing].max() > 0.9  # opened while approaching
    assert e.gripper[closing + 10] < e.gripper[closing] - 0.05  # closes when commanded


def test_sawyer_builds_under_mujoco_3():
    """robosuite 1.4's Sawyer meshes fail MuJoCo 3's volume check unless ``shell_visual_meshes`` gives its
    visual-only meshes shell inertia; the bodies' own inertials, and so the dynamics, are unchanged."""
    from robosuite.models.robots.manipulators.sawyer_robot import Sawyer

    from e2data.sim.robosuite_sim import RobosuiteSim

    sim = RobosuiteSim("Lift", "Sawyer", ["agentview"], 16, seed=0)
    try:
        sim.reset(0)
        model = sim.env.sim.model
        head = model.body_name2id("robot0_head")
        np.testing.assert_allclose(model.body_mass[head], 1.5795)  # robot.xml's <inertial mass="1.5795">
        sim.step(np.zeros(sim.env.action_dim))
        assert np.isfinite(sim.observe().ee_pose).all()
    finally:
        sim.close()
    xml = Sawyer().asset
    assert {m.get("inertia") for m in xml.iter("mesh")} == {"shell"}  # every Sawyer mesh is visual only


# --------------------------------------------------------------------------- closed loop
class PerfectPolicy:
    """Predicts what a perfect policy trained on the stored episode would: the stored commanded poses as
    targets in the frames it was trained in (the original ones), decoded with the frames it is shown."""

    def __init__(self, episode, space: str, execute: int, horizon: int = 16):
        self.episode, self.space, self.execute, self.horizon, self.calls = episode, space, execute, horizon, 0
        self.cameras = list(episode.cameras)

    def act(self, obs, language, embodiment, generator):
        from e2data.learning.rollout import decode_chunk, policy_view

        e = self.episode
        steps = np.minimum(np.arange(self.calls * self.execute, self.calls * self.execute + self.horizon), len(e) - 1)
        self.calls += 1
        encode = action_spaces.ACTION_SPACES[self.space].encode
        y = encode(obs.T_base_cam[self.cameras[0]], obs.ee_pose, e.ee_pose_cmd[steps])
        y = np.concatenate([y, geometry.gripper_to_target(e.gripper_cmd[steps])[:, None]], axis=1)
        view = policy_view(obs, self.cameras, embodiment, 32, len(self.cameras))
        future, grip = decode_chunk(y, view, self.space, embodiment)
        return future, grip, y


def test_stored_commands_replayed_in_closed_loop_reproduce_the_episode(generated):
    """The stored commanded poses, through the evaluator's decoding, embodiment mapping and OSC action
    conversion, replay the generated episode exactly (also with the base and EE frames redefined for
    'ours'); absolute base-frame targets ('be') fail once the base frame is redefined."""
    import e2data
    from e2data.learning.rollout import Embodiment
    from e2data.learning.rollout_robosuite import run_episode
    from e2data.sim.robosuite_env import CameraRandomization
    from e2data.sim.robosuite_sim import RobosuiteSim

    episode = by_key(e2data.open_store(generated[1]))["Lift/Panda/00000"]
    g = Embodiment(base_shift=(0.2, -0.1, 0.0), base_rotate=(0, 0, 30), ee_rotate=(0, 0, 90))
    results = {}
    with RobosuiteSim(
        "Lift", "Panda", cameras=list(episode.cameras), size=SIZE, seed=0, randomize=CameraRandomization()
    ) as sim:
        for space, embodiment in [("ours", Embodiment()), ("ours", g), ("be", g)]:
            r, _ = run_episode(
                sim,
                PerfectPolicy(episode, space, execute=8),
                0,
                "lift the cube",
                max_steps=80,
                execute=8,
                embodiment=embodiment,
            )
            results[(space, embodiment.identity)] = (r.success, r.first_success_step, sim.ee_pose())
    ours, ours_changed = results[("ours", True)], results[("ours", False)]
    assert ours[0] and ours[1] == episode.metadata["first_success_step"] + 1
    assert ours_changed[:2] == ours[:2]
    np.testing.assert_allclose(ours_changed[2], ours[2], atol=1e-6)
    assert not results[("be", False)][0]


def test_eval_robosuite_runs_a_trained_policy_on_another_arm(generated, tmp_path):
    from e2data.learning.dataset import DataConfig
    from e2data.learning.policy import PolicyConfig
    from e2data.learning.train import TrainConfig, train

    run = tmp_path / "run"
    train(
        DataConfig(
            stores=[str(generated[1])],
            cameras=["agentview", "robot0_eye_in_hand"],
            image_size=32,
            horizon=8,
            val_fraction=0,
        ),
        PolicyConfig(hidden=32),
        TrainConfig(out=str(run), steps=2, batch_size=4, threads=1),
        progress=False,
    )
    out = tmp_path / "ev"
    res = cli(
        "eval",
        "robosuite",
        "--checkpoint",
        run,
        "--robot",
        "UR5e",
        "--task",
        "Lift",
        "--count",
        1,
        "--max-steps",
        6,
        "--execute",
        3,
        "--videos",
        1,
        "--out",
        out,
        "--threads",
        1,
        "--randomize-camera",
        "--base-shift",
        "0.2,-0.1,0",
        "--ee-rotate",
        "0,0,90",
    )
    assert res.exit_code == 0, res.output
    assert "Lift on UR5e: success rate" in " ".join(res.output.split())
    result = json.loads((out / "results.json").read_text())
    assert result["robot"] == "UR5e" and result["episodes"] == 1 and result["per_episode"][0]["steps"] == 6
    assert Path(result["per_episode"][0]["video"]).is_file()
    res = cli("eval", "robosuite", "--checkpoint", run, "--robot", "Fanuc", "--out", out)
    assert res.exit_code == 1 and "--robot 'Fanuc'" in res.output


def test_randomize_start_moves_the_first_pose_by_the_drawn_world_offset(tmp_path):
    """``--randomize-start r``: each generated episode's first recorded EE pose is the default start moved by
    the offset recorded in its metadata (the stored pose is in the base frame: mapped to the world through the
    recorded T_world_base; an offset applied with the wrong sign or not at all fails), orientation kept; the draws
    differ per episode and stay inside [-r, r]."""
    import e2data

    common = ["--generate", "--robot", "Panda", "--count", "2", "--cameras", "agentview", "--size", "16"]
    common += ["--max-steps", "3", "--steps-after-success", "0"]
    moved, still = tmp_path / "moved.zarr", tmp_path / "still.zarr"
    assert cli("convert", "robosuite", *common, "--randomize-start", "0.08", "--out", moved).exit_code == 0
    assert cli("convert", "robosuite", *common, "--out", still).exit_code == 0
    a, b = by_key(e2data.open_store(moved)), by_key(e2data.open_store(still))
    draws = []
    for key, ep in a.items():
        draw = np.array(ep.metadata["start_offset"]["draw_world_m"])
        assert ep.metadata["start_offset"]["max_m"] == 0.08 and np.all(np.abs(draw) <= 0.08)
        world = [np.array(e.metadata["T_world_base"]) @ e.ee_pose[0] for e in (ep, b[key])]
        np.testing.assert_allclose(world[0][:3, 3] - world[1][:3, 3], draw, atol=0.005)  # the settle's 3 mm + noise
        cos = (np.trace(world[0][:3, :3].T @ world[1][:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 3.0
        assert "start_offset" not in b[key].metadata
        draws.append(draw)
    assert np.linalg.norm(draws[0] - draws[1]) > 0.01
    res = cli("convert", "robosuite", "--input", DATA, "--randomize-start", "0.05", "--out", tmp_path / "r.zarr")
    assert res.exit_code != 0 and "--randomize-start needs --generate" in res.output


def test_an_unreachable_start_is_that_episodes_error_and_the_run_goes_on(tmp_path):
    """Panda's episode 17 draws a start (seed 0, 0.1 m) that its OSC settle misses by 15 mm: that episode is
    reported in one line and skipped; episode 16 is written."""
    import e2data

    out = tmp_path / "s.zarr"
    res = cli(
        "convert", "robosuite", "--generate", "--robot", "Panda", "--start", "16", "--count", "2",
        "--randomize-start", "0.1", "--cameras", "agentview", "--size", "16", "--max-steps", "3", "--out", out,
    )  # fmt: skip
    assert "skipped episode Lift/Panda/00017: start_offset: a reachable EE start" in res.output
    assert [e.source_id for e in e2data.open_store(out)] == ["Lift/Panda/00016"]
