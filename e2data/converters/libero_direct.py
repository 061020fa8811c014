"""LIBERO direct mode: a demo from the file's own ``obs/*`` arrays, without the simulator.

``obs/*[k]`` is recorded *after* ``actions[k]``, so the observation before action j is ``obs[j-1]`` (action 0 has
none); the final observation holds. No camera poses exist in the file: cameras are ``calibrated=False`` with
an identity placeholder pose; K comes from the model file's fovy (nominal). ``robot_states[:, 5:9]`` /
``robot0_eef_quat`` (xyzw) is the *hand body's* orientation, 90 degrees about z from the grip site: the
fixed hand -> site rotation read from the demo's MJCF ``model_file`` turns it into the grip site's.
Frames are stored bottom row first unless ``macros_image_convention`` says "opencv": they are flipped
vertically here. Imports neither robosuite nor MuJoCo.
"""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .. import geometry
from ..episode import Camera, Episode
from ..errors import EpisodeError
from ..sim.robosuite import BASE_BODY, GRIP_SITE, HAND_BODY, PANDA_FINGER_JOINTS, WRIST_CAMERAS
from ..sim.robosuite_control import (
    PANDA_FINGER_RANGES,
    OscMap,
    finger_openness,
    gripper_cmd_openness,
    panda_finger_ends,
)
from .base import as_text
from .libero_files import FileInfo
from .robosuite_hdf5 import read_dataset

OBS_KEYS = {"agentview": "agentview_rgb", "robot0_eye_in_hand": "eye_in_hand_rgb"}
# Fallbacks when a file has no model XML (robosuite 1.4 Panda).
DEFAULT_HAND_TO_SITE = Rotation.from_euler("z", -90, degrees=True).as_matrix()
DEFAULT_FOVY = {"agentview": 45.0, "robot0_eye_in_hand": 75.0}


def _element_pose(e: ElementTree.Element) -> np.ndarray:
    for bad in ("euler", "axisangle", "xyaxes", "zaxis"):
        if bad in e.attrib:
            raise ValueError(f"unsupported orientation attribute {bad!r} on {e.get('name')!r}")
    pos = np.array([float(x) for x in e.get("pos", "0 0 0").split()])
    quat = np.array([float(x) for x in e.get("quat", "1 0 0 0").split()])
    return geometry.pose_from_pos_quat_wxyz(pos, quat)


@dataclass
class ModelFacts:
    """The fixed relations direct mode needs from a demo's MJCF ``model_file``: the base pose in the world,
    the hand -> grip site rotation, the finger ranges and the camera fovys. Missing pieces keep their defaults."""

    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    base_known: bool = False
    R_hand_site: np.ndarray = field(default_factory=lambda: DEFAULT_HAND_TO_SITE.copy())
    finger_ranges: tuple = PANDA_FINGER_RANGES
    fovy: dict = field(default_factory=lambda: dict(DEFAULT_FOVY))

    @classmethod
    def parse(cls, xml: str | None) -> ModelFacts:
        facts = cls()
        if not xml:
            return facts
        try:
            root = ElementTree.fromstring(xml)
        except ElementTree.ParseError:
            return facts
        world = root.find("worldbody")
        if world is None:
            return facts
        parent = {c: p for p in world.iter() for c in p}

        def chain(e, stop=None):
            T = np.eye(4)
            while e is not None and e is not world and e is not stop:
                T = _element_pose(e) @ T
                e = parent.get(e)
            return T

        by_name = {e.get("name"): e for e in world.iter() if e.get("name")}
        try:
            if BASE_BODY in by_name:
                facts.T_world_base, facts.base_known = chain(by_name[BASE_BODY]), True
            if HAND_BODY in by_name and GRIP_SITE in by_name:
                facts.R_hand_site = chain(by_name[GRIP_SITE], stop=by_name[HAND_BODY])[:3, :3]
        except ValueError:
            pass
        ranges = []
        for j in PANDA_FINGER_JOINTS:
            e = by_name.get(j)
            if e is None or "range" not in e.attrib:
                break
            ranges.append(tuple(float(x) for x in e.get("range").split()))
        if len(ranges) == 2:
            facts.finger_ranges = tuple(ranges)
        for cam in world.iter("camera"):
            if cam.get("name") in facts.fovy and cam.get("fovy"):
                facts.fovy[cam.get("name")] = float(cam.get("fovy"))
        return facts


