"""robosuite source, replay from the file's own model: the converter's path for demos that the installed
robosuite task environment cannot take (its Python model cannot bind the file's model by element name, the
environment or robot does not exist in the installed version, or the file is from robosuite 0.x).

The simulator part is ``e2data.sim.mujoco_replay`` (conventions of ``e2data.sim.robosuite``); this module reads
the demo and builds the Episode, in the same frames and with the same fields as the environment path
(``converters/robosuite.py``), except:

* success: the file's own record, else None. A demo's ``rewards`` (robomimic) under sparse rewards
  (``env_kwargs.reward_shaping`` false) are the task's success reward, positive exactly at success, and
  ``rewards[-1]`` is that of the state after the last action. ``dones`` are not used: what they mark depends on
  robomimic's ``done_mode`` (success, or the end of every trajectory).
* commands: the OSC_POSE goal of ``actions[j]`` from the measured pose (``robosuite_control.OscMap``) where the
  file's ``env_kwargs.controller_configs`` is an OSC_POSE delta controller of a single arm and the actions have
  its 7 numbers; else none (robosuite 0.x files record joint velocities, not OSC actions).
* fidelity: no controller steps the actions, so ``max_qpos_error`` is the kinematic one of
  ``mujoco_replay.kinematic_error``: how far each recorded qpos is from the one before it advanced by the
  recorded velocities over one control period.
* robomimic ``obs/<camera>_image`` frames at the requested size are stored as recorded (row 0 = top, as
  robomimic writes them) once one of them matches a render of the model at the same state
  (``RECORDED_FRAME_TOL``); a bottom-up recording is flipped, one that matches neither is re-rendered with a
  warning.
* multi-arm models: the first robot's first (right) arm is the episode's end-effector and gripper; every arm's
  frames and joints are named in ``metadata["arms"]``.
* robot masks (``robot_mask``): rendered from the model at every recorded state by the replay core
  (``mujoco_replay.mask_bodies``), also for a camera whose frames are the file's (they match a render of the
  same state); a model whose robot bodies are not named robot/mount/gripper{i}_* (robosuite 0.x) is an
  EpisodeError on field ``robot_mask``.

Timestamps: step * control period, the period ``1 / control_freq`` of the file's ``env_kwargs`` (robosuite's
default 20 Hz for 1.x files without one); for 0.x files, which have no ``env_kwargs``, the median step of the
recorded simulator time ``states[:, 0]``.
"""

from __future__ import annotations

import numpy as np

from .. import geometry
from ..episode import Episode
from ..errors import E2DataError, EpisodeError
from ..sim.robosuite_control import OscMap, gripper_cmd_openness
from .base import Item
from .robosuite_files import DemoFile, model_xml
from .robosuite_hdf5 import read_dataset

# Mean |difference| (grey levels of 255) between a recorded frame and a render of the same state by another
# OpenGL implementation: anti-aliased edges and shading move a few levels on average; another step, camera or
# a flipped image moves tens.
RECORDED_FRAME_TOL = 12.0
ROBOTS_0X = ("Sawyer", "Baxter", "Panda")


