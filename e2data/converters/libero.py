"""LIBERO source: regenerate the released HDF5 demos in the real simulator and record what they lack.

Facts: shared/reference/libero.md and sources.md section 4. Two modes:

``sim`` (default, needs the ``libero`` extra): per demo, seed the env (``env.seed(seed)`` fixes the fixture
placements a hard reset re-samples), reset, ``set_init_state(states[0])``, settle ``settle_steps`` steps of
``[0,0,0,0,0,0,-1]`` (gripper open), then replay the actions, skipping no-ops (OpenVLA's rule: ``||a[:6]|| < 1e-4``
and the gripper command equal to the previous *kept* action's). Step t of the episode is the observation
before kept action t; one last step holds the observation after the last action. The demo is kept only if
the task reports success after the last action (otherwise ``success=False``: the command drops it unless
``--keep-failures``). Replay fidelity: after original action j the replayed ``qpos`` is compared with the
recorded ``states[j+1]``; the maximum goes into the metadata and ``max_state_error`` drops drifting demos.

``direct`` (no simulator): the file's own ``obs/*`` (recorded *after* ``actions[k]``, so the observation before
action j is ``obs[j-1]``; action 0 has none). No camera poses exist there: cameras are ``calibrated=False``
with an identity placeholder pose; K comes from the model file's fovy (nominal).

Conventions translated here, once:
* One instant per step: after each control step the replay renders the cameras itself and reads poses from the
  same ``sim.data`` (positions recomputed for the current qpos). robosuite's own observations are sampled two
  substeps before the end of the step and are not used.
* Frames: every pose is in the robot base frame (body ``robot0_base``): ``T_base_x = T_world_base^-1 T_world_x``.
* Images: robosuite renders OpenGL-style, bottom row first; ``img[::-1]`` (a vertical flip, not a 180 degree
  rotation, which would mirror the view) gives row 0 = top, matching K and the OpenCV pose.
* K from the camera's ``fovy`` at the render size (``geometry.K_from_fovy``): f = (H/2)/tan(fovy/2), principal point
  at the image centre in OpenCV's pixel-centre convention, ((W-1)/2, (H-1)/2); robosuite's
  ``get_camera_intrinsic_matrix`` writes W/2, the same centre with pixel edges at integers.
* Camera pose: ``cam_xpos``/``cam_xmat`` right-multiplied by diag(1,-1,-1) (robosuite's
  ``get_camera_extrinsic_matrix``): camera -> world, OpenCV axes; read every step (the wrist camera moves).
* End-effector: site ``gripper0_grip_site`` (position and orientation). ``robot0_eef_quat`` (xyzw) is the
  *hand body's* orientation, 90 degrees about z from the site; direct mode corrects it with the fixed
  hand -> site rotation read from the file's model XML.
* Gripper openness from the finger joints: (q1 - q2) / (range of q1 + range of q2), 0 closed, 1 open.
* Commands (OSC_POSE delta, robosuite 1.4): a clipped to [-1, 1], scaled by the controller's action scale
  (0.05 m, 0.5 rad): p* = p + s_p a[:3], R* = Exp(s_r a[3:6]) R (world-frame left multiplication);
  gripper command a[6] in [-1 open, +1 close] -> openness (1 - a[6]) / 2. The last step holds (p*, R* = p, R).
* Timestamps: step * control period (1/20 s).
"""

from __future__ import annotations

import json
import os
import re
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from .. import geometry as G
from ..episode import Camera, Episode
from ..errors import Dropped, E2DataError, EpisodeError
from .base import Converter, Item

DEFAULT_CAMERAS = ("agentview", "robot0_eye_in_hand")
WRIST_CAMERAS = {"robot0_eye_in_hand"}
DIRECT_OBS_KEYS = {"agentview": "agentview_rgb", "robot0_eye_in_hand": "eye_in_hand_rgb"}
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")
MODES = ("sim", "direct")
GRIP_SITE = "gripper0_grip_site"
HAND_BODY = "robot0_right_hand"
BASE_BODY = "robot0_base"
FINGER_JOINTS = ("gripper0_finger_joint1", "gripper0_finger_joint2")
SETTLE_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)
NOOP_NORM = 1e-4
# Fallbacks for direct mode when a file has no model XML / controller config (robosuite 1.4 Panda, OSC_POSE).
DEFAULT_SCALE = np.array([0.05, 0.05, 0.05, 0.5, 0.5, 0.5])
DEFAULT_HAND_TO_SITE = Rotation.from_euler("z", -90, degrees=True).as_matrix()
DEFAULT_FINGER_RANGES = ((0.0, 0.04), (-0.04, 0.0))
DEFAULT_FOVY = {"agentview": 45.0, "robot0_eye_in_hand": 75.0}


