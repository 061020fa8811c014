"""Write LIBERO demo HDF5 files in the exact released layout by running a real LIBERO environment.

The layout follows LIBERO's ``scripts/create_dataset.py``: ``data`` attrs
(``env_name``, JSON-string ``problem_info`` and ``env_args``, ``macros_image_convention``, ``bddl_file_name``,
``bddl_file_content``, ``num_demos``, ``total``) and per ``demo_<i>``: ``actions`` (T,7), ``states`` (T,1+nq+nv),
``robot_states`` (T,9) = gripper qpos, eef pos, eef quat xyzw, ``rewards``/``dones`` (uint8, 1 at the end),
``obs/{agentview_rgb, eye_in_hand_rgb}`` (raw renders, upside down), ``obs/{gripper_states, joint_states,
ee_states, ee_pos, ee_ori}``, attrs ``num_samples``, ``model_file``, ``init_state``. Two quirks are reproduced:
the first ``CAP`` raw steps are dropped, and ``states[k]`` is the state *before* ``actions[k]`` while
``obs/*[k]`` is recorded *after* it.

Used only by tests/test_libero.py (needs the ``libero`` extra).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

CAP = 5  # create_dataset.py's cap_index
SUITE, TASK_ID = (
    "libero_spatial",
    0,
)  # "pick up the black bowl between the plate and the ramekin and place it on the plate"
BOWL, PLATE = "akita_black_bowl_1", "plate_1"

OPEN, CLOSE = -1.0, 1.0


def still(g=OPEN):
    return [0, 0, 0, 0, 0, 0, g]


def move(dx=0.0, dy=0.0, dz=0.0, rz=0.0, g=OPEN):
    return [dx, dy, dz, 0, 0, rz, g]


# Stored actions (after the cap). No-ops under OpenVLA's rule are marked "noop".
SCRIPT = (
    [still()] * 3  # 0-2 noop (nothing kept yet, then same gripper)
    + [move(dz=0.4, rz=0.3)] * 5  # 3-7 up and yaw
    + [still()]  # 8 noop
    + [still(CLOSE)]  # 9 kept: the gripper command changes
    + [still(CLOSE)]  # 10 noop
    + [move(dy=0.3, dz=0.2, g=CLOSE)] * 5  # 11-15
    + [still(OPEN)]  # 16 kept: gripper opens
    + [[5e-5, 0, 0, 0, 0, 0, OPEN]]  # 17 noop: movement below 1e-4
    + [move(dz=0.3)] * 2  # 18-19
)
SCRIPT_NOOPS = [0, 1, 2, 8, 10, 17]


@dataclass
class Demo:
    """A raw demo to record: the state to start from and the raw actions (the first CAP are dropped)."""

    init_state: np.ndarray
    actions: np.ndarray


def task_paths():
    from e2data.converters.libero_setup import ensure_libero

    ensure_libero()
    from libero.libero import benchmark, get_libero_path

    suite = benchmark.get_benchmark_dict()[SUITE]()
    task = suite.get_task(TASK_ID)
    bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
    return task, bddl, suite.get_task_init_states(TASK_ID)


def make_env(bddl: str, size: int):
    from libero.libero.envs import OffScreenRenderEnv

    return OffScreenRenderEnv(
        bddl_file_name=bddl,
        camera_heights=size,
        camera_widths=size,
        camera_names=["robot0_eye_in_hand", "agentview"],
        ignore_done=True,
    )


def bowl_on_plate_state(env, init_state: np.ndarray) -> np.ndarray:
    """The task's initial state with the bowl put down on the plate (so that the goal holds once it settles)."""
    env.set_init_state(init_state)
    sim = env.env.sim
    plate = sim.data.body_xpos[env.env.obj_body_id[PLATE]].copy()
    adr = sim.model.jnt_qposadr[sim.model.joint_name2id(f"{BOWL}_joint0")]
    sim.data.qpos[adr : adr + 3] = plate + np.array([0.0, 0.0, 0.03])
    sim.data.qvel[:] = 0.0
    sim.forward()
    return sim.get_state().flatten()


def record_demo(env, demo: Demo, seed: int = 0) -> dict:
    """Run the raw actions like LIBERO's collection + create_dataset.py and return the stored arrays."""
    from robosuite.utils import transform_utils

    env.seed(seed)
    env.reset()
    env.set_init_state(demo.init_state)
    sim = env.env.sim
    rec = {
        k: []
        for k in (
            "states",
            "gripper_states",
            "joint_states",
            "ee_states",
            "robot_states",
            "agentview_rgb",
            "eye_in_hand_rgb",
            "site_pose",
        )
    }
    site = sim.model.site_name2id("gripper0_grip_site")
    for a in demo.actions:
        rec["states"].append(sim.get_state().flatten())  # before the action
        obs, _, _, _ = env.step(a)  # obs after it
        rec["gripper_states"].append(obs["robot0_gripper_qpos"])
        rec["joint_states"].append(obs["robot0_joint_pos"])
        rec["ee_states"].append(
            np.hstack([obs["robot0_eef_pos"], transform_utils.quat2axisangle(obs["robot0_eef_quat"])])
        )
        rec["robot_states"].append(env.env.get_robot_state_vector(obs))
        rec["agentview_rgb"].append(obs["agentview_image"])
        rec["eye_in_hand_rgb"].append(obs["robot0_eye_in_hand_image"])
        # not written to the file: ground truth for the tests (world frame, grip site, at the end of the step;
        # robosuite samples obs a couple of substeps earlier, so obs/ee_pos differs from it by < 1 mm)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = sim.data.site_xmat[site].reshape(3, 3), sim.data.site_xpos[site]
        rec["site_pose"].append(pose)
    out = {k: np.stack(v)[CAP:] for k, v in rec.items()}
    out["actions"] = np.asarray(demo.actions, dtype=np.float64)[CAP:]
    out["success"] = bool(env.check_success())
    out["model_file"] = sim.model.get_xml()
    return out