def replay_model(item: Item, demo_file: DemoFile, demo: str, options: dict, env_reason: str) -> Episode:
    """Replay ``demo`` of ``demo_file`` from its own model. ``env_reason``: why the environment path did not
    (one line, kept in the metadata and in any error)."""
    import h5py

    from ..sim.mujoco_replay import find_arms, kinematic_error, load_sim
    from ..sim.robosuite_env import installed_version, instruction

    eid = f"robosuite:{item.key}"

    def refuse(why: str):
        return EpisodeError(
            eid,
            "model_file",
            f"a model that the installed robosuite {installed_version()} loads (file from "
            f"{demo_file.describe_version()}) or that replays on its own: {env_reason}; on its own: {why}",
        )

    o = options
    with h5py.File(demo_file.path, "r") as f:
        g = f["data"][demo]
        states = read_dataset(g, "states", eid, 2)
        actions = read_dataset(g, "actions", eid, 2) if "actions" in g else None
        rewards = read_dataset(g, "rewards", eid, 1) if "rewards" in g else None
        xml, xml_source = model_xml(demo_file, g, eid)
        recorded = _recorded_frames(g, o["cameras"], o["size"], len(states))
    if actions is not None and len(actions) != len(states):
        raise EpisodeError(eid, "states", f"one state per action ({len(actions)}), got {len(states)}")
    try:
        sim, moved = load_sim(xml)
        naming, arms = find_arms(sim.model._model)
    except E2DataError as exc:
        raise refuse(str(exc)) from None
    dt = _period(demo_file, states, eid)
    try:
        rec, cameras, T_base_world, warnings = _record(sim, naming, arms, states, recorded, o, eid)
        err_q, err_step = kinematic_error(sim, states, dt)
    finally:
        sim.free()  # its render context goes now, while the GL display is alive
    arm, T = arms[0], len(states)
    osc, controller = _osc(demo_file, actions, len(arms))
    ee_cmd = grip_cmd = None
    if osc is not None:
        ee_cmd = T_base_world @ np.stack([osc.commanded_pose(p, a) for p, a in zip(rec.ee_world, actions)])
        grip_cmd = np.array([gripper_cmd_openness(a) for a in actions])
    shaped = bool(demo_file.env_kwargs.get("reward_shaping"))
    success = None if rewards is None or shaped else bool(rewards[-1] > 0)
    robot, task = _robot_and_task(demo_file)
    ep = Episode(
        source="robosuite",
        source_id=item.key,
        ee_pose=T_base_world @ np.stack(rec.ee_world),
        gripper=np.array(rec.gripper),
        gripper_cmd=grip_cmd,
        ee_pose_cmd=ee_cmd,
        timestamps=np.arange(T) * dt,
        cameras=cameras,
        language=[o["instruction"] or demo_file.language or instruction(task)],
        task=task,
        robot=robot,
        success=success,
        joints=np.stack(rec.joints),
        metadata={
            "mode": "replay",
            "replay": "model",
            "replay_reason": env_reason,
            "file": demo_file.path.name,
            "demo": demo,
            "layout": demo_file.layout,
            "file_env": demo_file.env_name,
            "file_robosuite_version": demo_file.version,
            "robosuite_version": installed_version(),
            "model_file": xml_source,
            "assets_moved": moved,
            "naming": naming,
            "max_qpos_error": err_q,
            "max_qpos_error_step": err_step,
            "state_error": "kinematic: states[j+1] qpos vs states[j] qpos advanced by the mean recorded qvel "
            "over one control period (no controller steps the actions)",
            "fps": 1.0 / dt,
            "base_frame": arm.base,
            "T_world_base": geometry.inv(T_base_world).tolist(),
            "ee_frame": arm.site,
            "arms": [a.describe() for a in arms],
            "controller": controller,
            "osc": None if osc is None else osc.as_dict(),
            "gripper_joints": list(arm.fingers.names),
            "gripper_ends": {"open": arm.fingers.open_q.tolist(), "closed": arm.fingers.closed_q.tolist()},
            "success_source": "rewards[-1] > 0 (sparse task reward)" if success is not None else None,
        },
    )
    if len(arms) > 1:
        ep.add_warning(
            f"{len(arms)} arms in the model: the first ({arm.site}) is the end-effector and gripper, "
            "all are named in metadata arms"
        )
    for w in warnings:
        ep.add_warning(w)
    return ep


def _record(sim, naming: str, arms, states: np.ndarray, recorded: dict, o: dict, eid: str):
    """Set and read every recorded state: (recording, store cameras in the base frame, T_base_world, warnings);
    with ``o["robot_mask"]`` the cameras hold their robot masks."""
    from ..sim.mujoco_replay import ModelRecorder, mask_bodies, wrist_cameras
    from ..sim.robosuite import camera_names, set_state

    nq, nv = sim.model.nq, sim.model.nv
    if states.shape[1] != 1 + nq + nv:
        raise EpisodeError(
            eid,
            "states",
            f"flattened MuJoCo states of length 1+nq+nv = {1 + nq + nv} for this model, got {states.shape[1]}",
        )
    missing = [c for c in o["cameras"] if c not in camera_names(sim)]
    if missing:
        raise E2DataError(f"--cameras {missing[0]!r}: unknown camera; this scene has {', '.join(camera_names(sim))}")
    try:
        bodies = mask_bodies(naming, arms) if o.get("robot_mask") else None
        recorder = ModelRecorder(sim, o["cameras"], o["size"], arms[0], bodies=bodies)
    except E2DataError as exc:  # a model whose robot cannot be masked: this demo's problem
        raise EpisodeError(eid, "robot_mask", f"a model with robot bodies to mask (--robot-mask): {exc}") from None
    set_state(sim, states[0])
    recorder.sync()
    T_base_world = geometry.inv(recorder.T_world_base())
    frames, warnings = _check_recorded(recorder, states, recorded)
    recorder.recorded = frames
    for j in range(len(states)):
        set_state(sim, states[j])
        recorder.step = j
        recorder.record()
    cameras = recorder.episode_cameras(T_base_world, wrist=wrist_cameras(sim.model._model, arms))
    for c, how in frames.items():
        cameras[c].calibration["image"] = how.note
    return recorder.recording, cameras, T_base_world, warnings