# --------------------------------------------------------------------------- pure helpers
def is_noop(action: np.ndarray, prev_kept: np.ndarray | None, threshold: float = NOOP_NORM) -> bool:
    """OpenVLA's no-op rule: no movement (||a[:6]|| < threshold) and the gripper command unchanged from the
    previous *kept* action (any still action is a no-op when nothing was kept yet)."""
    a = np.asarray(action, dtype=np.float64)
    if np.linalg.norm(a[:6]) >= threshold:
        return False
    return prev_kept is None or float(a[-1]) == float(prev_kept[-1])


def osc_scale(input_max, input_min, output_max, output_min) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """robosuite's linear action map: out = (clip(a, in_min, in_max) - in_mid) * scale + out_mid.
    Returns (scale, in_mid, out_mid, in_min, in_max), each (6,)."""
    imax, imin = np.broadcast_to(np.asarray(input_max, float), (6,)), np.broadcast_to(np.asarray(input_min, float), (6,))
    omax, omin = np.broadcast_to(np.asarray(output_max, float), (6,)), np.broadcast_to(np.asarray(output_min, float), (6,))
    return np.abs(omax - omin) / np.abs(imax - imin), (imax + imin) / 2.0, (omax + omin) / 2.0, imin, imax


@dataclass(frozen=True)
class OscMap:
    """The OSC_POSE delta map of one controller (robosuite 1.4 ``Controller.scale_action``)."""

    scale: np.ndarray = field(default_factory=lambda: DEFAULT_SCALE.copy())
    in_mid: np.ndarray = field(default_factory=lambda: np.zeros(6))
    out_mid: np.ndarray = field(default_factory=lambda: np.zeros(6))
    in_min: np.ndarray = field(default_factory=lambda: -np.ones(6))
    in_max: np.ndarray = field(default_factory=lambda: np.ones(6))

    @classmethod
    def from_limits(cls, input_max, input_min, output_max, output_min) -> "OscMap":
        s, im, om, lo, hi = osc_scale(input_max, input_min, output_max, output_min)
        return cls(s, im, om, np.array(lo), np.array(hi))

    def delta(self, action: np.ndarray) -> np.ndarray:
        """(6,) [dp (m), rotvec (rad)] that the controller aims for."""
        a = np.clip(np.asarray(action, dtype=np.float64)[:6], self.in_min, self.in_max)
        return (a - self.in_mid) * self.scale + self.out_mid

    def commanded_pose(self, T_world_ee: np.ndarray, action: np.ndarray) -> np.ndarray:
        """T_world_ee* = [Exp(dr) R | p + dp] for the OSC goal relative to the current pose."""
        d = self.delta(action)
        R = Rotation.from_rotvec(d[3:]).as_matrix() @ T_world_ee[:3, :3]
        return G.make_pose(R, T_world_ee[:3, 3] + d[:3])

    def as_dict(self) -> dict:
        return {"scale": self.scale.tolist(), "input_mid": self.in_mid.tolist(), "output_mid": self.out_mid.tolist()}


def gripper_cmd_openness(action: np.ndarray) -> float:
    """LIBERO gripper command in [-1 open, +1 close] -> commanded openness in [0 closed, 1 open]."""
    return float(np.clip((1.0 - float(np.clip(action[-1], -1.0, 1.0))) / 2.0, 0.0, 1.0))


def finger_openness(q: np.ndarray, ranges=DEFAULT_FINGER_RANGES) -> np.ndarray:
    """Finger joint positions (...,2) -> openness (...,) in [0,1]: (q1 - q2) / (span of q1 + span of q2),
    using the joint ranges (finger 1 opens towards +, finger 2 towards -)."""
    q = np.asarray(q, dtype=np.float64)
    (lo1, hi1), (lo2, hi2) = ranges
    return np.clip((q[..., 0] - lo1 + hi2 - q[..., 1]) / ((hi1 - lo1) + (hi2 - lo2)), 0.0, 1.0)


def language_from_name(stem: str) -> str:
    """Fallback instruction from a file name: strip ``<SCENE>_SCENE<n>_`` and ``_demo``, underscores -> spaces."""
    base = stem.removesuffix("_demo")
    base = re.sub(r"^[A-Z_]+_SCENE\d+_", "", base)
    return base.replace("_", " ")