def write_demo_file(path, recorded: list[dict], env, bddl: str, size: int) -> None:
    """Write recorded demos (``record_demo`` outputs) as one LIBERO ``<TASK>_demo.hdf5``."""
    import h5py
    import robosuite.macros as macros
    from robosuite import load_controller_config

    problem_info = {
        "problem_name": env.problem_name,
        "domain_name": env.domain_name,
        "language_instruction": env.language_instruction,
    }
    env_kwargs = {
        "robots": ["Panda"],
        "controller_configs": load_controller_config(default_controller="OSC_POSE"),
        "bddl_file_name": bddl,
        "has_renderer": False,
        "has_offscreen_renderer": True,
        "ignore_done": True,
        "use_camera_obs": True,
        "camera_depths": False,
        "camera_names": ["robot0_eye_in_hand", "agentview"],
        "reward_shaping": True,
        "control_freq": 20,
        "camera_heights": size,
        "camera_widths": size,
        "camera_segmentations": None,
    }
    env_args = {
        "type": 1,
        "env_name": type(env.env).__name__,
        "problem_name": env.problem_name,
        "bddl_file": bddl,
        "env_kwargs": env_kwargs,
    }
    with h5py.File(path, "w") as f:
        grp = f.create_group("data")
        grp.attrs["env_name"] = type(env.env).__name__
        grp.attrs["problem_info"] = json.dumps(problem_info)
        grp.attrs["macros_image_convention"] = macros.IMAGE_CONVENTION
        grp.attrs["bddl_file_name"] = bddl
        with open(bddl) as fh:
            grp.attrs["bddl_file_content"] = fh.read()
        grp.attrs["env_args"] = json.dumps(env_args)
        total = 0
        for i, r in enumerate(recorded):
            g = grp.create_group(f"demo_{i}")
            o = g.create_group("obs")
            o.create_dataset("gripper_states", data=r["gripper_states"])
            o.create_dataset("joint_states", data=r["joint_states"])
            o.create_dataset("ee_states", data=r["ee_states"])
            o.create_dataset("ee_pos", data=r["ee_states"][:, :3])
            o.create_dataset("ee_ori", data=r["ee_states"][:, 3:])
            o.create_dataset("agentview_rgb", data=r["agentview_rgb"])
            o.create_dataset("eye_in_hand_rgb", data=r["eye_in_hand_rgb"])
            T = len(r["actions"])
            done = np.zeros(T, dtype=np.uint8)
            done[-1] = 1
            g.create_dataset("actions", data=r["actions"])
            g.create_dataset("states", data=r["states"])
            g.create_dataset("robot_states", data=r["robot_states"])
            g.create_dataset("rewards", data=done.copy())
            g.create_dataset("dones", data=done)
            g.attrs["num_samples"] = T
            g.attrs["model_file"] = r["model_file"]
            g.attrs["init_state"] = r["states"][0]
            total += T
        grp.attrs["num_demos"] = len(recorded)
        grp.attrs["total"] = total


def make_fixture(folder, size: int = 64) -> dict:
    """Write ``<folder>/<task>_demo.hdf5`` with demo_0 (bowl starts on the plate: succeeds), demo_1 (the task's
    own init state: fails) and demo_2 (demo_0 with its recorded object states shifted 20 cm from stored step 10:
    the replay drifts from it). Returns facts the tests check against."""
    from pathlib import Path

    task, bddl, inits = task_paths()
    env = make_env(bddl, size)
    try:
        raw = np.array([still()] * CAP + SCRIPT, dtype=np.float64)
        on_plate = bowl_on_plate_state(env, inits[0])
        rec_ok = record_demo(env, Demo(on_plate, raw))
        rec_fail = record_demo(env, Demo(inits[0], raw))
        rec_drift = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in rec_ok.items()}
        sim = env.env.sim
        adr = 1 + sim.model.jnt_qposadr[sim.model.joint_name2id(f"{BOWL}_joint0")]
        rec_drift["states"][10:, adr] += 0.2
        path = Path(folder) / f"{task.name}_demo.hdf5"
        write_demo_file(path, [rec_ok, rec_fail, rec_drift], env, bddl, size)
        base = sim.model.body_name2id("robot0_base")
        T_world_base = np.eye(4)
        T_world_base[:3, :3], T_world_base[:3, 3] = sim.data.body_xmat[base].reshape(3, 3), sim.data.body_xpos[base]
        return {
            "path": path,
            "task": task.name,
            "language": env.language_instruction,
            "size": size,
            "success": [rec_ok["success"], rec_fail["success"], rec_drift["success"]],
            "noops": list(SCRIPT_NOOPS),
            "stored_actions": len(SCRIPT),
            "bddl": bddl,
            "site_pose": [r["site_pose"] for r in (rec_ok, rec_fail, rec_drift)],
            "T_world_base": T_world_base,
            "init_time": [float(on_plate[0]), float(inits[0][0]), float(on_plate[0])],
        }
    finally:
        env.close()
