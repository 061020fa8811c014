"""robosuite source, replay from a file's own model (``converters/robosuite_model``, ``sim/mujoco_replay``): files
the installed robosuite 1.4 task cannot bind, robosuite 0.x files, multi-arm files and the robomimic layout.

Files are written by robosuite's own DataCollectionWrapper + demo gatherer in the test, then edited the way
older robosuite versions differ (element names, 0.x naming and attributes); the shipped real 1.0 files are
checked against robosuite's own utilities. Ground truth comes from robosuite and bare MuJoCo (sites, camera
frames, segmentation renders), never from e2data's geometry code. Episodes are short (the cost is in
compiling and rendering the scenes).
"""

from __future__ import annotations

import ast
import datetime
import glob
import importlib.util
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data" / "robosuite"
SIZE = 32
STEPS = 16

pytestmark = [
    pytest.mark.robosuite,
    pytest.mark.skipif(importlib.util.find_spec("robosuite") is None, reason="needs the robosuite extra"),
]


def cli(*args):
    from typer.testing import CliRunner

    from e2data.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def convert(path, out, cameras="agentview,robot0_eye_in_hand", expect=0):
    res = cli("convert", "robosuite", "--input", path, "--cameras", cameras, "--size", SIZE, "--out", out,
              "--image-format", "png")  # fmt: skip
    assert res.exit_code == expect, res.output
    assert "Traceback" not in res.output
    return res


def only(out):
    import e2data

    s = e2data.open_store(out)
    assert len(s) == 1
    return s.episode(0)


def gatherer():
    """robosuite's own ``gather_demonstrations_as_hdf5`` from the installed ``scripts/collect_human_demonstrations.py``
    (importing the script would import its keyboard device, which needs a display)."""
    import h5py
    import robosuite

    path = Path(robosuite.__file__).parent / "scripts" / "collect_human_demonstrations.py"
    tree = ast.parse(path.read_text())
    fn = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "gather_demonstrations_as_hdf5")
    namespace = {"os": os, "glob": glob.glob, "h5py": h5py, "np": np, "datetime": datetime, "suite": robosuite}
    exec(compile(ast.Module([fn], type_ignores=[]), str(path), "exec"), namespace)
    return namespace["gather_demonstrations_as_hdf5"]


