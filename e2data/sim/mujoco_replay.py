"""Replay a robosuite demo's recorded states in the demo's own model, without the task environment.

For files the installed robosuite task cannot take (element names changed between versions, robosuite 0.x
environments that no longer exist): the scene XML the file carries is compiled by MuJoCo (asset paths
resolved by ``robosuite_env.resolve_assets``), each recorded state is set and forwarded
(``robosuite.set_state``), and the instant is read by the replay core's ``SceneRecorder`` (the robot found in
the model by name instead of through the environment's Python objects). The simulator is robosuite's
``MjSim`` binding and its offscreen render context with the environment's render options (collision geoms,
group 0, hidden; visual geoms, group 1, shown; sites hidden; the shadow map the model asks for), so frames, K, camera
poses, the end-effector and the gripper follow the conventions of ``e2data.sim.robosuite`` and equal the
environment path's on a model both can load. Robot masks (``ModelRecorder(bodies=mask_bodies(...))``) are the
replay core's too: the same segmentation pass in that render context.

What is found by name (robosuite's naming of each version, robot i = 0, 1, ...):

* robosuite 1.0-1.4 single-arm robots: base body ``robot<i>_base``, grip site ``gripper<i>_grip_site``;
  bimanual robots (1.4) and every robot of 1.5: ``gripper<i>_right_grip_site``, ``gripper<i>_left_grip_site``.
* robosuite 0.x: base body ``base``, grip sites ``grip_site`` (the right or only arm) and ``l_g_grip_site``
  (Baxter's left arm).

Per arm: its joints are the hinge and slide joints on the kinematic chain from the world to the grip site
(base to tip; robosuite's base body is a fixed body of the robot, not always on that chain); its fingers are
the actuated joints in the subtree of the last arm joint's body that are not on that chain. Finger ends come
from the joint ranges in the model: the end that puts the geoms a finger joint moves further from the grip
site is "open", the other "closed" (openness 0 closed, 1 open, as ``robosuite_control.finger_openness``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import E2DataError
from .masks import RobotBodies, robosuite_bodies
from .robosuite import FingerJoints, SceneRecorder, robot_lookup

# (robosuite versions, base body of robot i, its grip sites first arm first), in the order they are tried
NAMINGS = (
    ("robosuite 1.x", "robot{i}_base", ("gripper{i}_grip_site",)),
    ("robosuite 1.4 bimanual / 1.5", "robot{i}_base", ("gripper{i}_right_grip_site", "gripper{i}_left_grip_site")),
    ("robosuite 0.x", "base", ("grip_site", "l_g_grip_site")),
)
MAX_ROBOTS = 8


@dataclass(frozen=True)
class Arm:
    """One arm found in a model: its grip site and base body, its joints base to tip and its fingers."""

    site: str
    base: str
    joints: tuple[str, ...]
    fingers: FingerJoints

    def describe(self) -> dict:
        return {
            "ee_frame": self.site,
            "base_frame": self.base,
            "joints": list(self.joints),
            "gripper_joints": list(self.fingers.names),
        }


def _name(model, kind: str, i: int) -> str:
    import mujoco

    return mujoco.mj_id2name(model, getattr(mujoco.mjtObj, f"mjOBJ_{kind}"), i) or ""


def _id(model, kind: str, name: str) -> int:
    import mujoco

    return mujoco.mj_name2id(model, getattr(mujoco.mjtObj, f"mjOBJ_{kind}"), name)


def looked_for() -> str:
    """The grip-site names of every naming, for one-line errors."""
    return "; ".join(f"{label}: {', '.join(s.format(i=0) for s in sites)}" for label, _, sites in NAMINGS)


def find_arms(model) -> tuple[str, list[Arm]]:
    """The naming the model follows and its arms, the first robot's first (right) arm first. ``model`` is a
    ``mujoco.MjModel``. E2DataError (one line) naming what was looked for when no naming matches."""
    for label, base_pattern, site_patterns in NAMINGS:
        arms = []
        for i in range(MAX_ROBOTS if "{i}" in base_pattern else 1):
            base = base_pattern.format(i=i)
            sites = [s.format(i=i) for s in site_patterns if _id(model, "SITE", s.format(i=i)) >= 0]
            if _id(model, "BODY", base) < 0 or not sites:
                break
            arms.extend(_arm(model, base, site) for site in sites)
        if arms:
            return label, arms
    sites = [_name(model, "SITE", i) for i in range(model.nsite)]
    raise E2DataError(
        f"no robot grip site with its base body in the model (looked for {looked_for()}; base bodies robot0_base "
        f"or base); its sites are {', '.join(s for s in sites if s)[:300] or 'none'}"
    )


def _chain(model, body: int) -> list[int]:
    """Bodies from the world's child down to ``body``."""
    out = []
    while body > 0:
        out.append(body)
        body = int(model.body_parentid[body])
    return out[::-1]


