"""ManiSkill conventions shared by its two forms (``maniskill_h5``: ManiSkill3 ``RecordEpisode`` h5 + json;
``maniskill_rlds``: the Open-X RLDS form), and the options both forms take.

Facts (ManiSkill3's ``RecordEpisode`` and sensor documentation, the ManiSkill2 RLDS builder of
``maniskill_dataset_converted_externally_to_rlds`` and its TFDS catalogue page; docs/sources/maniskill.md and
docs/sources.md list them with their sources):

* Frame: the simulator world is the base frame (as in the seed paper's own conversion). ``tcp_pose`` is
  ``[x, y, z, qw, qx, qy, qz]`` (metres, quaternion **wxyz**) of the tool centre point in the world.
* ``extrinsic_cv`` is **world -> camera** in OpenCV axes, (3,4) in ManiSkill3 (4,4 accepted) -> ``T_world_cam``
  = its inverse. ``cam2world_gl`` is **camera -> world** in OpenGL axes (y up, looking along -z) -> right-multiply
  ``diag(1,-1,-1,1)``. When both are present they must agree (``pose_tol_m`` / ``pose_tol_rad``); a disagreement
  is an :class:`EpisodeError` unless ``pose_source`` names the one to trust (then it is recorded as a warning in
  the camera's ``calibration`` and the episode's warnings).
* ``intrinsic_cv`` is K per step at the image size.
* Gripper openness from the two finger joints (metres): ``clip(sum / gripper_max, 0, 1)`` with ``gripper_max``
  = 0.08 m (Panda: 0.04 m per finger). Commanded openness from the last action dimension, normalised
  ``-1 close .. +1 open`` -> ``(a + 1) / 2``.
* Language: ManiSkill3 has none; a per-task table (``INSTRUCTIONS``) gives one, overridable by ``instruction``
  (one text for every episode) or ``instructions`` (a JSON/YAML file env id -> text). RLDS carries its own.
* A camera whose pose changes during the episode is marked ``wrist`` (ManiSkill's hand camera moves with the TCP).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from .. import geometry
from ..errors import E2DataError, EpisodeError
from .base import Converter
from .maniskill_options import ManiskillOptions
from .spec_vocabulary import load_yaml, read_text

DEFAULT_FPS = 20.0  # ManiSkill tabletop tasks control at 20 Hz
POSE_SOURCES = ("check", "extrinsic_cv", "cam2world_gl")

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


# ----------------------------------------------------------------------------------------- conventions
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
        raise EpisodeError(
            eid,
            field,
            f"a normalised gripper action in [-1 close, +1 open] (or disable the commanded "
            f"gripper with --no-gripper-cmd), got [{np.nanmin(a):.3f}, {np.nanmax(a):.3f}]",
        )
    return np.clip((a + 1.0) / 2.0, 0.0, 1.0)


def pose_disagreement(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Max translation (m) and rotation (rad) difference between two (T,4,4) pose sequences."""
    dt = float(np.abs(T_a[:, :3, 3] - T_b[:, :3, 3]).max()) if len(T_a) else 0.0
    dr = float(geometry.rotation_angle(T_a[:, :3, :3], T_b[:, :3, :3]).max()) if len(T_a) else 0.0
    return dt, dr