def collect(folder: Path, env_name: str, robots, steps: int = STEPS, seed: int = 0, **make) -> Path:
    """A demo.hdf5 written by robosuite's DataCollectionWrapper and gatherer: a scripted motion (down and
    sideways, the gripper closing halfway) with the OSC_POSE controller. The gatherer keeps only demos marked
    successful; the motion completes no task, so the demo is marked so before it is written."""
    import robosuite
    from robosuite import load_controller_config
    from robosuite.wrappers import DataCollectionWrapper

    config = {"env_name": env_name, "robots": robots, **make.pop("config", {})}
    config["controller_configs"] = load_controller_config(default_controller="OSC_POSE")
    env = robosuite.make(**config, has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False,
                         ignore_done=True, control_freq=20, **make)  # fmt: skip
    raw = folder / "raw"
    env = DataCollectionWrapper(env, str(raw))
    np.random.seed(seed)
    env.reset()
    arm = np.r_[0.3, -0.4, -0.6, 0.0, 0.0, 0.2]
    for t in range(steps):
        grip = -1.0 if t < steps // 2 else 1.0
        env.step(np.tile(np.r_[arm * np.cos(t / 5), grip], env.action_dim // 7))
    env.successful = True
    env.close()
    out = folder / "demo"
    out.mkdir()
    gatherer()(str(raw), str(out), json.dumps(config))
    return out / "demo.hdf5"


def edit(src: Path, dst: Path, xml=None, attrs=None, drop=(), demo="demo_1") -> Path:
    """A copy of a demo file with its (inline) model XML passed through ``xml`` and ``data`` attributes set."""
    import h5py

    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        g = f["data"][demo]
        if xml is not None:
            g.attrs["model_file"] = xml(g.attrs["model_file"])
        for name in drop:
            del g[name]
        for k, v in (attrs or {}).items():
            if v is None:
                del f["data"].attrs[k]
            else:
                f["data"].attrs[k] = v
    return dst


def rename(old: str, new: str):
    return lambda xml: xml.replace(f'name="{old}"', f'name="{new}"')


def truncate(src: Path, dst: Path, steps: int, demo: str = "demo_1") -> Path:
    """A copy with only ``demo``, cut to its first ``steps`` states and actions (``models/`` copied along)."""
    import h5py

    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    if (src.parent / "models").is_dir():
        shutil.copytree(src.parent / "models", dst.parent / "models", dirs_exist_ok=True)
    with h5py.File(dst, "a") as f:
        for name in [k for k in f["data"] if k != demo]:
            del f["data"][name]
        g = f["data"][demo]
        for name in [k for k in g if isinstance(g[k], h5py.Dataset)]:
            a = g[name][:steps]
            del g[name]
            g[name] = a
    return dst


def direct(xml: str):
    """The model and data of bare MuJoCo for a demo's XML (asset paths as robosuite resolves them)."""
    import mujoco

    from e2data.sim.robosuite_env import resolve_assets

    model = mujoco.MjModel.from_xml_string(resolve_assets(xml)[0])
    return model, mujoco.MjData(model)


def set_recorded(model, data, state):
    import mujoco

    data.time = state[0]
    data.qpos[:] = state[1 : 1 + model.nq]
    data.qvel[:] = state[1 + model.nq :]
    mujoco.mj_forward(model, data)


def site_pose(model, data, name):
    i = model.site(name).id
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = data.site_xmat[i].reshape(3, 3), data.site_xpos[i]
    return T


def body_pose(model, data, name):
    i = model.body(name).id
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = data.xmat[i].reshape(3, 3), data.xpos[i]
    return T


def camera_cv(model, data, name):
    """camera -> world with OpenCV axes: MuJoCo cameras look along -z with y up (MuJoCo's docs)."""
    i = model.camera(name).id
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = data.cam_xmat[i].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0]), data.cam_xpos[i]
    return T


def stored_equal(a, b, cameras, frames=True):
    """Two stored episodes of the same recorded states: poses to 1e-9 m/rad (float64 arithmetic on the same
    inputs), frames identical (the same renderer, model and state: the rasteriser is deterministic)."""
    np.testing.assert_allclose(b.ee_pose, a.ee_pose, atol=1e-9)
    np.testing.assert_allclose(b.gripper, a.gripper, atol=1e-9)
    np.testing.assert_allclose(b.joints, a.joints, atol=1e-9)
    np.testing.assert_allclose(b.timestamps, a.timestamps, atol=1e-9)
    for c in cameras:
        np.testing.assert_allclose(b.cameras[c].pose, a.cameras[c].pose, atol=1e-9)
        np.testing.assert_allclose(b.cameras[c].K, a.cameras[c].K, atol=1e-9)
        if frames:
            for t in range(len(a)):
                np.testing.assert_array_equal(b.cameras[c].frame(t), a.cameras[c].frame(t))


