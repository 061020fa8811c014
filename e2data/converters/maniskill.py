"""ManiSkill sources: ManiSkill3 ``RecordEpisode`` trajectories (``X.h5`` + ``X.json``) and the Open-X RLDS form
``maniskill_dataset_converted_externally_to_rlds`` (read with tensorflow-datasets).

Conventions translated here (facts: shared/reference/sources.md section 2, the TFDS catalogue page of the RLDS
form and its ManiSkill2 builder):

* Frame: the simulator world is the base frame (as in the seed paper's own conversion). ``tcp_pose`` is
  ``[x, y, z, qw, qx, qy, qz]`` (metres, quaternion **wxyz**) of the tool centre point in the world.
* ``extrinsic_cv`` is **world -> camera** in OpenCV axes, (3,4) in ManiSkill3 (4,4 accepted) -> ``T_world_cam``
  = its inverse. ``cam2world_gl`` is **camera -> world** in OpenGL axes (y up, looking along -z) -> right-multiply
  ``diag(1,-1,-1,1)``. When both are present they must agree (``pose_tol_m`` / ``pose_tol_rad``); a disagreement
  is an :class:`EpisodeError` unless ``pose_source`` names the one to trust (then it is recorded as a warning in
  the camera's ``calibration`` and the episode ``metadata['warnings']``).
* ``intrinsic_cv`` is K per step at the image size.
* h5: observations hold T+1 entries against T actions (the last observation comes after the final action); the
  last observation is dropped so that step t pairs observation t with action t. RLDS already stores T+1 steps
  with a zero action on the last one: all steps are kept, and the last commanded gripper repeats the one before.
* Depth: h5 integer depth is **millimetres** (float depth, ManiSkill2, is metres); RLDS depth is uint16
  **/ 2**10 = metres**. ``Camera.depth`` is metres, 0 = invalid.
* Gripper openness from the two finger joints (last two of ``qpos``, RLDS ``state[7:9]``, metres):
  ``clip(sum / gripper_max, 0, 1)`` with ``gripper_max`` = 0.08 m (Panda: 0.04 m per finger). Commanded
  openness from the last action dimension, normalised ``-1 close .. +1 open`` -> ``(a + 1) / 2``.
* Language: ManiSkill3 has none; a per-task table (``INSTRUCTIONS``) gives one, overridable by ``instruction``
  (one text for every episode) or ``instructions`` (a JSON/YAML file env id -> text). RLDS carries its own.
* A camera whose pose changes during the episode is marked ``wrist`` (ManiSkill's hand camera moves with the TCP).
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from .. import geometry
from ..episode import Camera, Episode
from ..errors import E2DataError, EpisodeError
from .base import Converter, Item

RLDS_NAME = "maniskill_dataset_converted_externally_to_rlds"
# RLDS camera -> (rgb feature, depth feature, prefix of its calibration features)
RLDS_CAMERAS = {"main_camera": ("image", "depth", "main_camera"), "wrist_camera": ("wrist_image", "wrist_depth", "wrist_camera")}
RLDS_DEPTH_SCALE = 2.0 ** 10  # uint16 / 2**10 = metres (catalogue: "Divide the depth value by 2**10")
DEFAULT_FPS = 20.0  # ManiSkill tabletop tasks control at 20 Hz
POSE_SOURCES = ("check", "extrinsic_cv", "cam2world_gl")
JPEG_MAGIC = b"\xff\xd8\xff"

# Instructions written for e2data (ManiSkill has no language of its own); keyed by env id without "-vN".
INSTRUCTIONS = {
    "PickCube": "pick up the red cube and move it to the goal position",
    "LiftCube": "lift the red cube up",
    "PushCube": "push the cube to the goal region",
    "PullCube": "pull the cube back to the goal region",
    "StackCube": "stack the red cube on top of the green cube",
    "StackPyramid": "stack the three cubes into a pyramid",
    "PegInsertionSide": "insert the peg into the hole in the box from the side",
    "PlugCharger": "plug the charger into the socket on the wall",
    "LiftPegUpright": "lift the peg and stand it upright",
    "PokeCube": "use the peg to poke the cube to the goal",
    "PullCubeTool": "use the tool to pull the cube closer",
    "PlaceSphere": "place the sphere into the bin",
    "RollBall": "roll the ball to the goal region",
    "PushT": "push the T-shaped block onto the target outline",
    "DrawTriangle": "draw a triangle on the canvas",
    "AssemblingKits": "insert the object into its slot in the kit",
    "PickSingleYCB": "pick up the object and move it to the goal position",
    "PickSingleEGAD": "pick up the object and move it to the goal position",
    "PickClutterYCB": "pick the marked object out of the clutter",
    "TurnFaucet": "turn the faucet handle",
    "OpenCabinetDrawer": "open the cabinet drawer",
    "OpenCabinetDoor": "open the cabinet door",
}


def instruction_for(env_id: str) -> str:
    """The table's instruction for an env id (``PickCube-v1`` -> its entry), else words from the CamelCase name."""
    base = re.sub(r"-v\d+$", "", env_id or "")
    if base in INSTRUCTIONS:
        return INSTRUCTIONS[base]
    words = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", " ", base).replace("_", " ").lower().strip()
    return words or "do the task"


