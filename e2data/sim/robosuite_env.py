"""robosuite environments for replay, generation and evaluation: make one, load a demo's own model into it,
randomise its third-person camera.

Facts from robosuite 1.4's source (``environments/base.py``, ``robots/manipulator.py``, ``models/grippers``):

* ``env.reset_from_xml_string(xml)`` rebuilds the simulation from a model XML and binds the environment's
  Python model (robots, objects) to it by element name; ``edit_model_xml`` first rewrites every mesh and
  texture path to the installed robosuite's asset folder (the part after the last ``robosuite/``). With
  ``hard_reset=False`` later ``reset()`` calls keep that model (object placements are re-sampled as joint
  positions), so a loaded or edited model stays loaded.
* The gripper: ``grip_action`` maps the gripper's ``format_action`` output u in [-1, 1] to actuator controls
  ``mid + half_range * u``; every robosuite gripper drives position actuators, so the controls robosuite
  converges to under a held -1 (open) and +1 (close) are the joint positions of "open" and "closed".
  Those ends define the measured openness (``FingerJoints.of_robot``).
* robosuite 1.4's Sawyer (``models/assets/robots/sawyer/robot.xml``) draws its links with 50 meshes, all of them
  on visual geoms (contype and conaffinity 0; collisions are primitives), in bodies that each declare their
  ``<inertial>``. MuJoCo 3.x compiles a mesh's volume inertia even so and refuses the head's
  (``mesh volume is too small: robot0_head_1 . Try setting inertia to shell``); ``shell_visual_meshes``
  gives exactly those visual-only meshes MuJoCo's ``inertia="shell"`` (inertia from the surface). Nothing
  simulated changes: a body with its own ``<inertial>`` ignores its geoms' inertia.
* robosuite 1.5 controller configs are composite (``{"type": "BASIC", "body_parts": {"right": {...}}}``);
  the arm part is the 1.4 config of the same controller.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ElementTree
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .. import geometry
from ..errors import E2DataError
from .robosuite import FingerJoints

ROBOTS = ("Panda", "UR5e", "Kinova3", "IIWA", "Jaco", "Sawyer")
INSTRUCTIONS = {
    "Lift": "lift the cube",
    "Stack": "stack the red cube on the green cube",
    "PickPlaceCan": "pick up the can and put it in its bin",
    "PickPlaceMilk": "pick up the milk and put it in its bin",
    "PickPlaceBread": "pick up the bread and put it in its bin",
    "PickPlaceCereal": "pick up the cereal and put it in its bin",
    "NutAssemblySquare": "put the square nut on the square peg",
    "NutAssemblyRound": "put the round nut on the round peg",
    "Door": "open the door",
    "Wipe": "wipe the table",
    "ToolHang": "hang the tool on the frame",
}
# Arguments e2data sets itself (rendering is done by the recorder, episodes never end on their own).
OWN_KWARGS = {
    "has_renderer",
    "has_offscreen_renderer",
    "use_camera_obs",
    "camera_names",
    "camera_heights",
    "camera_widths",
    "camera_depths",
    "camera_segmentations",
    "render_camera",
    "render_collision_mesh",
    "render_visual_mesh",
    "render_gpu_device_id",
    "ignore_done",
    "hard_reset",
    "renderer",
    "renderer_config",
    "env_name",
    "type",
    "env_version",
    "env_lang",
    "lang",
}
# The shadow map size asked of the model (robosuite's default is 4096). Note: robosuite builds its render
# context before e2data sets this, so whether it takes effect depends on when the context is (re)built.
SHADOW_SIZE = 1024


class CannotBind(E2DataError):
    """The installed robosuite cannot take a demo's environment or model: the environment or robot does not
    exist in it, or its Python model cannot bind the file's model by element name. The file's own model may
    still replay (``e2data.sim.mujoco_replay``)."""


def installed_version() -> str:
    import robosuite

    return str(robosuite.__version__)


def instruction(env_name: str) -> str:
    return INSTRUCTIONS.get(env_name, re.sub(r"(?<!^)(?=[A-Z])", " ", env_name).lower())


def arm_controller_config(config: dict | None) -> dict:
    """A controller config in robosuite 1.4's form (1.5's composite configs reduced to the arm part);
    the OSC_POSE default when none is given."""
    from robosuite import load_controller_config

    if not config:
        return load_controller_config(default_controller="OSC_POSE")
    if "body_parts" in config:
        parts = config["body_parts"] or {}
        arm = parts.get("right") or parts.get("arms", {}).get("right") or next(iter(parts.values()), None)
        if not isinstance(arm, dict) or "type" not in arm:
            raise E2DataError(
                f"controller_configs: a robosuite 1.5 composite config with an arm part, got {sorted(parts)}"
            )
        config = {k: v for k, v in arm.items() if k not in ("gripper",)}
    return dict(config)


def shell_visual_meshes() -> None:
    """Once per process: robosuite's Sawyer model gives its visual-only meshes ``inertia="shell"`` (the module
    docstring says why; the other arms' models are untouched)."""
    from robosuite.models.robots.manipulators.sawyer_robot import Sawyer

    if getattr(Sawyer, "_e2data_shell_meshes", False):
        return
    init = Sawyer.__init__

    def __init__(self, *args, **kwargs):
        init(self, *args, **kwargs)
        geoms = [g for g in self.worldbody.iter("geom") if g.get("mesh")]
        solid = {g.get("mesh") for g in geoms if not (g.get("contype") == "0" and g.get("conaffinity") == "0")}
        for mesh in self.asset.iter("mesh"):
            if mesh.get("name") not in solid:
                mesh.set("inertia", "shell")

    Sawyer.__init__ = __init__
    Sawyer._e2data_shell_meshes = True