def test_the_model_replay_imports_neither_robosuite_nor_mujoco_before_it_runs():
    import subprocess
    import sys

    code = (
        "import sys, e2data.converters.robosuite_model, e2data.sim.mujoco_replay\n"
        "print(','.join(m for m in ('robosuite', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


# --------------------------------------------------------------------------- files both paths can replay
@pytest.fixture(scope="module")
def lift(tmp_path_factory):
    """A Lift demo written by robosuite's data collection, converted by the environment path."""
    tmp = tmp_path_factory.mktemp("lift")
    path = collect(tmp, "Lift", "Panda")
    convert(path, tmp / "env.zarr")
    return path, only(tmp / "env.zarr"), tmp


def test_a_renamed_geom_replays_from_the_model_like_the_env(lift):
    path, env_ep, tmp = lift
    renamed = edit(path, tmp / "renamed" / "demo.hdf5", xml=rename("cube_g0_vis", "cube_visual"))
    res = convert(renamed, tmp / "model.zarr")
    ep = only(tmp / "model.zarr")
    assert env_ep.metadata["replay"] == "env" and ep.metadata["replay"] == "model"
    assert "cannot bind this model: it has no geom named 'cube_g0_vis'" in ep.metadata["replay_reason"]
    stored_equal(env_ep, ep, ("agentview", "robot0_eye_in_hand"))
    # the commands: the same OSC_POSE goals from the file's controller config
    np.testing.assert_allclose(ep.ee_pose_cmd, env_ep.ee_pose_cmd, atol=1e-9)
    np.testing.assert_allclose(ep.gripper_cmd, env_ep.gripper_cmd, atol=1e-12)
    assert ep.gripper[-1] < ep.gripper[: STEPS // 2].max() - 0.1  # closing after the close command
    # no controller steps the actions: the fidelity is the kinematic fit of consecutive states
    assert ep.success is None and 0 <= ep.metadata["max_qpos_error"] < 0.01
    assert ep.metadata["naming"] == "robosuite 1.x" and ep.metadata["ee_frame"] == "gripper0_grip_site"
    assert "with no recorded success (stored with success=null)" in " ".join(res.output.split())
    assert cli("validate", "--store", tmp / "model.zarr", "--decode-frames", "all").exit_code == 0


def test_the_shipped_1_4_file_gives_the_same_episode_on_both_paths(tmp_path):
    src = truncate(DATA / "lift_v14_2022" / "demo.hdf5", tmp_path / "a" / "demo.hdf5", STEPS)
    renamed = edit(src, tmp_path / "b" / "demo.hdf5", xml=rename("cube_g0_vis", "cube_visual"))
    convert(src, tmp_path / "env.zarr", cameras="agentview")
    convert(renamed, tmp_path / "model.zarr", cameras="agentview")
    a, b = only(tmp_path / "env.zarr"), only(tmp_path / "model.zarr")
    assert (a.metadata["replay"], b.metadata["replay"]) == ("env", "model")
    stored_equal(a, b, ("agentview",))
    np.testing.assert_allclose(b.ee_pose_cmd, a.ee_pose_cmd, atol=1e-9)


@pytest.mark.parametrize("name,cube", [("lift_panda", "cube_g0_vis"), ("stack_panda", "cubeA_g0_vis")])
def test_shipped_1_0_files_replay_from_their_model(name, cube, tmp_path):
    """The real robosuite 1.0 demos (refused by the installed Lift/Stack: 1.0 element names) against robosuite's
    own camera utilities on a bare MjSim of the file's model."""
    import h5py
    from robosuite.utils import camera_utils
    from robosuite.utils.binding_utils import MjSim

    from e2data.sim.robosuite_env import resolve_assets

    src = truncate(DATA / name / "demo.hdf5", tmp_path / name / "demo.hdf5", STEPS)
    convert(src, tmp_path / "s.zarr", cameras="agentview")
    e = only(tmp_path / "s.zarr")
    assert e.metadata["replay"] == "model" and f"no geom named '{cube}'" in e.metadata["replay_reason"]
    assert e.metadata["file_robosuite_version"] == "1.0.0" and e.metadata["model_file"] == "models/model_1.xml"
    assert e.robot == "panda" and e.task == name.split("_")[0].capitalize() and e.success is None
    with h5py.File(src, "r") as f:
        states, actions = f["data/demo_1/states"][()], f["data/demo_1/actions"][()]
    sim = MjSim.from_xml_string(resolve_assets((src.parent / "models" / "model_1.xml").read_text())[0])
    model = sim.model
    site, base = model.site_name2id("gripper0_grip_site"), model.body_name2id("robot0_base")
    fingers = [model.get_joint_qpos_addr(j) for j in ("gripper0_finger_joint1", "gripper0_finger_joint2")]
    cam = e.cameras["agentview"]
    for t in range(len(states)):
        sim.set_state_from_flattened(states[t])
        sim.forward()
        T_world_base = np.eye(4)
        T_world_base[:3, :3], T_world_base[:3, 3] = sim.data.body_xmat[base].reshape(3, 3), sim.data.body_xpos[base]
        ee = T_world_base @ e.ee_pose[t]
        np.testing.assert_allclose(ee[:3, 3], sim.data.site_xpos[site], atol=1e-9)
        np.testing.assert_allclose(ee[:3, :3], sim.data.site_xmat[site].reshape(3, 3), atol=1e-9)
        np.testing.assert_allclose(
            T_world_base @ cam.pose[t], camera_utils.get_camera_extrinsic_matrix(sim, "agentview"), atol=1e-9
        )
        K = camera_utils.get_camera_intrinsic_matrix(sim, "agentview", SIZE, SIZE)
        np.testing.assert_allclose(cam.K[t], K - np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]), atol=1e-9)
        q1, q2 = sim.data.qpos[fingers[0]], sim.data.qpos[fingers[1]]
        np.testing.assert_allclose(e.gripper[t], np.clip((q1 - q2) / 0.08, 0, 1), atol=1e-9)
    R_base_world = np.linalg.inv(np.array(e.metadata["T_world_base"]))[:3, :3]
    dp = e.ee_pose_cmd[:, :3, 3] - e.ee_pose[:, :3, 3]
    np.testing.assert_allclose(dp, (np.clip(actions[:, :3], -1, 1) * 0.05) @ R_base_world.T, atol=1e-12)
    np.testing.assert_allclose(np.diff(e.timestamps), 0.05)
    assert cli("validate", "--store", tmp_path / "s.zarr", "--decode-frames", "all").exit_code == 0