# ----------------------------------------------------------------------------------------- shared conversions
def tcp_to_pose(tcp: np.ndarray) -> np.ndarray:
    """(T,7) ``[x,y,z,qw,qx,qy,qz]`` (metres, wxyz) -> (T,4,4) ``T_world_tcp``."""
    tcp = np.asarray(tcp, dtype=np.float64)
    return geometry.pose_from_pos_quat_wxyz(tcp[:, :3], tcp[:, 3:7])


def finger_openness(fingers: np.ndarray, gripper_max: float) -> np.ndarray:
    """(T,2) finger joint positions (metres) -> openness in [0 closed, 1 open] = clip(sum / gripper_max)."""
    return np.clip(np.asarray(fingers, dtype=np.float64).sum(axis=-1) / gripper_max, 0.0, 1.0)


def gripper_action_openness(a: np.ndarray, eid: str, field: str) -> np.ndarray:
    """Normalised gripper action (-1 close .. +1 open) -> commanded openness (a + 1) / 2."""
    a = np.asarray(a, dtype=np.float64)
    if a.size and (not np.all(np.isfinite(a)) or a.min() < -1.001 or a.max() > 1.001):
        raise EpisodeError(eid, field, f"a normalised gripper action in [-1 close, +1 open] (or disable the commanded "
                                       f"gripper with --no-gripper-cmd), got [{np.nanmin(a):.3f}, {np.nanmax(a):.3f}]")
    return np.clip((a + 1.0) / 2.0, 0.0, 1.0)