def camera_poses(
    eid: str, field: str, extrinsic_cv, cam2world_gl, pose_source: str, tol_m: float, tol_rad: float
) -> tuple[np.ndarray, dict, list[str]]:
    """``T_world_cam`` (T,4,4) OpenCV axes from ManiSkill's camera parameters, its provenance and warnings.

    ``extrinsic_cv`` (T,3,4)/(T,4,4) world -> camera OpenCV; ``cam2world_gl`` (T,4,4) camera -> world OpenGL.
    """
    from_cv = (
        None
        if extrinsic_cv is None
        else geometry.world_to_cam_to_cam_to_world(np.asarray(extrinsic_cv, dtype=np.float64))
    )
    from_gl = None if cam2world_gl is None else geometry.opengl_to_opencv(np.asarray(cam2world_gl, dtype=np.float64))
    warns: list[str] = []
    if from_cv is None and from_gl is None:
        raise EpisodeError(eid, f"{field}/extrinsic_cv", "a camera pose (extrinsic_cv or cam2world_gl)")
    if from_cv is not None and from_gl is not None:
        dt, dr = pose_disagreement(from_cv, from_gl)
        agree = dt <= tol_m and dr <= tol_rad
        calib = {
            "pose": "inverse of extrinsic_cv (world->camera, OpenCV)"
            if pose_source != "cam2world_gl"
            else "cam2world_gl (camera->world, OpenGL) @ diag(1,-1,-1,1)",
            "pose_check": f"extrinsic_cv and cam2world_gl {'agree' if agree else 'DISAGREE'}: "
            f"max {dt:.2e} m, {dr:.2e} rad (tolerance {tol_m:g} m, {tol_rad:g} rad)",
        }
        if not agree:
            if pose_source == "check":
                raise EpisodeError(
                    eid,
                    f"{field}/cam2world_gl",
                    f"to agree with inv(extrinsic_cv) after the OpenGL->OpenCV axis change within {tol_m:g} m "
                    f"and {tol_rad:g} rad, got {dt:.3g} m, {dr:.3g} rad (pass --pose-source extrinsic_cv "
                    f"or cam2world_gl to choose one)",
                )
            msg = f"{field}: extrinsic_cv and cam2world_gl disagree by {dt:.3g} m, {dr:.3g} rad; used {pose_source}"
            warns.append(msg)
            calib["warning"] = msg
        T = from_gl if pose_source == "cam2world_gl" else from_cv
        return T, calib, warns
    if from_cv is not None:
        return (
            from_cv,
            {"pose": "inverse of extrinsic_cv (world->camera, OpenCV); no cam2world_gl to cross-check"},
            warns,
        )
    return (
        from_gl,
        {"pose": "cam2world_gl (camera->world, OpenGL) @ diag(1,-1,-1,1); no extrinsic_cv to cross-check"},
        warns,
    )


def is_moving(T: np.ndarray, tol: float = 1e-5) -> bool:
    return bool(len(T) > 1 and np.abs(T - T[:1]).max() > tol)


def load_instruction_table(path: str | None) -> dict[str, str]:
    if not path:
        return {}
    p = Path(path)
    if not p.is_file():
        raise E2DataError(
            f"--instructions {path}: file not found (expected JSON or YAML mapping env id -> instruction)"
        )
    text = read_text(p, f"--instructions {path}")
    try:
        table = load_yaml(text, f"--instructions {path}") if p.suffix in (".yaml", ".yml") else json.loads(text)
    except json.JSONDecodeError as exc:
        raise E2DataError(f"--instructions {path}: could not parse ({exc})") from None
    if not isinstance(table, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in table.items()):
        raise E2DataError(f"--instructions {path}: expected a mapping env id -> instruction text")
    return table


# ----------------------------------------------------------------------------------------- options
class ManiskillBase(Converter):
    """The options and language rule both ManiSkill forms share (and so their run keys); options:
    ``ManiskillOptions``."""

    name = "maniskill"

    def __init__(self, **options):
        o = ManiskillOptions.of(options)
        if not o.input:
            raise E2DataError(
                "--input: expected a ManiSkill trajectory .h5, a folder of them, or the RLDS builder folder"
            )
        path = Path(o.input)
        if not path.exists():
            raise E2DataError(f"--input {o.input}: not found")
        if o.pose_source not in POSE_SOURCES:
            raise E2DataError(f"--pose-source {o.pose_source!r}: expected one of {', '.join(POSE_SOURCES)}")
        if o.gripper_max <= 0 or (o.fps is not None and o.fps <= 0) or o.pose_tol_m < 0 or o.pose_tol_rad < 0:
            raise E2DataError("--gripper-max and --control-freq must be > 0, tolerances >= 0")
        cams = list(o.cameras) if o.cameras else None
        super().__init__(
            input=str(path.resolve()),
            cameras=cams,
            instruction=o.instruction or None,
            instructions=str(Path(o.instructions).resolve()) if o.instructions else None,
            fps=None if o.fps is None else float(o.fps),
            pose_source=o.pose_source,
            pose_tol_m=float(o.pose_tol_m),
            pose_tol_rad=float(o.pose_tol_rad),
            gripper_max=float(o.gripper_max),
            gripper_cmd=bool(o.gripper_cmd),
            depth=bool(o.depth),
            split=o.split,
        )
        self._table = load_instruction_table(o.instructions)

    def _language(self, env_id: str, source_text: str | None = None) -> tuple[list[str], str]:
        o = self.options
        if o["instruction"]:
            return [o["instruction"]], "option --instruction"
        if env_id in self._table or re.sub(r"-v\d+$", "", env_id) in self._table:
            return [self._table.get(env_id) or self._table[re.sub(r"-v\d+$", "", env_id)]], "option --instructions"
        if source_text:
            return [source_text], "source"
        return [instruction_for(env_id)], "e2data per-task table"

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