# --------------------------------------------------------------------------- robosuite 0.x
def to_0x(src: Path, dst: Path) -> Path:
    """The 0.x form of a 1.4 demo: element names without the ``robot0_`` / ``gripper0_`` prefixes (0.x: base body
    ``base``, site ``grip_site``, camera ``eye_in_hand``, joints ``finger_joint1``...), the model in
    ``models/model_1.xml``, ``data`` attributes ``env`` (a 0.x name) and ``repository_version`` only, and no
    ``actions`` (0.x demos recorded joint velocities and gripper actuations)."""
    import h5py

    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        g = f["data/demo_1"]
        xml = re.sub(r'(name|joint|body|site|camera|mesh|material|texture|joint1|joint2)="(robot0_|gripper0_)',
                     r'\1="', g.attrs["model_file"])  # fmt: skip
        (dst.parent / "models").mkdir(exist_ok=True)
        (dst.parent / "models" / "model_1.xml").write_text(xml)
        g.attrs["model_file"] = "model_1.xml"
        T = len(g["states"])
        del g["actions"]
        g["joint_velocities"] = np.zeros((T, 7))
        g["gripper_actuations"] = np.zeros((T, 1))
        for k in list(f["data"].attrs):
            del f["data"].attrs[k]
        f["data"].attrs.update({"env": "PandaLift", "repository_version": "0.3.0", "date": "1-1-2019"})
    return dst


def test_a_0x_file_replays_from_its_model(lift):
    path, env_ep, tmp = lift
    old = to_0x(path, tmp / "0x" / "demo.hdf5")
    assert "gripper0_" not in (old.parent / "models" / "model_1.xml").read_text()
    convert(old, tmp / "0x.zarr", cameras="agentview,eye_in_hand")
    e = only(tmp / "0x.zarr")
    assert e.metadata["replay"] == "model" and e.metadata["naming"] == "robosuite 0.x"
    assert "0.x environments do not exist in the installed robosuite" in e.metadata["replay_reason"]
    assert (e.metadata["base_frame"], e.metadata["ee_frame"]) == ("base", "grip_site")
    assert e.metadata["gripper_joints"] == ["finger_joint1", "finger_joint2"]
    assert e.robot == "panda" and e.task == "Lift" and e.language == ["lift the cube"] and e.success is None
    assert e.cameras["eye_in_hand"].wrist and not e.cameras["agentview"].wrist
    assert e.ee_pose_cmd is None and e.gripper_cmd is None  # no OSC actions in a 0.x file
    env_ep.cameras["eye_in_hand"] = env_ep.cameras["robot0_eye_in_hand"]
    stored_equal(env_ep, e, ("agentview", "eye_in_hand"))  # renaming changes neither poses nor pixels
    assert cli("validate", "--store", tmp / "0x.zarr").exit_code == 0