class _Frames:
    """Frames of one camera taken from the file: ``frames`` (T,H,W,3) row 0 = top and a provenance note."""

    def __init__(self, frames: np.ndarray, note: str):
        self.frames, self.note = frames, note

    def __getitem__(self, j):
        return self.frames[j]


def _recorded_frames(group, cameras, size: int, T: int) -> dict[str, np.ndarray]:
    """robomimic ``obs/<camera>_image`` arrays of shape (T, size, size, 3) uint8, for the requested cameras."""
    obs = group.get("obs")
    out = {}
    for c in cameras if obs is not None else ():
        d = obs.get(f"{c}_image")
        if d is not None and d.shape == (T, size, size, 3) and d.dtype == np.uint8:
            out[c] = np.asarray(d[()])
    return out


def _check_recorded(recorder, states, recorded: dict) -> tuple[dict, list[str]]:
    """Recorded frames that match a render of the middle step (flipped where the recording is bottom-up)."""
    from ..sim.robosuite import set_state

    if not recorded:
        return {}, []
    k = len(states) // 2
    set_state(recorder.sim, states[k])
    recorder.sync()
    keep, warnings = {}, []
    for c, frames in recorded.items():
        fresh = recorder.rendered(c).astype(np.int16)
        up = float(np.abs(frames[k].astype(np.int16) - fresh).mean())
        down = float(np.abs(frames[k][::-1].astype(np.int16) - fresh).mean())
        where = f"obs/{c}_image"
        if up <= RECORDED_FRAME_TOL and up <= down:
            keep[c] = _Frames(frames, f"recorded {where} (matches a render of step {k}: mean |diff| {up:.2g})")
        elif down <= RECORDED_FRAME_TOL:
            keep[c] = _Frames(
                np.ascontiguousarray(frames[:, ::-1]),
                f"recorded {where} bottom-up, flipped (matches a render of step {k}: mean |diff| {down:.2g})",
            )
        else:
            warnings.append(
                f"{where} does not match a render of the model at step {k} (mean |diff| {min(up, down):.3g} > "
                f"{RECORDED_FRAME_TOL:g}): re-rendered"
            )
    return keep, warnings


def _osc(demo_file: DemoFile, actions, n_arms: int) -> tuple[OscMap | None, str | None]:
    """The OSC_POSE delta map of the file's controller config, where it applies (see the module docstring)."""
    from ..sim.robosuite_env import arm_controller_config

    config = demo_file.env_kwargs.get("controller_configs")
    if not isinstance(config, dict) or not config:
        return None, None
    config = arm_controller_config(config)
    kind = config.get("type")
    if kind != "OSC_POSE" or config.get("control_delta") is False or n_arms != 1:
        return None, kind
    if actions is None or actions.shape[1] != 7:
        return None, kind
    return OscMap.from_config(config), kind


def _period(demo_file: DemoFile, states: np.ndarray, eid: str) -> float:
    steps = np.diff(states[:, 0])
    if demo_file.env_kwargs or len(steps) == 0:
        return 1.0 / demo_file.control_freq
    dt = float(np.median(steps))
    if not dt > 0:
        raise EpisodeError(eid, "states", "increasing simulator times in states[:, 0] (the control period)")
    return dt


def _robot_and_task(demo_file: DemoFile) -> tuple[str, str]:
    """Robot (lower case) and task: from ``env_kwargs.robots`` and the environment name; a robosuite 0.x name
    (``SawyerLift``) gives both."""
    robots = demo_file.env_kwargs.get("robots")
    robot = robots[0] if isinstance(robots, (list, tuple)) and robots else robots
    name = demo_file.env_name
    prefix = next((r for r in ROBOTS_0X if name.startswith(r) and len(name) > len(r)), None)
    if prefix and not robot:
        return prefix.lower(), name[len(prefix) :]
    return str(robot or "").lower(), name