def make_env(env_name: str, robots, controller_config: dict | None = None, control_freq: float = 20, **kwargs):
    """A headless robosuite env that renders nothing itself, computes no observables, never ends an episode and
    keeps its model across resets. ``kwargs`` (e.g. from a file's env_info) pass through, minus the ones e2data
    sets. An environment or robot the installed robosuite does not have raises ``CannotBind``."""
    import robosuite

    shell_visual_meshes()
    own = {
        k: v
        for k, v in kwargs.items()
        if k not in OWN_KWARGS and k not in ("robots", "controller_configs", "control_freq")
    }
    try:
        env = robosuite.make(
            env_name,
            robots=robots,
            controller_configs=arm_controller_config(controller_config),
            has_renderer=False,
            has_offscreen_renderer=True,
            use_camera_obs=False,
            ignore_done=True,
            hard_reset=False,
            control_freq=control_freq,
            **own,
        )
    except TypeError as exc:
        raise E2DataError(
            f"robosuite {installed_version()} cannot make {env_name!r} with these arguments: {exc}"
        ) from None
    except Exception as exc:  # robosuite raises bare Exceptions for unknown env/robot names
        raise CannotBind(
            f"robosuite {installed_version()} cannot make {env_name!r} with robots {robots}: "
            f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
        ) from None
    env.sim.model.vis.quality.shadowsize = min(int(env.sim.model.vis.quality.shadowsize), SHADOW_SIZE)
    # e2data reads the simulator itself; robosuite's observables would be computed at every substep for nothing
    for name in env._observables:
        env.modify_observable(name, "enabled", False)
    return env


def resolve_assets(xml: str) -> tuple[str, list[str]]:
    """robosuite's path rewrite (mesh and texture files to the installed asset folder), then files that
    moved between robosuite versions: a missing file whose name exists exactly once in the installed asset
    tree is taken from there. Returns the XML and 'old -> new' notes of the moved files."""
    import robosuite

    package = Path(robosuite.__file__).parent
    assets = package / "models" / "assets"
    root = ElementTree.fromstring(xml)
    moved, index = [], None
    asset = root.find("asset")
    for elem in [] if asset is None else asset.findall("mesh") + asset.findall("texture"):
        old = elem.get("file")
        if old is None:
            continue
        parts = old.split("/")
        if "robosuite" in parts:
            last = max(i for i, p in enumerate(parts) if p == "robosuite")
            path = package.joinpath(*parts[last + 1 :])
            elem.set("file", str(path))
        else:
            path = Path(old)
        if path.is_file():
            continue
        if index is None:
            index = {}
            for f in assets.rglob("*"):
                index.setdefault(f.name, []).append(f)
        found = index.get(path.name, [])
        if len(found) == 1:
            elem.set("file", str(found[0]))
            moved.append(
                f"{os.path.relpath(path, assets) if path.is_relative_to(assets) else old} -> "
                f"{found[0].relative_to(assets)}"
            )
    return ElementTree.tostring(root, encoding="unicode"), moved


def load_model(env, xml: str) -> list[str]:
    """Rebuild ``env`` from a demo's model XML; returns the moved-asset notes. A model that MuJoCo rejects
    or that the installed environment cannot bind (``CannotBind``) raises E2DataError with the reason (one line)."""
    import mujoco

    try:
        xml, moved = resolve_assets(xml)
    except ElementTree.ParseError as exc:
        raise E2DataError(f"the model XML is not well-formed XML ({exc})") from None
    try:
        env.reset_from_xml_string(xml)
    except ValueError as exc:  # MuJoCo's compiler errors and robosuite's missing-name errors
        text = " ".join(str(exc).split())
        name = re.match(r'No "(\w+)" with name (\S+) exists', text)
        if name:
            raise CannotBind(
                f"the installed robosuite {installed_version()} {type(env).__name__} cannot bind this model: "
                f"it has no {name.group(1)} named {name.group(2)!r} (element names changed between "
                "robosuite versions)"
            ) from None
        raise E2DataError(f"MuJoCo {mujoco.__version__} rejects the model XML: {text[:300]}") from None
    env.sim.reset()
    env.sim.model.vis.quality.shadowsize = min(int(env.sim.model.vis.quality.shadowsize), SHADOW_SIZE)
    fresh_grippers(env)
    return moved