# --------------------------------------------------------------------------- 1.0-style Door: frame-independent checks
def segmentation(model, data, camera: str) -> np.ndarray:
    """(SIZE, SIZE, 2) [object id, object type] per pixel, row 0 = top (``mujoco.Renderer``, visual geoms only)."""
    import mujoco

    option = mujoco.MjvOption()
    option.geomgroup[0] = 0
    renderer = mujoco.Renderer(model, SIZE, SIZE)
    try:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=camera, scene_option=option)
        return renderer.render().copy()
    finally:
        renderer.close()


def test_a_door_file_the_env_cannot_bind_converts_and_validates(tmp_path):
    import h5py
    import mujoco

    path = collect(tmp_path, "Door", "Panda", steps=20)
    old = edit(path, tmp_path / "old" / "demo.hdf5", xml=rename("Door_handle_base_visual", "Door_handle_base_vis"))
    convert(old, tmp_path / "s.zarr", cameras="agentview,robot0_eye_in_hand")
    e = only(tmp_path / "s.zarr")
    assert "Door cannot bind this model: it has no geom named 'Door_handle_base_visual'" in e.metadata["replay_reason"]
    assert e.metadata["replay"] == "model" and e.task == "Door" and e.language == ["open the door"]
    with h5py.File(old, "r") as f:
        xml, states = f["data/demo_1"].attrs["model_file"], f["data/demo_1/states"][()]
    model, data = direct(xml)
    gripper_bodies = {b for b in range(model.nbody) if model.body(b).name.startswith("gripper0_")}
    checked = 0
    for t in range(len(states)):
        set_recorded(model, data, states[t])
        T_world_base = body_pose(model, data, "robot0_base")
        T_world_ee = site_pose(model, data, "gripper0_grip_site")
        np.testing.assert_allclose(T_world_base @ e.ee_pose[t], T_world_ee, atol=1e-9)
        for name, cam in e.cameras.items():
            # camera -> grip site, independent of the base frame
            T_cam_ee = np.linalg.inv(camera_cv(model, data, name)) @ T_world_ee
            np.testing.assert_allclose(np.linalg.inv(cam.pose[t]) @ e.ee_pose[t], T_cam_ee, atol=1e-9)
        if t % 5 == 0:  # the end-effector projects onto the gripper in the agentview segmentation
            cam = e.cameras["agentview"]
            p = np.linalg.inv(cam.pose[t]) @ np.r_[e.ee_pose[t][:3, 3], 1.0]
            u, v = (cam.K[t] @ (p[:3] / p[2]))[:2]
            seg = segmentation(model, data, "agentview")
            geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            mask = geom & np.isin(model.geom_bodyid[np.clip(seg[..., 0], 0, model.ngeom - 1)], list(gripper_bodies))
            rows, cols = np.nonzero(mask)
            assert p[2] > 0 and len(rows), t
            assert cols.min() - 1.5 <= u <= cols.max() + 1.5 and rows.min() - 1.5 <= v <= rows.max() + 1.5, (t, u, v)
            checked += 1
    assert checked >= 4
    assert cli("validate", "--store", tmp_path / "s.zarr", "--decode-frames", "all").exit_code == 0