def direct_episode(key: str, info: FileInfo, demo: str, cameras, keep_noops: bool, is_noop, stats: dict) -> Episode:
    """One demo of a LIBERO file as an Episode from its recorded arrays (see the module docstring)."""
    import h5py

    eid = f"libero:{key}"
    with h5py.File(info.path, "r") as f:
        g = f["data"][demo]
        actions = read_dataset(g, "actions", eid, 2, 7, layout="LIBERO")
        n_actions = len(actions)
        if "obs" not in g:
            raise EpisodeError(eid, "obs", "an 'obs' group (LIBERO layout)")
        ob = g["obs"]
        images = {}
        for c in cameras:
            name = OBS_KEYS[c]
            im = read_dataset(ob, name, eid, 4, 3, dtype=None, layout="LIBERO")
            if im.dtype != np.uint8 or len(im) != n_actions:
                raise EpisodeError(eid, f"obs/{name}", f"uint8 ({n_actions},H,W,3) frames, got {im.dtype} {im.shape}")
            images[c] = im
        ee_pos = read_dataset(ob, "ee_pos", eid, 2, 3, layout="LIBERO")
        if "robot_states" in g:
            quat = read_dataset(g, "robot_states", eid, 2, 9, layout="LIBERO")[:, 5:9]  # hand body, xyzw
            R_hand = Rotation.from_quat(quat).as_matrix()
        else:
            R_hand = Rotation.from_rotvec(read_dataset(ob, "ee_ori", eid, 2, 3, layout="LIBERO")).as_matrix()
        fingers = read_dataset(ob, "gripper_states", eid, 2, 2, layout="LIBERO")
        joints = read_dataset(ob, "joint_states", eid, 2, 7, layout="LIBERO")
        model_xml = as_text(g.attrs.get("model_file"))
    for name, arr in (("obs/ee_pos", ee_pos), ("obs/gripper_states", fingers), ("obs/joint_states", joints)):
        if len(arr) != n_actions:
            raise EpisodeError(eid, name, f"{n_actions} rows (one per action), got {len(arr)}")
    facts = ModelFacts.parse(model_xml)
    osc = OscMap.from_config(info.env_kwargs.get("controller_configs") or {})
    # obs[k] follows actions[k]: the observation before action j (j >= 1) is obs[j-1]
    prev, steps, commands, noops = None, [], [], 0
    for j in range(1, n_actions):
        a = actions[j]
        if not keep_noops and is_noop(a, prev):
            noops += 1
            continue
        prev = a
        steps.append(j - 1)
        commands.append(a)
    steps.append(n_actions - 1)  # the final observation, holding
    idx = np.array(steps)
    T_base_world = geometry.inv(facts.T_world_base)
    ee_world = geometry.make_pose(R_hand[idx] @ facts.R_hand_site, ee_pos[idx])
    ee_cmd = [osc.commanded_pose(ee_world[t], commands[t]) for t in range(len(commands))] + [ee_world[-1]]
    grip_cmd = [gripper_cmd_openness(a) for a in commands]
    grip_cmd.append(grip_cmd[-1] if grip_cmd else gripper_cmd_openness(actions[-1]))
    flip = info.image_convention.lower() != "opencv"
    episode_cameras = {}
    for c, im in images.items():
        H, W = im.shape[1:3]
        frames = im[idx][:, ::-1] if flip else im[idx]
        fovy = facts.fovy.get(c, DEFAULT_FOVY[c])
        episode_cameras[c] = Camera(
            K=geometry.K_from_fovy(fovy, W, H),
            T_base_cam=np.eye(4),
            rgb=np.ascontiguousarray(frames),
            wrist=c in WRIST_CAMERAS,
            calibrated=False,
            calibration={
                "K": f"nominal: model fovy {fovy:g} deg at {W}x{H}",
                "pose": "unknown (direct HDF5 mode, no simulator): identity placeholder",
                "image": "file frames flipped vertically" if flip else "file frames as stored",
            },
        )
    dt = 1.0 / info.control_freq
    stats["noops_removed"] += noops
    stats["actions"] += n_actions
    open_q, closed_q = panda_finger_ends(facts.finger_ranges)
    return Episode(
        source="libero",
        source_id=key,
        ee_pose=T_base_world @ ee_world,
        gripper=finger_openness(fingers[idx], open_q, closed_q),
        gripper_cmd=np.array(grip_cmd),
        ee_pose_cmd=T_base_world @ np.stack(ee_cmd),
        timestamps=np.arange(len(idx)) * dt,
        cameras=episode_cameras,
        language=[info.language],
        task=info.task,
        robot="panda",
        success=None,
        joints=joints[idx],
        metadata={
            "mode": "direct",
            "file": info.path.name,
            "demo": demo,
            "actions": n_actions,
            "noops_removed": noops,
            "obs_indices": steps,
            "fps": info.control_freq,
            "base_frame": BASE_BODY if facts.base_known else "world (no robot0_base in the model file)",
            "ee_frame": GRIP_SITE + " (hand quaternion corrected by the model's hand->site rotation)",
            "osc": osc.as_dict(),
            "problem_info": info.problem_info,
            "success_source": "not checked (direct mode: no replay)",
            "last_step": "final recorded observation; its command holds the measured pose",
        },
    )