def fresh_grippers(env) -> None:
    """Zero every gripper's integrated command (``format_action`` accumulates it step by step). A hard reset
    rebuilds the gripper objects and starts from zero; with ``hard_reset=False`` the last episode's command would
    carry over into the next one."""
    for robot in env.robots:
        gripper = getattr(robot, "gripper", None)
        if gripper is not None and hasattr(gripper, "current_action"):
            gripper.current_action = np.zeros(gripper.dof)


def fingers_of(env, robot: int = 0) -> FingerJoints:
    """The gripper's actuated joints and their open/closed positions (see the module docstring)."""
    arm = env.robots[robot]
    gripper, model = arm.gripper, env.sim.model
    ids = [model.actuator_name2id(a) for a in gripper.actuators]
    ctrl = np.asarray(model.actuator_ctrlrange[ids], dtype=np.float64)
    mid, half = ctrl.mean(axis=1), (ctrl[:, 1] - ctrl[:, 0]) / 2.0
    saved = np.array(gripper.current_action, copy=True)

    def held(sign: float) -> np.ndarray:
        gripper.current_action = np.zeros(gripper.dof)
        u = np.zeros(len(ids))
        for _ in range(int(np.ceil(2.0 / float(gripper.speed))) + 2):
            u = np.asarray(gripper.format_action(np.full(gripper.dof, sign)), dtype=np.float64)
        return mid + half * u

    open_q, closed_q = held(-1.0), held(1.0)
    gripper.current_action = saved
    names = tuple(model.joint_id2name(int(model.actuator_trnid[i, 0])) for i in ids)
    return FingerJoints(names, open_q, closed_q)


@dataclass(frozen=True)
class CameraRandomization:
    """Per-episode pose of a fixed third-person camera around its nominal pose: rotated about the vertical
    axis through the point it looks at by up to ``yaw_deg``, tilted up/down by up to ``pitch_deg``, moved
    closer/further by up to ``distance_frac`` of its distance, the look-at point moved by up to ``target_m``
    in x/y, rolled by up to ``roll_deg`` (all uniform). The look-at point is where the nominal optical axis
    meets the plane z = ``table_z``."""

    yaw_deg: float = 30.0
    pitch_deg: float = 10.0
    distance_frac: float = 0.1
    target_m: float = 0.03
    roll_deg: float = 3.0

    def describe(self) -> str:
        return (
            f"yaw +-{self.yaw_deg:g} deg about the look-at point, pitch +-{self.pitch_deg:g} deg, distance "
            f"+-{self.distance_frac:.0%}, look-at point +-{self.target_m:g} m in x/y, roll +-{self.roll_deg:g} deg"
        )

    def as_dict(self) -> dict:
        return asdict(self)


def look_at(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """T_world_cam (4,4) in OpenCV axes (z forward, y down) looking from ``eye`` at ``target``, image
    'up' as close to world +z as the view allows, then rolled about the optical axis."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1) @ Rotation.from_rotvec([0.0, 0.0, roll_rad]).as_matrix()
    return geometry.make_pose(R, eye)


def randomize_camera(
    sim,
    camera: str,
    nominal: tuple[np.ndarray, np.ndarray],
    rng: np.random.Generator,
    ranges: CameraRandomization,
    table_z: float,
) -> dict:
    """Set ``camera`` (a camera fixed in the world) to a pose drawn around ``nominal`` = (cam_pos, cam_quat
    wxyz of the model); returns what was drawn and the resulting T_world_cam (OpenCV)."""
    pos, quat = nominal
    T_nominal = geometry.mujoco_cam_to_opencv(pos, Rotation.from_quat(np.r_[quat[1:], quat[0]]).as_matrix().reshape(9))
    axis = T_nominal[:3, 2]
    target = pos + axis * (table_z - pos[2]) / axis[2] if abs(axis[2]) > 1e-6 else pos + axis
    draw = {
        "yaw_deg": rng.uniform(-1, 1) * ranges.yaw_deg,
        "pitch_deg": rng.uniform(-1, 1) * ranges.pitch_deg,
        "distance_scale": 1.0 + rng.uniform(-1, 1) * ranges.distance_frac,
        "target_shift_m": (rng.uniform(-1, 1, 2) * ranges.target_m).tolist(),
        "roll_deg": rng.uniform(-1, 1) * ranges.roll_deg,
    }
    offset = pos - target
    horizontal = np.hypot(offset[0], offset[1])
    elevation = np.arctan2(offset[2], horizontal) + np.deg2rad(draw["pitch_deg"])
    azimuth = np.arctan2(offset[1], offset[0]) + np.deg2rad(draw["yaw_deg"])
    distance = np.linalg.norm(offset) * draw["distance_scale"]
    new_target = target + np.r_[draw["target_shift_m"], 0.0]
    eye = new_target + distance * np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    )
    T = look_at(eye, new_target, np.deg2rad(draw["roll_deg"]))
    R_mujoco = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # OpenCV -> MuJoCo camera axes (looks along -z, y up)
    q = Rotation.from_matrix(R_mujoco).as_quat()
    i = sim.model.camera_name2id(camera)
    sim.model.cam_pos[i] = eye
    sim.model.cam_quat[i] = np.r_[q[3], q[:3]]
    sim.forward()
    draw["T_world_cam"] = T.tolist()
    return draw