# --------------------------------------------------------------------------- robomimic layout (NutAssembly)
def robomimic_file(folder: Path) -> tuple[Path, dict]:
    """A robomimic-layout file of a NutAssemblySquare demo: ``env_args``, ``data/demo_1/{states, actions,
    rewards, dones, obs/<camera>_image}``, the model inline with a 1.0-era geom name. Images are made as
    robomimic's ``dataset_states_to_obs`` makes them (each recorded state set in the environment, its camera
    observations read, flipped to row 0 = top): agentview as robomimic writes it with one pixel marked,
    robot0_eye_in_hand left bottom-up, frontview shifted (a recording that is not this scene)."""
    import h5py
    import robosuite
    from robosuite import load_controller_config, macros

    src = collect(folder, "NutAssemblySquare", "Panda", steps=12)
    with h5py.File(src, "r") as f:
        g = f["data/demo_1"]
        states, actions, xml = g["states"][()], g["actions"][()], g.attrs["model_file"]
    cams = ("agentview", "robot0_eye_in_hand", "frontview")
    kwargs = {"robots": "Panda", "controller_configs": load_controller_config(default_controller="OSC_POSE"),
              "control_freq": 20, "reward_shaping": False}  # fmt: skip
    env = robosuite.make("NutAssemblySquare", **kwargs, has_renderer=False, has_offscreen_renderer=True,
                         use_camera_obs=True, camera_names=list(cams), camera_heights=SIZE, camera_widths=SIZE,
                         ignore_done=True)  # fmt: skip
    env.reset_from_xml_string(env.edit_model_xml(xml))
    images = {c: [] for c in cams}
    for s in states:
        env.sim.set_state_from_flattened(s)
        env.sim.forward()
        obs = env._get_observations(force_update=True)
        for c in cams:
            img = obs[f"{c}_image"]
            images[c].append(img[::-1] if macros.IMAGE_CONVENTION == "opengl" else img)
    env.close()
    upright = {c: np.stack(v) for c, v in images.items()}
    recorded = {
        "agentview": upright["agentview"].copy(),
        "robot0_eye_in_hand": upright["robot0_eye_in_hand"][:, ::-1].copy(),
        "frontview": np.roll(upright["frontview"], SIZE // 2, axis=2),
    }
    recorded["agentview"][:, 0, 0] = (255, 0, 255)
    path = folder / "robomimic" / "image.hdf5"
    path.parent.mkdir()
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "NutAssemblySquare", "type": 1, "env_kwargs": kwargs})
        g = data.create_group("demo_1")
        g.attrs["model_file"] = rename("SquareNut_g0_visual", "SquareNut_g0_vis")(xml)
        g["states"], g["actions"] = states, actions
        g["rewards"], g["dones"] = np.zeros(len(states)), np.r_[np.zeros(len(states) - 1), 1.0]
        for c, frames in recorded.items():
            g[f"obs/{c}_image"] = frames
    return path, {"upright": upright, "recorded": recorded}


def test_a_robomimic_file_replays_and_keeps_its_recorded_frames(tmp_path):
    path, frames = robomimic_file(tmp_path)
    out = tmp_path / "s.zarr"
    res = convert(path, out, cameras="agentview,robot0_eye_in_hand,frontview")
    e = only(out)
    text = " ".join(res.output.split())
    assert e.metadata["layout"] == "robomimic" and e.metadata["replay"] == "model"
    assert "no geom named 'SquareNut_g0_visual'" in e.metadata["replay_reason"]
    assert e.success is False and e.metadata["success_source"].startswith("rewards[-1]")  # sparse rewards, all 0
    assert e.ee_pose_cmd is not None and e.language == ["put the square nut on the square peg"]
    for t in range(len(e)):
        # agentview: the recording as it is (its marked pixel included), not a re-render
        np.testing.assert_array_equal(e.cameras["agentview"].frame(t), frames["recorded"]["agentview"][t])
        # robot0_eye_in_hand: recorded bottom-up, stored flipped = robomimic's upright frame
        np.testing.assert_array_equal(
            e.cameras["robot0_eye_in_hand"].frame(t), frames["upright"]["robot0_eye_in_hand"][t]
        )
        # frontview: the recording does not show this scene: re-rendered, the same as robosuite renders it
        np.testing.assert_array_equal(e.cameras["frontview"].frame(t), frames["upright"]["frontview"][t])
    assert "recorded obs/agentview_image" in e.cameras["agentview"].calibration["image"]
    assert "bottom-up, flipped" in e.cameras["robot0_eye_in_hand"].calibration["image"]
    assert "obs/frontview_image does not match a render of the model" in text
    assert cli("validate", "--store", out, "--decode-frames", "all").exit_code == 0