def task_name_of(path: Path) -> str:
    return path.stem.removesuffix("_demo")


# --------------------------------------------------------------------------- model XML facts (direct mode)
def _elem_pose(e: ET.Element) -> np.ndarray:
    for bad in ("euler", "axisangle", "xyaxes", "zaxis"):
        if bad in e.attrib:
            raise ValueError(f"unsupported orientation attribute {bad!r} on {e.get('name')!r}")
    pos = np.array([float(x) for x in e.get("pos", "0 0 0").split()])
    quat = np.array([float(x) for x in e.get("quat", "1 0 0 0").split()])
    return G.pose_from_pos_quat_wxyz(pos, quat)


@dataclass
class ModelFacts:
    """What direct mode needs from a demo's MJCF ``model_file``: poses in the world frame at the model's
    default configuration are not needed, only fixed relations. Missing pieces keep their defaults."""

    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    base_known: bool = False
    R_hand_site: np.ndarray = field(default_factory=lambda: DEFAULT_HAND_TO_SITE.copy())
    finger_ranges: tuple = DEFAULT_FINGER_RANGES
    fovy: dict = field(default_factory=lambda: dict(DEFAULT_FOVY))

    @classmethod
    def parse(cls, xml: str | None) -> "ModelFacts":
        facts = cls()
        if not xml:
            return facts
        try:
            root = ET.fromstring(xml)
        except ET.ParseError:
            return facts
        world = root.find("worldbody")
        if world is None:
            return facts
        parent = {c: p for p in world.iter() for c in p}

        def chain(e, stop=None):
            T = np.eye(4)
            while e is not None and e is not world and e is not stop:
                T = _elem_pose(e) @ T
                e = parent.get(e)
            return T

        byname = {e.get("name"): e for e in world.iter() if e.get("name")}
        try:
            if BASE_BODY in byname:
                facts.T_world_base, facts.base_known = chain(byname[BASE_BODY]), True
            if HAND_BODY in byname and GRIP_SITE in byname:
                facts.R_hand_site = chain(byname[GRIP_SITE], stop=byname[HAND_BODY])[:3, :3]
        except ValueError:
            pass
        ranges = []
        for j in FINGER_JOINTS:
            e = byname.get(j)
            if e is None or "range" not in e.attrib:
                break
            ranges.append(tuple(float(x) for x in e.get("range").split()))
        if len(ranges) == 2:
            facts.finger_ranges = tuple(ranges)
        for cam in world.iter("camera"):
            if cam.get("name") in facts.fovy and cam.get("fovy"):
                facts.fovy[cam.get("name")] = float(cam.get("fovy"))
        return facts


# --------------------------------------------------------------------------- HDF5 reading
def list_demo_files(path: str) -> list[Path]:
    p = Path(path).expanduser()
    if p.is_file():
        return [p]
    if p.is_dir():
        files = sorted(p.glob("*_demo.hdf5")) or sorted(p.glob("*.hdf5"))
        if not files:
            raise E2DataError(f"--input {path}: no *_demo.hdf5 files in this folder")
        return files
    raise E2DataError(f"--input {path}: no such file or folder (expected a LIBERO *_demo.hdf5 file or a folder of them)")


def demo_names(f) -> list[str]:
    names = [k for k in f["data"].keys() if re.fullmatch(r"demo_\d+", k)]
    return sorted(names, key=lambda k: int(k[5:]))


def _attr_str(v) -> str | None:
    if v is None:
        return None
    if isinstance(v, bytes):
        return v.decode()
    return str(v)


def _attr_json(attrs, name) -> dict:
    s = _attr_str(attrs.get(name))
    if not s:
        return {}
    try:
        return json.loads(s)
    except json.JSONDecodeError:
        return {}


@dataclass
class FileInfo:
    path: Path
    task: str
    language: str
    problem_info: dict
    env_args: dict
    bddl_content: str | None
    image_convention: str
    control_freq: float


def read_file_info(path: Path) -> FileInfo:
    import h5py

    with h5py.File(path, "r") as f:
        a = f["data"].attrs
        pi, ea = _attr_json(a, "problem_info"), _attr_json(a, "env_args")
        task = task_name_of(path)
        lang = pi.get("language_instruction") or language_from_name(path.stem)
        kw = ea.get("env_kwargs", {}) if isinstance(ea, dict) else {}
        return FileInfo(path=path, task=task, language=str(lang), problem_info=pi, env_args=ea,
                        bddl_content=_attr_str(a.get("bddl_file_content")),
                        image_convention=_attr_str(a.get("macros_image_convention")) or "opengl",
                        control_freq=float(kw.get("control_freq", 20) or 20))