def _arm(model, base: str, site: str) -> Arm:
    import mujoco

    site_id = _id(model, "SITE", site)
    chain = _chain(model, int(model.site_bodyid[site_id]))
    moving = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
    joints = [j for b in chain for j in range(model.njnt) if model.jnt_bodyid[j] == b and model.jnt_type[j] in moving]
    if not joints:
        raise E2DataError(f"no arm joints between the robot base {base!r} and the grip site {site!r}")
    wrist = int(model.jnt_bodyid[joints[-1]])
    actuated = {
        int(model.actuator_trnid[a, 0])
        for a in range(model.nu)
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
    }
    fingers = [
        j
        for j in sorted(actuated)
        if j not in joints and model.jnt_type[j] in moving and wrist in _chain(model, int(model.jnt_bodyid[j]))
    ]
    if not fingers:
        raise E2DataError(f"no actuated finger joints below the wrist of the arm with grip site {site!r}")
    return Arm(site, base, tuple(_name(model, "JOINT", j) for j in joints), _finger_ends(model, fingers, site_id))


def wrist_cameras(model, arms: list[Arm]) -> set[str]:
    """Cameras on a body that an arm joint moves (wrist cameras: their pose changes with the arm)."""
    moved = {int(model.jnt_bodyid[_id(model, "JOINT", j)]) for a in arms for j in a.joints}
    return {
        _name(model, "CAMERA", c) for c in range(model.ncam) if moved & set(_chain(model, int(model.cam_bodyid[c])))
    }


def _finger_ends(model, fingers: list[int], site_id: int) -> FingerJoints:
    """Open and closed ends of each finger joint from its range: the open end puts the geoms the joint moves
    further from the grip site (the other joints at their reference positions)."""
    import mujoco

    data = mujoco.MjData(model)
    open_q, closed_q = [], []
    for j in fingers:
        if not model.jnt_limited[j]:
            raise E2DataError(f"finger joint {_name(model, 'JOINT', j)!r} has no range in the model")
        lo, hi = (float(x) for x in model.jnt_range[j])
        moved = [g for g in range(model.ngeom) if int(model.jnt_bodyid[j]) in _chain(model, int(model.geom_bodyid[g]))]
        spread = []
        for q in (lo, hi):
            data.qpos[:] = model.qpos0
            data.qpos[model.jnt_qposadr[j]] = q
            mujoco.mj_kinematics(model, data)
            spread.append(np.linalg.norm(data.geom_xpos[moved] - data.site_xpos[site_id], axis=1).mean())
        open_q.append(hi if spread[1] > spread[0] else lo)
        closed_q.append(lo if spread[1] > spread[0] else hi)
    return FingerJoints(tuple(_name(model, "JOINT", j) for j in fingers), np.array(open_q), np.array(closed_q))


def load_sim(xml: str):
    """robosuite's ``MjSim`` of a demo's model XML with its asset paths resolved; returns (sim, moved-asset
    notes). E2DataError (one line) when the XML is not well-formed or MuJoCo rejects it."""
    import xml.etree.ElementTree as ElementTree

    import mujoco
    from robosuite.utils.binding_utils import MjSim

    from .robosuite_env import resolve_assets

    try:
        xml, moved = resolve_assets(xml)
    except ElementTree.ParseError as exc:
        raise E2DataError(f"the model XML is not well-formed XML ({exc})") from None
    try:
        sim = MjSim.from_xml_string(xml)
    except ValueError as exc:
        text = " ".join(str(exc).split())
        raise E2DataError(f"MuJoCo {mujoco.__version__} rejects the model XML: {text[:300]}") from None
    return sim, moved