# --------------------------------------------------------------------------- several arms
@pytest.mark.parametrize(
    "robots,make,sites",
    [
        (["Panda", "Panda"], {}, ["gripper0_grip_site", "gripper1_grip_site"]),
        ("Baxter", {"env_configuration": "bimanual"}, ["gripper0_right_grip_site", "gripper0_left_grip_site"]),
    ],
)
def test_a_two_arm_file_records_the_first_arm(robots, make, sites, tmp_path):
    """TwoArmLift, named as an environment the installed robosuite does not have (so it cannot make it)."""
    import h5py

    path = collect(tmp_path, "TwoArmLift", robots, steps=8, config=make)
    with h5py.File(path, "r") as f:
        info = json.loads(f["data"].attrs["env_info"])
    info["env_name"] = "TwoArmLiftNext"
    renamed = edit(path, tmp_path / "next" / "demo.hdf5", attrs={"env_info": json.dumps(info)})
    res = convert(renamed, tmp_path / "s.zarr", cameras="agentview")
    e = only(tmp_path / "s.zarr")
    assert "cannot make 'TwoArmLiftNext'" in e.metadata["replay_reason"]
    assert [a["ee_frame"] for a in e.metadata["arms"]] == sites and e.metadata["ee_frame"] == sites[0]
    assert "2 arms in the model: the first" in " ".join(res.output.split())
    assert e.ee_pose_cmd is None  # one episode end-effector, actions of two arms: no commands
    with h5py.File(renamed, "r") as f:
        xml, states = f["data/demo_1"].attrs["model_file"], f["data/demo_1/states"][()]
    model, data = direct(xml)
    for t in range(len(states)):
        set_recorded(model, data, states[t])
        T = np.linalg.inv(body_pose(model, data, "robot0_base")) @ site_pose(model, data, sites[0])
        np.testing.assert_allclose(e.ee_pose[t], T, atol=1e-9)
    finger_joints = e.metadata["arms"][0]["gripper_joints"]
    other = e.metadata["arms"][1]["gripper_joints"]
    assert finger_joints and other and not set(finger_joints) & set(other)


# --------------------------------------------------------------------------- refused in one line
def test_files_neither_path_can_replay_are_refused_in_one_line(lift, tmp_path):
    path = lift[0]
    folder = tmp_path / "in"
    edit(
        path,
        folder / "a.hdf5",
        xml=lambda x: rename("gripper0_grip_site", "gripper0_tcp")(rename("cube_g0_vis", "c")(x)),
    )
    edit(path, folder / "b.hdf5", xml=lambda x: x.replace("<compiler ", '<compiler coordinate="global" ', 1),
         attrs={"repository_version": "0.4.0"})  # fmt: skip
    short = edit(path, folder / "c.hdf5", attrs={"repository_version": "0.4.0"})
    import h5py

    with h5py.File(short, "a") as f:
        s = f["data/demo_1/states"][()]
        del f["data/demo_1/states"]
        f["data/demo_1/states"] = s[:, :-1]
    res = cli("convert", "robosuite", "--input", folder, "--cameras", "agentview", "--size", SIZE, "--out",
              tmp_path / "s.zarr")  # fmt: skip
    text = " ".join(res.output.split())
    assert res.exit_code == 3 and "Traceback" not in res.output, text
    assert (
        "a/demo_1: model_file: a model that the installed robosuite 1.4.0 loads (file from robosuite 1.4.0) or that "
        "replays on its own: the installed robosuite 1.4.0 Lift cannot bind this model: it has no geom named "
        "'cube_g0_vis'"
    ) in text
    assert (
        "on its own: no robot grip site with its base body in the model (looked for robosuite 1.x: gripper0_grip_site;"
        in text
    )
    assert "robosuite 0.x: grip_site, l_g_grip_site" in text
    assert "b/demo_1: model_file:" in text and "on its own: MuJoCo 3.3.0 rejects the model XML" in text
    assert "c/demo_1: states: flattened MuJoCo states of length 1+nq+nv" in text
    assert "0 episodes written" in text