def _dataset(g, name: str, eid: str, ndim: int, width: int | None = None, dtype=np.float64) -> np.ndarray:
    if name not in g:
        raise EpisodeError(eid, name, f"a dataset {name!r} in the demo group (LIBERO layout)")
    a = np.asarray(g[name][()])
    if a.ndim != ndim or (width is not None and a.shape[-1] != width) or len(a) == 0:
        shape = "(T" + (f",{width}" if width else "") + ")" if ndim <= 2 else f"{ndim}-d"
        raise EpisodeError(eid, name, f"a non-empty array of shape {shape}, got {a.shape}")
    if dtype is not None and a.dtype != np.uint8:
        a = a.astype(dtype)
        if not np.all(np.isfinite(a)):
            raise EpisodeError(eid, name, "finite values")
    return a


# --------------------------------------------------------------------------- the converter
class LiberoConverter(Converter):
    """Options: input (file or folder), suite (None = search all), size (render px, square), cameras,
    mode ('sim' | 'direct'), keep_noops, keep_failures, max_state_error (qpos, None = report only), seed,
    settle_steps. ``step_hook(env, key, t)`` (API only) is called after step t of a replay is recorded."""

    name = "libero"

    def __init__(self, input: str = "", suite: str | None = None, size: int = 256, cameras=DEFAULT_CAMERAS,
                 mode: str = "sim", keep_noops: bool = False, keep_failures: bool = False,
                 max_state_error: float | None = None, seed: int = 0, settle_steps: int = 10, step_hook=None, **kw):
        if not input:
            raise E2DataError("--input is required: a LIBERO *_demo.hdf5 file or a folder of them")
        if mode not in MODES:
            raise E2DataError(f"--mode {mode!r}: expected one of {', '.join(MODES)}")
        if suite is not None and suite not in SUITES:
            raise E2DataError(f"--suite {suite!r}: expected one of {', '.join(SUITES)}")
        cameras = list(cameras)
        if not cameras:
            raise E2DataError("--cameras: name at least one camera (agentview, robot0_eye_in_hand)")
        if mode == "direct":
            unknown = [c for c in cameras if c not in DIRECT_OBS_KEYS]
            if unknown:
                raise E2DataError(f"--cameras {unknown[0]!r}: direct mode has only {', '.join(DIRECT_OBS_KEYS)}")
        if int(size) < 16 or int(settle_steps) < 0:
            raise E2DataError("--size must be >= 16 and --settle-steps >= 0")
        if max_state_error is not None and not max_state_error > 0:
            raise E2DataError("--max-state-error must be > 0")
        super().__init__(input=str(input), suite=suite, size=int(size), cameras=cameras, mode=mode,
                         keep_noops=bool(keep_noops), keep_failures=bool(keep_failures),
                         max_state_error=None if max_state_error is None else float(max_state_error),
                         seed=int(seed), settle_steps=int(settle_steps))
        self.step_hook = step_hook
        self._files = list_demo_files(input)
        self._env = None  # (file path, env, context)
        self.stats = {"demos": 0, "kept": 0, "failed_replay": [], "drifted": [], "errors": 0, "noops_removed": 0,
                      "actions": 0, "steps": 0, "seconds": 0.0, "max_state_error": 0.0,
                      "reset_seconds": 0.0, "replay_seconds": 0.0, "replayed_steps": 0}

    def input_description(self) -> str:
        return ";".join(str(p.resolve()) for p in self._files)

    def run_options(self) -> dict:
        o = {k: v for k, v in self.options.items() if k != "input"}
        if o["mode"] == "direct":  # rendering options do not change a direct conversion
            for k in ("size", "seed", "settle_steps", "max_state_error", "keep_failures", "suite"):
                o.pop(k, None)
        return o

    def items(self) -> list[Item]:
        import h5py

        out = []
        for path in self._files:
            try:
                with h5py.File(path, "r") as f:
                    if "data" not in f:
                        raise E2DataError(f"{path}: expected a LIBERO demo file with a 'data' group")
                    names = demo_names(f)
            except OSError as exc:
                raise E2DataError(f"{path}: not a readable HDF5 file ({exc})") from None
            task = task_name_of(path)
            for name in names:
                out.append(Item(key=f"{task}/{name}", ordinal=len(out), payload=(str(path), name)))
        return out

    # ------------------------------------------------------------------ sequential conversion
    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        info = None
        for item in items:
            path, demo = item.payload
            t0 = time.perf_counter()
            try:
                if info is None or str(info.path) != path:
                    info = read_file_info(Path(path))
                if self.options["mode"] == "sim":
                    ep = self._replay(item, info, demo)
                else:
                    ep = self._direct(item, info, demo)
            except E2DataError as exc:
                if not isinstance(exc, EpisodeError):
                    raise  # bad options or input: stop the run with one line
                if not isinstance(exc, Dropped):
                    self.stats["errors"] += 1
                yield item, exc
            except Exception as exc:
                self.stats["errors"] += 1
                yield item, exc
            else:
                self.stats["kept"] += 1 if ep.success is not False else 0
                self.stats["steps"] += len(ep)
                yield item, ep
            finally:
                self.stats["demos"] += 1
                self.stats["seconds"] += time.perf_counter() - t0

    # ------------------------------------------------------------------ simulator
    def _resolve_bddl(self, info: FileInfo) -> str:
        from libero.libero import benchmark, get_libero_path

        bd = benchmark.get_benchmark_dict()
        suites = [self.options["suite"]] if self.options["suite"] else list(SUITES)
        for s in suites:
            suite = bd[s]()
            for i in range(suite.n_tasks):
                t = suite.get_task(i)
                if t.name == info.task:
                    return os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)
        if info.bddl_content:  # a task outside the released suites: use the file's own BDDL text
            from .libero_setup import _default_config_dir

            d = _default_config_dir() / "bddl"
            d.mkdir(parents=True, exist_ok=True)
            p = d / f"{info.task}.bddl"
            p.write_text(info.bddl_content)
            return str(p)
        where = f"suite {self.options['suite']}" if self.options["suite"] else "any LIBERO suite"
        raise E2DataError(f"{info.path}: task {info.task!r} (from the file name) is not in {where} and the file "
                          "has no bddl_file_content attribute; pass the right --suite")

    def _env_for(self, info: FileInfo):
        if self._env is not None and self._env[0] == str(info.path):
            return self._env[1], self._env[2]
        self._close_env()
        from .libero_setup import ensure_libero

        ensure_libero()
        bddl = self._resolve_bddl(info)
        from libero.libero.envs import OffScreenRenderEnv

        o = self.options
        env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=o["size"], camera_widths=o["size"],
                                 camera_names=list(o["cameras"]), ignore_done=True)
        sim = env.env.sim
        names = [sim.model.camera_id2name(i) for i in range(sim.model.ncam)]
        missing = [c for c in o["cameras"] if c not in names]
        if missing:
            env.close()
            raise E2DataError(f"--cameras {missing[0]!r}: unknown camera; this scene has {', '.join(names)}")
        ctrl = env.env.robots[0].controller
        osc = OscMap.from_limits(ctrl.input_max, ctrl.input_min, ctrl.output_max, ctrl.output_min)
        ctx = {"bddl": bddl, "osc": osc, "dt": float(env.env.control_timestep), "controller": type(ctrl).__name__}
        self._env = (str(info.path), env, ctx)
        return env, ctx

    def _replay(self, item: Item, info: FileInfo, demo: str) -> Episode:
        import h5py

        eid = f"libero:{item.key}"
        with h5py.File(info.path, "r") as f:
            g = f["data"][demo]
            actions = _dataset(g, "actions", eid, 2, 7)
            states = _dataset(g, "states", eid, 2)
        if len(states) != len(actions):
            raise EpisodeError(eid, "states", f"one state per action ({len(actions)}), got {len(states)}")
        env, ctx = self._env_for(info)
        o, e = self.options, env.env
        nq, nv = e.sim.model.nq, e.sim.model.nv
        if states.shape[1] != 1 + nq + nv:
            raise EpisodeError(eid, "states", f"flattened MuJoCo states of length 1+nq+nv = {1 + nq + nv} for task "
                                              f"{info.task}, got {states.shape[1]}")
        import mujoco

        osc: OscMap = ctx["osc"]
        S, cams = o["size"], list(o["cameras"])
        t_reset = time.perf_counter()
        env.seed(o["seed"])
        env.reset()  # a hard reset rebuilds the model and the observables: take sim and ids only after it
        # robosuite samples its camera (and proprio) observables a couple of substeps before the end of a
        # control step; this replay renders and reads everything itself at the end of each step instead, from
        # one sim.data, so images, camera poses and the end-effector belong to the same instant.
        for c in cams:
            e.modify_observable(f"{c}_image", "enabled", False)
        env.set_init_state(states[0])
        sim = e.sim
        model = sim.model
        site = model.site_name2id(GRIP_SITE)
        base = model.body_name2id(BASE_BODY)
        cam_ids = {c: model.camera_name2id(c) for c in cams}
        fingers = [model.joint_name2id(j) for j in FINGER_JOINTS]
        ranges = tuple(tuple(float(x) for x in model.jnt_range[j]) for j in fingers)
        qadr = [int(model.jnt_qposadr[j]) for j in fingers]
        arm = list(e.robots[0]._ref_joint_pos_indexes)
        for _ in range(o["settle_steps"]):
            env.step(SETTLE_ACTION)
        T_base_world = G.inv(G.make_pose(sim.data.body_xmat[base].reshape(3, 3).copy(), sim.data.body_xpos[base].copy()))

        frames = {c: [] for c in cams}
        poses = {c: [] for c in cams}
        ee_world, grip, joints = [], [], []
        ee_cmd_world, grip_cmd = [], []

        def record():
            # Poses of the current qpos (mj_step leaves xpos one integration behind). Position stages only: a full
            # mj_forward would also touch the solver's warm start and change the replay in the last bits.
            mujoco.mj_kinematics(model._model, sim.data._data)
            mujoco.mj_comPos(model._model, sim.data._data)
            mujoco.mj_camlight(model._model, sim.data._data)
            d = sim.data
            for c in cams:
                frames[c].append(np.ascontiguousarray(sim.render(camera_name=c, height=S, width=S)[::-1]))
                i = cam_ids[c]
                poses[c].append(G.mujoco_cam_to_opencv(d.cam_xpos[i].copy(), d.cam_xmat[i].copy()))
            ee_world.append(G.make_pose(d.site_xmat[site].reshape(3, 3).copy(), d.site_xpos[site].copy()))
            grip.append(float(finger_openness(np.array([d.qpos[qadr[0]], d.qpos[qadr[1]]]), ranges)))
            joints.append(np.array(d.qpos[arm], dtype=np.float64))
            if self.step_hook is not None:
                self.step_hook(env, item.key, len(ee_world) - 1)

        t_replay = time.perf_counter()
        self.stats["reset_seconds"] += t_replay - t_reset
        record()
        prev, kept, noops = None, [], 0
        err_q, err_v, err_step = 0.0, 0.0, None
        for j, a in enumerate(actions):
            if not o["keep_noops"] and is_noop(a, prev):
                noops += 1
                continue
            ee_cmd_world.append(osc.commanded_pose(ee_world[-1], a))
            grip_cmd.append(gripper_cmd_openness(a))
            env.step(a)
            prev = a
            kept.append(j)
            if j + 1 < len(states):
                s = sim.get_state().flatten()
                dq = float(np.abs(s[1:1 + nq] - states[j + 1, 1:1 + nq]).max())
                dv = float(np.abs(s[1 + nq:] - states[j + 1, 1 + nq:]).max())
                if dq > err_q:
                    err_q, err_step = dq, len(kept)
                err_v = max(err_v, dv)
            record()
        if not kept:
            raise EpisodeError(eid, "actions", f"at least one action that is not a no-op (all {len(actions)} are)")
        success = bool(env.check_success())
        self.stats["replay_seconds"] += time.perf_counter() - t_replay
        self.stats["replayed_steps"] += len(kept)
        self.stats["noops_removed"] += noops
        self.stats["actions"] += len(actions)
        self.stats["max_state_error"] = max(self.stats["max_state_error"], err_q)
        thr = o["max_state_error"]
        if thr is not None and err_q > thr:
            self.stats["drifted"].append(item.key)
            raise Dropped(eid, "states", f"replayed qpos within {thr:g} of the recorded states (--max-state-error); "
                                              f"max deviation {err_q:.4g} at step {err_step}")
        if not success:
            self.stats["failed_replay"].append(item.key)
            if not o["keep_failures"]:
                raise Dropped(eid, "success", "the task done after the last replayed action (failed on replay; "
                                             "--keep-failures keeps such demos, flagged success=false)")
        # the last step holds: commanded = measured
        ee_cmd_world.append(ee_world[-1])
        grip_cmd.append(grip_cmd[-1])
        T = len(ee_world)
        K = {c: G.K_from_fovy(float(model.cam_fovy[cam_ids[c]]), S, S) for c in cams}
        cameras = {c: Camera(K=K[c], T_base_cam=T_base_world @ np.stack(poses[c]), rgb=np.stack(frames[c]),
                             wrist=c in WRIST_CAMERAS,
                             calibration={"K": f"cam_fovy {float(model.cam_fovy[cam_ids[c]]):g} deg at {S}x{S}",
                                          "pose": "simulator cam_xpos/cam_xmat, OpenCV axes, every step",
                                          "image": "robosuite render flipped vertically (img[::-1])"})
                   for c in cams}
        return Episode(
            source="libero", source_id=item.key, ee_pose=T_base_world @ np.stack(ee_world), gripper=np.array(grip),
            gripper_cmd=np.array(grip_cmd), ee_pose_cmd=T_base_world @ np.stack(ee_cmd_world),
            timestamps=np.arange(T) * ctx["dt"], cameras=cameras, language=[info.language], task=info.task,
            robot="panda", success=success, joints=np.stack(joints),
            metadata={"mode": "sim", "file": info.path.name, "demo": demo, "seed": o["seed"],
                      "settle_steps": o["settle_steps"], "replay_success": success, "actions": int(len(actions)),
                      "noops_removed": noops, "kept_action_indices": kept, "max_qpos_error": err_q,
                      "max_qpos_error_step": err_step, "max_qvel_error": err_v, "fps": 1.0 / ctx["dt"],
                      "base_frame": BASE_BODY, "T_world_base": G.inv(T_base_world).tolist(),
                      "ee_frame": GRIP_SITE, "controller": ctx["controller"], "osc": osc.as_dict(),
                      "bddl": os.path.basename(ctx["bddl"]), "problem_info": info.problem_info,
                      "last_step": "observation after the last action; its command holds the measured pose"})

    # ------------------------------------------------------------------ direct HDF5
    def _direct(self, item: Item, info: FileInfo, demo: str) -> Episode:
        import h5py

        eid = f"libero:{item.key}"
        o = self.options
        with h5py.File(info.path, "r") as f:
            g = f["data"][demo]
            actions = _dataset(g, "actions", eid, 2, 7)
            T0 = len(actions)
            if "obs" not in g:
                raise EpisodeError(eid, "obs", "an 'obs' group (LIBERO layout)")
            ob = g["obs"]
            images = {}
            for c in o["cameras"]:
                key = DIRECT_OBS_KEYS[c]
                im = _dataset(ob, key, eid, 4, 3, dtype=None)
                if im.dtype != np.uint8 or len(im) != T0:
                    raise EpisodeError(eid, f"obs/{key}", f"uint8 ({T0},H,W,3) frames, got {im.dtype} {im.shape}")
                images[c] = im
            ee_pos = _dataset(ob, "ee_pos", eid, 2, 3)
            if "robot_states" in g:
                quat = _dataset(g, "robot_states", eid, 2, 9)[:, 5:9]  # hand body, xyzw
                R_hand = Rotation.from_quat(quat).as_matrix()
            else:
                R_hand = Rotation.from_rotvec(_dataset(ob, "ee_ori", eid, 2, 3)).as_matrix()
            fing = _dataset(ob, "gripper_states", eid, 2, 2)
            joints = _dataset(ob, "joint_states", eid, 2, 7)
            model_xml = _attr_str(g.attrs.get("model_file"))
        for name, arr in (("obs/ee_pos", ee_pos), ("obs/gripper_states", fing), ("obs/joint_states", joints)):
            if len(arr) != T0:
                raise EpisodeError(eid, name, f"{T0} rows (one per action), got {len(arr)}")
        facts = ModelFacts.parse(model_xml)
        kw = info.env_args.get("env_kwargs", {}) if isinstance(info.env_args, dict) else {}
        cc = kw.get("controller_configs") or {}
        try:
            osc = OscMap.from_limits(cc["input_max"], cc["input_min"], cc["output_max"], cc["output_min"])
        except (KeyError, TypeError, ValueError):
            osc = OscMap()
        # obs[k] follows actions[k]: the observation before action j (j >= 1) is obs[j-1]
        prev, steps, cmds, noops = None, [], [], 0
        for j in range(1, T0):
            a = actions[j]
            if not o["keep_noops"] and is_noop(a, prev):
                noops += 1
                continue
            prev = a
            steps.append(j - 1)
            cmds.append(a)
        steps.append(T0 - 1)  # the final observation, holding
        idx = np.array(steps)
        T_base_world = G.inv(facts.T_world_base)
        R_site = R_hand[idx] @ facts.R_hand_site
        ee_world = G.make_pose(R_site, ee_pos[idx])
        ee_cmd = [osc.commanded_pose(ee_world[t], cmds[t]) for t in range(len(cmds))] + [ee_world[-1]]
        gcmd = [gripper_cmd_openness(a) for a in cmds]
        gcmd.append(gcmd[-1] if gcmd else gripper_cmd_openness(actions[-1]))
        flip = info.image_convention.lower() != "opencv"
        cameras = {}
        for c, im in images.items():
            H, W = im.shape[1:3]
            fr = im[idx][:, ::-1] if flip else im[idx]
            fovy = facts.fovy.get(c, DEFAULT_FOVY[c])
            cameras[c] = Camera(K=G.K_from_fovy(fovy, W, H), T_base_cam=np.eye(4), rgb=np.ascontiguousarray(fr),
                                wrist=c in WRIST_CAMERAS, calibrated=False,
                                calibration={"K": f"nominal: model fovy {fovy:g} deg at {W}x{H}",
                                             "pose": "unknown (direct HDF5 mode, no simulator): identity placeholder",
                                             "image": "file frames flipped vertically" if flip else "file frames as stored"})
        dt = 1.0 / info.control_freq
        self.stats["noops_removed"] += noops
        self.stats["actions"] += T0
        return Episode(
            source="libero", source_id=item.key, ee_pose=T_base_world @ ee_world, gripper=finger_openness(fing[idx], facts.finger_ranges),
            gripper_cmd=np.array(gcmd), ee_pose_cmd=T_base_world @ np.stack(ee_cmd), timestamps=np.arange(len(idx)) * dt,
            cameras=cameras, language=[info.language], task=info.task, robot="panda", success=None, joints=joints[idx],
            metadata={"mode": "direct", "file": info.path.name, "demo": demo, "actions": T0, "noops_removed": noops,
                      "obs_indices": steps, "fps": info.control_freq,
                      "base_frame": BASE_BODY if facts.base_known else "world (no robot0_base in the model file)",
                      "ee_frame": GRIP_SITE + " (hand quaternion corrected by the model's hand->site rotation)",
                      "osc": osc.as_dict(), "problem_info": info.problem_info,
                      "success_source": "not checked (direct mode: no replay)",
                      "last_step": "final recorded observation; its command holds the measured pose"})

    # ------------------------------------------------------------------ teardown and report
    def summary(self) -> str:
        s = self.stats
        if not s["demos"]:
            return ""
        sec = max(s["seconds"], 1e-9)
        parts = [f"libero ({self.options['mode']}): {s['demos']} demos in {s['seconds']:.1f} s "
                 f"({s['demos'] / sec:.2f} demos/s, {s['steps'] / sec:.1f} steps/s)"]
        if self.options["mode"] == "sim":
            n = max(s["demos"], 1)
            parts[0] += (f" = {s['reset_seconds'] / n:.1f} s/demo to reset, set and settle + replay at "
                         f"{s['replayed_steps'] / max(s['replay_seconds'], 1e-9):.1f} steps/s with {len(self.options['cameras'])} "
                         f"camera(s) at {self.options['size']} px")
            parts.append(f"{s['kept']} succeeded on replay")
            if s["failed_replay"]:
                verb = "kept, flagged success=False (--keep-failures)" if self.options["keep_failures"] else "dropped"
                parts.append(f"{len(s['failed_replay'])} failed on replay (task not done after the last action), {verb}: "
                             + ", ".join(s["failed_replay"]))
            if s["drifted"]:
                parts.append(f"{len(s['drifted'])} dropped for drift (replayed qpos off by > {self.options['max_state_error']:g}): "
                             + ", ".join(s["drifted"]))
            parts.append(f"max replay qpos error {s['max_state_error']:.3g}")
        if s["errors"]:
            parts.append(f"{s['errors']} could not be converted (listed above)")
        verb = "kept (--keep-noops)" if self.options["keep_noops"] else "removed"
        parts.append(f"{s['noops_removed']} of {s['actions']} actions were no-ops, {verb}")
        return "; ".join(parts)

    def _close_env(self):
        if self._env is not None:
            try:
                self._env[1].close()
            except Exception:
                pass
            self._env = None

    def close(self) -> None:
        self._close_env()