def mask_bodies(naming: str, arms: list[Arm]) -> RobotBodies:
    """The robot bodies of a model of ``naming`` (``find_arms``) for its robot masks: robosuite 1.x names robot
    i's bodies ``robot{i}_*``, ``mount{i}_*`` and ``gripper{i}_*`` (``masks.robosuite_bodies``, one per base
    body of ``arms``). E2DataError (one line) for robosuite 0.x models, whose arm and gripper bodies share no
    prefix (``base``, ``right_l0`` ..., ``right_hand``, ``r_gripper_l_finger``)."""
    base_pattern = {label: base for label, base, _ in NAMINGS}.get(naming, "")
    if "{i}" not in base_pattern:
        raise E2DataError(
            f"robot masks of a {naming} model: its robot bodies are not named by robot, mount and gripper "
            "prefixes (robosuite 1.x: robot0_*, mount0_*, gripper0_*), so no pixel could be labelled"
        )
    return robosuite_bodies(len({a.base for a in arms}))


class ModelRecorder(SceneRecorder):
    """The replay core's recorder on a bare ``MjSim``: ``arm`` gives the grip site, base body, arm joints and
    fingers that a robosuite environment would. ``recorded`` frames (camera -> (T,H,W,3) uint8, row 0 = top)
    are returned as they are at step ``step`` instead of being rendered. ``bodies`` (``mask_bodies``; None =
    no masks) renders each camera's robot mask with its frame, through the same render context, also for a
    camera whose frames are recorded (they match a render of the same state: ``robosuite_model``); the lookup
    is built here, so a model without robot bodies is an E2DataError before any step."""

    def __init__(
        self, sim, cameras, size: int, arm: Arm, recorded: dict | None = None, bodies: RobotBodies | None = None
    ):
        from robosuite.utils.binding_utils import MjRenderContextOffscreen

        self.env, self.sim = None, sim
        model = sim.model._model
        self.cameras, self.size = list(cameras), int(size)
        self.site, self.base = _id(model, "SITE", arm.site), _id(model, "BODY", arm.base)
        self.cam_ids = {c: _id(model, "CAMERA", c) for c in self.cameras}
        self.fingers = arm.fingers
        self.finger_adr = [int(model.jnt_qposadr[_id(model, "JOINT", j)]) for j in arm.fingers.names]
        self.arm = [int(model.jnt_qposadr[_id(model, "JOINT", j)]) for j in arm.joints]
        self.recorded, self.step = dict(recorded or {}), 0
        self.robot_mask, self.bodies = bodies is not None, bodies
        self.lookup = None if bodies is None else robot_lookup(sim.model, bodies)
        if sim._render_context_offscreen is None:  # robosuite's env: render_gpu_device_id -1, visual geoms only
            context = MjRenderContextOffscreen(sim, device_id=-1)
            context.vopt.geomgroup[0], context.vopt.geomgroup[1] = 0, 1
        hide_sites(sim.model._model)
        self.restart()

    def render(self, cam: str) -> np.ndarray:
        if cam in self.recorded:
            return self.recorded[cam][self.step]
        return super().render(cam)

    def rendered(self, cam: str) -> np.ndarray:
        """A fresh render of ``cam`` at the current state (also for a camera with recorded frames)."""
        return super().render(cam)


def hide_sites(model) -> None:
    """Make every site transparent, as a robosuite environment's reset does with the sites of its robots,
    grippers and objects (``visualize`` with every setting off negates their alpha; arena sites are transparent
    in the models themselves)."""
    model.site_rgba[:, 3] = -np.abs(model.site_rgba[:, 3])


def kinematic_error(sim, states: np.ndarray, dt: float) -> tuple[float, int | None]:
    """How well consecutive recorded states fit this model at period ``dt`` (s) without a controller: the max
    over j of |qpos[j+1] - qpos[j] advanced by (qvel[j] + qvel[j+1]) / 2 for dt| (``mj_integratePos``,
    quaternions included; metres or radians) and the step j where it is largest (None for one state)."""
    import mujoco

    model = sim.model._model
    nq, nv = model.nq, model.nv
    err, at = 0.0, None
    q = np.empty(nq)
    for j in range(len(states) - 1):
        q[:] = states[j, 1 : 1 + nq]
        v = (states[j, 1 + nq : 1 + nq + nv] + states[j + 1, 1 + nq : 1 + nq + nv]) / 2.0
        mujoco.mj_integratePos(model, q, v, dt)
        e = float(np.abs(q - states[j + 1, 1 : 1 + nq]).max(initial=0.0))
        if at is None or e > err:
            err, at = e, j
    return err, at