def pose_disagreement(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Max translation (m) and rotation (rad) difference between two (T,4,4) pose sequences."""
    dt = float(np.abs(T_a[:, :3, 3] - T_b[:, :3, 3]).max()) if len(T_a) else 0.0
    dr = float(geometry.rotation_angle(T_a[:, :3, :3], T_b[:, :3, :3]).max()) if len(T_a) else 0.0
    return dt, dr


def camera_poses(eid: str, field: str, extrinsic_cv, cam2world_gl, pose_source: str, tol_m: float, tol_rad: float
                 ) -> tuple[np.ndarray, dict, list[str]]:
    """``T_world_cam`` (T,4,4) OpenCV axes from ManiSkill's camera parameters, its provenance and warnings.

    ``extrinsic_cv`` (T,3,4)/(T,4,4) world -> camera OpenCV; ``cam2world_gl`` (T,4,4) camera -> world OpenGL.
    """
    from_cv = None if extrinsic_cv is None else geometry.world_to_cam_to_cam_to_world(np.asarray(extrinsic_cv, dtype=np.float64))
    from_gl = None if cam2world_gl is None else geometry.opengl_to_opencv(np.asarray(cam2world_gl, dtype=np.float64))
    warns: list[str] = []
    if from_cv is None and from_gl is None:
        raise EpisodeError(eid, f"{field}/extrinsic_cv", "a camera pose (extrinsic_cv or cam2world_gl)")
    if from_cv is not None and from_gl is not None:
        dt, dr = pose_disagreement(from_cv, from_gl)
        agree = dt <= tol_m and dr <= tol_rad
        calib = {"pose": "inverse of extrinsic_cv (world->camera, OpenCV)" if pose_source != "cam2world_gl"
                 else "cam2world_gl (camera->world, OpenGL) @ diag(1,-1,-1,1)",
                 "pose_check": f"extrinsic_cv and cam2world_gl {'agree' if agree else 'DISAGREE'}: "
                               f"max {dt:.2e} m, {dr:.2e} rad (tolerance {tol_m:g} m, {tol_rad:g} rad)"}
        if not agree:
            if pose_source == "check":
                raise EpisodeError(eid, f"{field}/cam2world_gl",
                                   f"to agree with inv(extrinsic_cv) after the OpenGL->OpenCV axis change within {tol_m:g} m "
                                   f"and {tol_rad:g} rad, got {dt:.3g} m, {dr:.3g} rad (pass --pose-source extrinsic_cv "
                                   f"or cam2world_gl to choose one)")
            msg = f"{field}: extrinsic_cv and cam2world_gl disagree by {dt:.3g} m, {dr:.3g} rad; used {pose_source}"
            warns.append(msg)
            calib["warning"] = msg
        T = from_gl if pose_source == "cam2world_gl" else from_cv
        return T, calib, warns
    if from_cv is not None:
        return from_cv, {"pose": "inverse of extrinsic_cv (world->camera, OpenCV); no cam2world_gl to cross-check"}, warns
    return from_gl, {"pose": "cam2world_gl (camera->world, OpenGL) @ diag(1,-1,-1,1); no extrinsic_cv to cross-check"}, warns


def _is_moving(T: np.ndarray, tol: float = 1e-5) -> bool:
    return bool(len(T) > 1 and np.abs(T - T[:1]).max() > tol)


def _load_instruction_table(path: str | None) -> dict[str, str]:
    if not path:
        return {}
    p = Path(path)
    if not p.is_file():
        raise E2DataError(f"--instructions {path}: file not found (expected JSON or YAML mapping env id -> instruction)")
    text = p.read_text()
    try:
        if p.suffix in (".yaml", ".yml"):
            import yaml

            table = yaml.safe_load(text)
        else:
            table = json.loads(text)
    except Exception as exc:
        raise E2DataError(f"--instructions {path}: could not parse ({exc})") from None
    if not isinstance(table, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in table.items()):
        raise E2DataError(f"--instructions {path}: expected a mapping env id -> instruction text")
    return table


# ----------------------------------------------------------------------------------------- the converter
class ManiskillConverter(Converter):
    """ManiSkill3 trajectories (a ``.h5`` with its ``.json`` beside it, or a folder of them, searched recursively)
    or the RLDS form (its TFDS builder folder ``.../maniskill_dataset_converted_externally_to_rlds[/0.1.0]``).

    Options: cameras (names to keep; default all), instruction / instructions (language override), fps
    (timestamps; default the JSON's control_freq or 20 Hz), pose_source ('check' | 'extrinsic_cv' |
    'cam2world_gl'), pose_tol_m, pose_tol_rad, gripper_max (metres, both fingers open), gripper_cmd (bool),
    depth (bool), split (RLDS split, 'train').
    """

    name = "maniskill"

    def __init__(self, input: str = "", cameras=None, instruction: str | None = None, instructions: str | None = None,
                 fps: float | None = None, pose_source: str = "check", pose_tol_m: float = 1e-3, pose_tol_rad: float = 1e-3,
                 gripper_max: float = 0.08, gripper_cmd: bool = True, depth: bool = True, split: str = "train", **kw):
        if not input:
            raise E2DataError("--input: expected a ManiSkill trajectory .h5, a folder of them, or the RLDS builder folder")
        path = Path(input)
        if not path.exists():
            raise E2DataError(f"--input {input}: not found")
        if pose_source not in POSE_SOURCES:
            raise E2DataError(f"--pose-source {pose_source!r}: expected one of {', '.join(POSE_SOURCES)}")
        if gripper_max <= 0 or (fps is not None and fps <= 0) or pose_tol_m < 0 or pose_tol_rad < 0:
            raise E2DataError("--gripper-max and --fps must be > 0, tolerances >= 0")
        cams = list(cameras) if cameras else None
        super().__init__(input=str(path.resolve()), cameras=cams, instruction=instruction or None,
                         instructions=str(Path(instructions).resolve()) if instructions else None,
                         fps=None if fps is None else float(fps), pose_source=pose_source, pose_tol_m=float(pose_tol_m),
                         pose_tol_rad=float(pose_tol_rad), gripper_max=float(gripper_max), gripper_cmd=bool(gripper_cmd),
                         depth=bool(depth), split=split)
        self._table = _load_instruction_table(instructions)
        self._rlds_dir = _find_rlds_dir(path)
        self.format = "rlds" if self._rlds_dir is not None else "h5"
        self._builder = None

    # ------------------------------------------------------------------ language
    def _language(self, env_id: str, source_text: str | None = None) -> tuple[list[str], str]:
        o = self.options
        if o["instruction"]:
            return [o["instruction"]], "option --instruction"
        if env_id in self._table or re.sub(r"-v\d+$", "", env_id) in self._table:
            return [self._table.get(env_id) or self._table[re.sub(r"-v\d+$", "", env_id)]], "option --instructions"
        if source_text:
            return [source_text], "source"
        return [instruction_for(env_id)], "e2data per-task table"

    # ------------------------------------------------------------------ listing
    def items(self) -> list[Item]:
        return self._rlds_items() if self.format == "rlds" else self._h5_items()

    def _h5_items(self) -> list[Item]:
        root = Path(self.options["input"])
        files = [root] if root.is_file() else sorted(root.rglob("*.h5"))
        if root.is_file() and root.suffix not in (".h5", ".hdf5"):
            raise E2DataError(f"--input {root}: expected a ManiSkill trajectory .h5 (with its .json beside it)")
        if not files:
            raise E2DataError(f"--input {root}: no ManiSkill trajectory .h5 files found (and no RLDS dataset_info.json)")
        out: list[Item] = []
        for f in files:
            meta = _read_json(f)
            rel = f.name if root.is_file() else str(f.relative_to(root))
            env_info = meta.get("env_info") or {}
            for ep in meta["episodes"]:
                if not isinstance(ep, dict) or "episode_id" not in ep:
                    raise E2DataError(f"{f.with_suffix('.json')}: every entry of 'episodes' needs an 'episode_id'")
                key = f"{rel}/traj_{ep['episode_id']}"
                out.append(Item(key=key, ordinal=len(out), payload=(str(f), ep, env_info, meta.get("source_type"))))
        return out

    def _rlds_items(self) -> list[Item]:
        b = self._get_builder()
        split = self.options["split"]
        if split not in b.info.splits:
            raise E2DataError(f"--split {split!r}: the RLDS dataset has splits {', '.join(b.info.splits)}")
        n = b.info.splits[split].num_examples
        return [Item(key=f"{split}/{i:06d}", ordinal=i, payload=i) for i in range(n)]

    def _get_builder(self):
        if self._builder is None:
            import tensorflow_datasets as tfds

            self._builder = tfds.builder_from_directory(str(self._rlds_dir))
        return self._builder

    # ------------------------------------------------------------------ converting
    def convert(self, item: Item) -> Episode:
        if self.format == "rlds":
            raise NotImplementedError("RLDS episodes are read sequentially through episodes()")
        return self._convert_h5(item)

    def episodes(self, items: Iterable[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        if self.format == "h5":
            yield from super().episodes(items)
            return
        yield from self._rlds_episodes(list(items))

    # ------------------------------------------------------------------ ManiSkill3 h5
    def _convert_h5(self, item: Item) -> Episode:
        import h5py

        path, ep_meta, env_info, source_type = item.payload
        o = self.options
        env_id = str(env_info.get("env_id", ""))
        eid = f"maniskill:{item.key}"
        with h5py.File(path, "r") as f:
            gname = f"traj_{ep_meta['episode_id']}"
            if gname not in f:
                raise EpisodeError(eid, gname, f"a trajectory group {gname} in {Path(path).name} (listed in the .json)")
            g = f[gname]
            if "obs" not in g:
                raise EpisodeError(eid, f"{gname}/obs", "recorded observations (obs_mode rgb / rgbd / sensor_data; "
                                                        "obs_mode 'none' has no images: replay with -o rgbd)")
            obs = g["obs"]
            T = _num_actions(g, eid, gname)
            need = T + 1

            def read(name, tail_ndim=None):
                if name not in obs:
                    raise EpisodeError(eid, f"{gname}/obs/{name}", "present (ManiSkill3 RecordEpisode layout)")
                a = obs[name]
                if a.shape[0] != need:
                    raise EpisodeError(eid, f"{gname}/obs/{name}", f"T+1 = {need} rows (one observation more than the "
                                                                   f"{T} actions), got {a.shape[0]}")
                return np.asarray(a[:T])  # drop the observation after the last action

            tcp = read("extra/tcp_pose")
            if tcp.shape[1:] != (7,):
                raise EpisodeError(eid, f"{gname}/obs/extra/tcp_pose", f"(T+1, 7) [x,y,z,qw,qx,qy,qz], got {tcp.shape}")
            ee = tcp_to_pose(tcp)
            qpos = read("agent/qpos")
            if qpos.ndim != 2 or qpos.shape[1] < 2:
                raise EpisodeError(eid, f"{gname}/obs/agent/qpos", f"(T+1, nq) with the two finger joints last, got {qpos.shape}")
            gripper = finger_openness(qpos[:, -2:], o["gripper_max"])
            data_grp, param_grp = _first_present(obs, ("sensor_data", "image")), _first_present(obs, ("sensor_param", "camera_param"))
            if data_grp is None or param_grp is None:
                raise EpisodeError(eid, f"{gname}/obs/sensor_data", "camera images and sensor_param (record with obs_mode rgb or rgbd)")
            names = [c for c in obs[data_grp].keys() if c in obs[param_grp]]
            names = self._select_cameras(names, eid, f"{gname}/obs/{data_grp}")
            cams, warns = {}, []
            for c in names:
                dpath, ppath = f"{data_grp}/{c}", f"{param_grp}/{c}"
                if "rgb" not in obs[dpath]:
                    raise EpisodeError(eid, f"{gname}/obs/{dpath}/rgb", "RGB frames (T+1, H, W, 3) uint8")
                rgb = read(f"{dpath}/rgb")
                if rgb.ndim != 4 or rgb.shape[-1] not in (3, 4) or rgb.dtype != np.uint8:
                    raise EpisodeError(eid, f"{gname}/obs/{dpath}/rgb", f"(T+1, H, W, 3) uint8, got {rgb.dtype} {rgb.shape}")
                rgb = np.ascontiguousarray(rgb[..., :3])
                H, W = rgb.shape[1:3]
                K = _read_K(obs, f"{ppath}/intrinsic_cv", need, T, eid, gname)
                extr = read(f"{ppath}/extrinsic_cv") if "extrinsic_cv" in obs[ppath] else None
                c2w = read(f"{ppath}/cam2world_gl") if "cam2world_gl" in obs[ppath] else None
                pose, calib, w = camera_poses(eid, f"{gname}/obs/{ppath}", extr, c2w, o["pose_source"], o["pose_tol_m"], o["pose_tol_rad"])
                warns += w
                calib["K"] = "intrinsic_cv per step"
                depth = None
                if o["depth"] and "depth" in obs[dpath]:
                    d = read(f"{dpath}/depth")
                    d = d[..., 0] if d.ndim == 4 else d
                    if d.shape != (T, H, W):
                        raise EpisodeError(eid, f"{gname}/obs/{dpath}/depth", f"(T+1, {H}, {W}, 1), got {d.shape}")
                    if np.issubdtype(d.dtype, np.integer):
                        depth = (np.clip(d.astype(np.float32), 0, None) / 1000.0).astype(np.float32)  # mm -> m
                        calib["depth"] = f"{d.dtype} millimetres -> metres"
                    else:
                        depth = np.clip(d.astype(np.float32), 0, None)
                        calib["depth"] = "float metres (ManiSkill2 layout)"
                moving = _is_moving(pose)
                cams[c] = Camera(K=K, T_base_cam=pose, rgb=rgb, wrist=moving, depth=depth, calibration=calib)
            gripper_cmd = None
            if o["gripper_cmd"]:
                acts = g["actions"]
                if isinstance(acts, h5py.Dataset) and acts.ndim == 2 and acts.shape[1] >= 1:
                    gripper_cmd = gripper_action_openness(np.asarray(acts[:, -1]), eid, f"{gname}/actions[:, -1]")
            success = ep_meta.get("success")
            if success is None and "success" in g:
                success = bool(np.asarray(g["success"])[-1])
        for w in warns:
            warnings.warn(f"{eid}: {w}", stacklevel=2)
        kwargs = env_info.get("env_kwargs") or {}
        fps = o["fps"] or float((kwargs.get("sim_config") or {}).get("control_freq") or DEFAULT_FPS)
        language, lang_src = self._language(env_id)
        reset = ep_meta.get("reset_kwargs") or {}
        meta = {"format": "maniskill3-h5", "file": path, "trajectory": f"traj_{ep_meta['episode_id']}", "env_id": env_id,
                "control_mode": ep_meta.get("control_mode") or kwargs.get("control_mode"), "obs_mode": kwargs.get("obs_mode"),
                "sim_backend": kwargs.get("sim_backend"), "episode_seed": ep_meta.get("episode_seed", reset.get("seed")),
                "reset_kwargs": reset, "elapsed_steps": ep_meta.get("elapsed_steps"), "source_type": source_type,
                "fps": fps, "frame": "ManiSkill world", "alignment": "obs[t] with actions[t]; the last of T+1 observations dropped",
                "gripper": f"clip((qpos[-2] + qpos[-1]) / {o['gripper_max']:g} m)", "language_source": lang_src,
                "warnings": warns}
        return Episode(source="maniskill", source_id=f"{Path(path).stem}/traj_{ep_meta['episode_id']}", ee_pose=ee,
                       gripper=gripper, gripper_cmd=gripper_cmd, timestamps=np.arange(T) / fps, cameras=cams,
                       language=language, task=env_id, robot=str(kwargs.get("robot_uids", "panda")),
                       success=None if success is None else bool(success),
                       joints=qpos[:, :-2].astype(np.float64) if qpos.shape[1] > 2 else None, metadata=meta)

    def _select_cameras(self, names: list[str], eid: str, field: str) -> list[str]:
        want = self.options["cameras"]
        if not names:
            raise EpisodeError(eid, field, "at least one camera with both images and sensor parameters")
        if want is None:
            return names
        missing = [c for c in want if c not in names]
        if missing:
            raise EpisodeError(eid, f"{field}/{missing[0]}", f"a camera of this episode: {', '.join(names)}")
        return list(want)

    # ------------------------------------------------------------------ RLDS
    def _rlds_episodes(self, items: list[Item]) -> Iterator[tuple[Item, Episode | Exception]]:
        import tensorflow_datasets as tfds

        b = self._get_builder()
        feats = b.info.features["steps"]["observation"]
        skip = {k: tfds.decode.SkipDecoding() for k in ("image", "wrist_image") if k in feats}
        if not self.options["depth"]:
            skip.update({k: tfds.decode.SkipDecoding() for k in ("depth", "wrist_depth") if k in feats})
        decoders = {"steps": {"observation": skip}}
        for a, b_, run in _contiguous_runs(items):
            ds = b.as_dataset(split=f"{self.options['split']}[{a}:{b_}]", decoders=decoders, shuffle_files=False)
            it = iter(tfds.as_numpy(ds))
            for item in run:
                try:
                    raw = next(it)
                except StopIteration:
                    yield item, EpisodeError(f"maniskill:{item.key}", "episode", "present in the RLDS split")
                    continue
                try:
                    yield item, self._convert_rlds(item, raw, feats)
                except E2DataError as exc:
                    yield item, exc
                except Exception as exc:  # reported per episode by the pipeline
                    yield item, exc

    def _convert_rlds(self, item: Item, raw: dict, feats) -> Episode:
        o = self.options
        eid = f"maniskill:{item.key}"
        steps = _stack_steps(raw["steps"])
        md = raw.get("episode_metadata", {})
        ep_name = _text(md.get("episode_id", b"")) or item.key
        env_id = ep_name.split("_traj_")[0] if "_traj_" in ep_name else ""
        obs = steps["observation"]
        T = len(steps["action"])
        if T < 1:
            raise EpisodeError(eid, "steps", "at least one step")
        if "tcp_pose" not in obs:
            raise EpisodeError(eid, "steps/observation/tcp_pose", "present ([x,y,z,qw,qx,qy,qz] per step)")
        ee = tcp_to_pose(obs["tcp_pose"])
        state = np.asarray(obs["state"], dtype=np.float64)
        if state.shape[1:] != (18,):
            raise EpisodeError(eid, "steps/observation/state", f"(T, 18) [7 joints, 2 fingers, 7+2 velocities], got {state.shape}")
        gripper = finger_openness(state[:, 7:9], o["gripper_max"])
        cams, warns = {}, []
        avail = [c for c, (img, _, pre) in RLDS_CAMERAS.items() if img in obs and f"{pre}_intrinsic_cv" in obs]
        for c in self._select_cameras(avail, eid, "steps/observation"):
            img_key, depth_key, pre = RLDS_CAMERAS[c]
            frames = [bytes(x) for x in obs[img_key]]
            shape = feats[img_key].shape
            H, W = int(shape[0]), int(shape[1])
            K = np.asarray(obs[f"{pre}_intrinsic_cv"], dtype=np.float64)
            pose, calib, w = camera_poses(eid, f"steps/observation/{pre}", obs.get(f"{pre}_extrinsic_cv"),
                                          obs.get(f"{pre}_cam2world_gl"), o["pose_source"], o["pose_tol_m"], o["pose_tol_rad"])
            warns += w
            calib["K"] = f"{pre}_intrinsic_cv per step"
            if all(fr[:3] == JPEG_MAGIC for fr in frames):
                from ..images import decode

                h0, w0 = decode(frames[0]).shape[:2]
                if (h0, w0) != (H, W):
                    raise EpisodeError(eid, f"steps/observation/{img_key}", f"{W}x{H} frames (the feature shape), got {w0}x{h0}")
                cam_kw = dict(jpeg=frames, width=W, height=H)
                calib["frames"] = "source JPEG bytes kept"
            else:
                from ..images import decode

                rgb = np.stack([decode(fr) for fr in frames])
                cam_kw = dict(rgb=rgb)
                calib["frames"] = "source PNG decoded"
            depth = None
            if o["depth"] and depth_key in obs:
                d = np.asarray(obs[depth_key])
                d = d[..., 0] if d.ndim == 4 else d
                depth = (d.astype(np.float32) / RLDS_DEPTH_SCALE).astype(np.float32)
                calib["depth"] = "uint16 / 2**10 -> metres"
            cams[c] = Camera(K=K, T_base_cam=pose, wrist=c == "wrist_camera" or _is_moving(pose), depth=depth,
                             calibration=calib, **cam_kw)
        gripper_cmd = None
        if o["gripper_cmd"] and T > 0:
            a = np.asarray(steps["action"], dtype=np.float64)[:, -1]
            if T > 1:
                a = a.copy()
                a[-1] = a[-2]  # the last RLDS step carries a zero placeholder action
            gripper_cmd = gripper_action_openness(a, eid, "steps/action[:, -1]")
        for w in warns:
            warnings.warn(f"{eid}: {w}", stacklevel=2)
        lang_src_text = _text(steps["language_instruction"][0]) if "language_instruction" in steps else ""
        language, lang_src = self._language(env_id, lang_src_text)
        fps = o["fps"] or DEFAULT_FPS
        reward = np.asarray(steps.get("reward", np.zeros(T)))
        meta = {"format": "rlds", "dataset": str(self._rlds_dir), "episode_id": ep_name, "file_path": _text(md.get("file_path", b"")),
                "env_id": env_id, "fps": fps, "frame": "ManiSkill world",
                "alignment": "all RLDS steps kept (the last carries a zero action)",
                "base_pose_step0": np.asarray(obs["base_pose"][0]).tolist() if "base_pose" in obs else None,
                "gripper": f"clip((state[7] + state[8]) / {o['gripper_max']:g} m)", "language_source": lang_src,
                "success_source": "reward on the last step (1 for demos)", "warnings": warns}
        return Episode(source="maniskill", source_id=ep_name, ee_pose=ee, gripper=gripper, gripper_cmd=gripper_cmd,
                       timestamps=np.arange(T) / fps, cameras=cams, language=language, task=env_id, robot="panda",
                       success=bool(reward[-1] > 0), joints=state[:, :7], metadata=meta)


# ----------------------------------------------------------------------------------------- helpers
def _find_rlds_dir(path: Path) -> Path | None:
    """The TFDS builder folder (holding dataset_info.json): ``path`` itself, its newest version folder, or the
    dataset inside a TFDS ``data_dir``."""
    if path.is_file():
        return None
    if (path / "dataset_info.json").is_file():
        return path
    if (path / RLDS_NAME).is_dir():  # a TFDS data_dir holding the dataset
        return _find_rlds_dir(path / RLDS_NAME)
    versions = [d for d in path.iterdir() if d.is_dir() and (d / "dataset_info.json").is_file()]
    if not versions:
        return None

    def vkey(d: Path):
        try:
            return tuple(int(x) for x in d.name.split("."))
        except ValueError:
            return (-1,)

    return max(versions, key=vkey)


def _read_json(h5: Path) -> dict:
    js = h5.with_suffix(".json")
    if not js.is_file():
        raise E2DataError(f"{h5}: expected its episode list {js.name} beside it (ManiSkill RecordEpisode writes both)")
    try:
        meta = json.loads(js.read_text())
    except json.JSONDecodeError as exc:
        raise E2DataError(f"{js}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("episodes"), list):
        raise E2DataError(f"{js}: expected a JSON object with an 'episodes' list (ManiSkill trajectory metadata)")
    return meta


def _num_actions(g, eid: str, gname: str) -> int:
    import h5py

    if "actions" not in g:
        raise EpisodeError(eid, f"{gname}/actions", "the T actions of the trajectory")
    a = g["actions"]
    if isinstance(a, h5py.Group):  # dict action spaces: every leaf has T rows
        leaves = []
        a.visititems(lambda n, o: leaves.append(o) if isinstance(o, h5py.Dataset) else None)
        if not leaves:
            raise EpisodeError(eid, f"{gname}/actions", "at least one action array")
        T = leaves[0].shape[0]
    else:
        T = a.shape[0]
    if T < 1:
        raise EpisodeError(eid, f"{gname}/actions", "at least one action")
    return int(T)


def _first_present(group, names):
    for n in names:
        if n in group:
            return n
    return None


def _read_K(obs, name: str, need: int, T: int, eid: str, gname: str) -> np.ndarray:
    if name not in obs:
        raise EpisodeError(eid, f"{gname}/obs/{name}", "the camera intrinsics (T+1, 3, 3)")
    K = np.asarray(obs[name], dtype=np.float64)
    if K.shape == (3, 3):
        return K
    if K.shape != (need, 3, 3):
        raise EpisodeError(eid, f"{gname}/obs/{name}", f"(T+1 = {need}, 3, 3), got {K.shape}")
    return K[:T]


def _contiguous_runs(items: list[Item]):
    """Group items by consecutive ordinals -> (start, stop, items) for RLDS split slicing."""
    items = sorted(items, key=lambda it: it.ordinal)
    run: list[Item] = []
    for it in items:
        if run and it.ordinal != run[-1].ordinal + 1:
            yield run[0].ordinal, run[-1].ordinal + 1, run
            run = []
        run.append(it)
    if run:
        yield run[0].ordinal, run[-1].ordinal + 1, run


def _stack_steps(steps) -> dict[str, Any]:
    """An RLDS steps dataset (iterable of nested dicts) -> nested dict of per-step lists / arrays."""
    rows = list(steps)
    if not rows:
        return {"action": np.zeros((0, 7))}

    def stack(keys_path, sample):
        if isinstance(sample, dict):
            return {k: stack(keys_path + (k,), v) for k, v in sample.items()}
        vals = []
        for r in rows:
            v = r
            for k in keys_path:
                v = v[k]
            vals.append(v)
        if isinstance(sample, (bytes, str)):
            return vals
        return np.stack([np.asarray(v) for v in vals])

    return stack((), rows[0])


def _text(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.shape == ():
        return _text(v.item())
    return str(v) if v is not None else ""
