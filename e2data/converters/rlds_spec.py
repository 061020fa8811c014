"""The spec of ``e2data convert rlds``: which RLDS features are the end-effector pose, the gripper, the
language, success and the cameras, in the vocabulary of ``convert custom`` (``spec_vocabulary``: pose
formats, units, Euler sequences, TCP offsets, gripper range and polarity, timestamps or a rate), pointed at
RLDS feature paths with optional slices (``steps/observation/state[0:6]``, ``steps/observation/state[6]``).

What the RLDS spec adds:

* ``dataset``: the TFDS dataset name the spec was written for (checked against the input's).
* ``notes``: free text stored in every episode's metadata (what could not be established, and why).
* ``language.keys``: step or episode features holding instructions (the first step's text of each, empty
  ones dropped); or ``language.value``.
* ``success.rule``: ``unknown``, ``last_reward`` (reward of the last step > 0), ``feature`` (a boolean
  episode or last-step feature ``success.key``) or ``value`` (``success.value`` for every episode).
* per camera: ``image`` (an image feature), ``mount`` (``fixed`` or ``wrist``), ``color`` (``rgb``/``bgr``),
  ``intrinsics`` (``unknown``, ``{K: 3x3}``, ``{fx, fy, cx, cy}`` at the feature's size, or ``{file: a
  camera_info YAML}``) and ``extrinsics`` (``unknown``, ``{T_base_cam: 4x4}`` for a fixed camera,
  ``{T_ee_cam: 4x4}`` for a wrist camera, ``{key: a per-step pose feature, format, ...}`` camera -> base, or
  ``{file: a camera_info YAML with the extrinsic}``). A camera with any ``unknown`` is stored uncalibrated.

Every mistake raises :class:`SpecError` naming the spec file, the key and what was expected.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import geometry
from .spec_vocabulary import (
    ANGLE_UNITS,
    POSE_KEYS,
    TIMING_KEYS,
    GripperSpec,
    PoseSpec,
    Section,
    SpecError,
    TimingSpec,
    load_yaml,
    parse_gripper_spec,
    parse_pose_spec,
    parse_timing,
    read_text,
    rigid_value,
    spec_error,
)

SPECS_DIR = Path(__file__).resolve().parent.parent / "specs" / "rlds"
SUCCESS_RULES = ("unknown", "last_reward", "feature", "value")
MOUNTS = ("fixed", "wrist")
COLORS = ("rgb", "bgr")
TOP_KEYS = (
    "spec_version",
    "dataset",
    "robot",
    "notes",
    "timestamps",
    "ee_pose",
    "ee_pose_cmd",
    "gripper",
    "gripper_cmd",
    "joints",
    "language",
    "task",
    "success",
    "cameras",
)
_KEY = re.compile(r"^(?P<path>[A-Za-z0-9_/.-]+?)(\[(?P<a>-?\d*)(?P<colon>:)?(?P<b>-?\d*)\])?$")


@dataclass(frozen=True)
class FeatureRef:
    """A feature path with an optional slice of its last axis: ``steps/observation/state[0:6]`` or ``[6]``."""

    text: str
    path: str
    index: int | slice | None = None

    @property
    def per_step(self) -> bool:
        return self.path.startswith("steps/")

    def take(self, array: np.ndarray) -> np.ndarray:
        """Apply the slice to the last axis of ``array`` (T, ...)."""
        if self.index is None:
            return array
        return array[..., self.index]


def feature_ref(text: Any, src: str, key: str) -> FeatureRef:
    if not isinstance(text, str):
        raise spec_error(src, key, "an RLDS feature path such as steps/observation/state[0:6]", text)
    m = _KEY.match(text.strip())
    if not m or not (m["path"].startswith("steps/") or m["path"].startswith("episode_metadata/")):
        raise spec_error(
            src,
            key,
            "an RLDS feature path under steps/ or episode_metadata/, optionally sliced: "
            "steps/observation/state[0:6] or steps/observation/state[6]",
            text,
        )
    if m["colon"]:
        index: int | slice | None = slice(int(m["a"]) if m["a"] else None, int(m["b"]) if m["b"] else None)
    elif m["a"]:
        index = int(m["a"])
    elif text.strip().endswith("]"):
        raise spec_error(src, key, "a slice [a:b] or an index [i]", text)
    else:
        index = None
    return FeatureRef(text=text.strip(), path=m["path"], index=index)


@dataclass
class RldsCameraSpec:
    name: str
    image: FeatureRef
    mount: str = "fixed"
    color: str = "rgb"
    K: np.ndarray | None = None  # None: unknown; else at ``K_size`` (None = the feature's size)
    K_size: tuple[int, int] | None = None
    K_source: str = "unknown"
    T_fixed: np.ndarray | None = None  # T_base_cam (fixed) or T_ee_cam (wrist)
    pose: PoseSpec | None = None  # a per-step camera -> base pose feature
    pose_ref: FeatureRef | None = None
    extrinsics_source: str = "unknown"

    @property
    def calibrated(self) -> bool:
        return self.K is not None and (self.T_fixed is not None or self.pose is not None)


@dataclass
class RldsSpec:
    path: str
    name: str
    dataset: str | None
    robot: str
    notes: str
    timing: TimingSpec
    timing_ref: FeatureRef | None
    ee_pose: PoseSpec
    ee_ref: FeatureRef
    gripper: GripperSpec
    gripper_ref: FeatureRef
    cameras: dict[str, RldsCameraSpec]
    ee_pose_cmd: PoseSpec | None = None
    ee_cmd_ref: FeatureRef | None = None
    gripper_cmd: GripperSpec | None = None
    gripper_cmd_ref: FeatureRef | None = None
    joints_ref: FeatureRef | None = None
    joints_unit: str = "rad"
    language_refs: list[FeatureRef] = field(default_factory=list)
    language_value: list[str] = field(default_factory=list)
    task_ref: FeatureRef | None = None
    success_rule: str = "unknown"
    success_ref: FeatureRef | None = None
    success_value: bool | None = None

    def feature_refs(self) -> list[FeatureRef]:
        """Every feature the spec reads (the converter parses only these)."""
        refs = [
            self.ee_ref,
            self.gripper_ref,
            self.timing_ref,
            self.ee_cmd_ref,
            self.gripper_cmd_ref,
            self.joints_ref,
            self.task_ref,
            self.success_ref,
            *self.language_refs,
        ]
        refs += [c.image for c in self.cameras.values()] + [c.pose_ref for c in self.cameras.values()]
        if self.success_rule == "last_reward":
            refs.append(FeatureRef("steps/reward", "steps/reward"))
        return [r for r in refs if r is not None]


def shipped_specs() -> list[str]:
    return sorted(p.stem for p in SPECS_DIR.glob("*.yaml"))


def resolve_spec(spec: str) -> Path:
    """A spec path, or the name of a shipped RLDS spec (``bridge``, ``fractal``, ``berkeley_autolab_ur5``)."""
    p = Path(spec)
    if p.is_file():
        return p
    shipped = SPECS_DIR / f"{p.stem}.yaml"
    if p.parent == Path(".") and shipped.is_file():
        return shipped
    raise SpecError(f"--spec {spec}: not a file, nor a shipped RLDS spec ({', '.join(shipped_specs())})")


def load_spec(path: str | Path) -> RldsSpec:
    p = Path(path)
    return parse_spec(load_yaml(read_text(p, p.name), p.name), src=p.name, path=str(p.resolve()))


def _pose(top: Section, name: str, inherit: PoseSpec | None = None) -> tuple[PoseSpec | None, FeatureRef | None]:
    sec = top.sub(name, POSE_KEYS, required=inherit is None)
    if sec is None:
        return None, None
    spec = parse_pose_spec(sec, inherit=inherit, allow_offset=inherit is None)
    return spec, feature_ref(spec.key, sec.src, sec.key("key"))


def _gripper(top: Section, name: str, required: bool) -> tuple[GripperSpec | None, FeatureRef | None]:
    sec = top.sub(name, ("key", "open", "closed"), required=required)
    if sec is None:
        return None, None
    spec = parse_gripper_spec(sec)
    return spec, feature_ref(spec.key, sec.src, sec.key("key"))


def _camera(name: str, value: Any, src: str) -> RldsCameraSpec:
    c = Section(value, src, f"cameras.{name}", ("image", "mount", "color", "intrinsics", "extrinsics"))
    cam = RldsCameraSpec(
        name=name,
        image=feature_ref(c.req("image", "the image feature, e.g. steps/observation/image"), src, c.key("image")),
        mount=c.choice("mount", MOUNTS, required=True),
        color=c.choice("color", COLORS, default="rgb"),
    )
    intr = c.req("intrinsics", "unknown, {K: 3x3}, {fx, fy, cx, cy} or {file: camera_info.yaml}")
    if intr != "unknown":
        s = Section(intr, src, c.key("intrinsics"), ("K", "fx", "fy", "cx", "cy", "width", "height", "file"))
        if s.get("file") is not None:
            cam.K_source = f"file:{s.str_('file', 'a camera_info YAML path')}"
        else:
            if s.get("K") is not None:
                K = np.asarray(s.get("K"), dtype=np.float64) if isinstance(s.get("K"), list) else None
                if K is None or K.shape != (3, 3):
                    raise spec_error(src, s.key("K"), "a 3x3 matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]", s.get("K"))
            else:
                fx, fy, cx, cy = (s.number(k, "pixels", required=True) for k in ("fx", "fy", "cx", "cy"))
                K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
            problem = geometry.pinhole_problem(K)
            if problem:
                raise spec_error(src, s.key("K"), f"{geometry.PINHOLE_EXPECTED}; {problem}")
            w, h = s.number("width", "the image width K is given at (pixels)"), s.number("height", "pixels")
            cam.K, cam.K_size, cam.K_source = K, (None if w is None or h is None else (int(w), int(h))), "spec"
    extr = c.req(
        "extrinsics", "unknown, {T_base_cam: 4x4}, {T_ee_cam: 4x4}, {key: a pose feature, format} or {file: ...}"
    )
    if extr != "unknown":
        s = Section(extr, src, c.key("extrinsics"), ("T_base_cam", "T_ee_cam", "file") + POSE_KEYS)
        want = "T_base_cam" if cam.mount == "fixed" else "T_ee_cam"
        if s.get("file") is not None:
            cam.extrinsics_source = f"file:{s.str_('file', 'a camera_info YAML path')}"
        elif s.get("key") is not None:
            cam.pose = parse_pose_spec(s, allow_offset=False)
            cam.pose_ref = feature_ref(cam.pose.key, src, s.key("key"))
            cam.extrinsics_source = f"feature {cam.pose_ref.text} (camera -> base)"
        elif s.get(want) is not None:
            T = np.asarray(s.get(want), dtype=np.float64) if isinstance(s.get(want), list) else None
            if T is None or T.shape != (4, 4):
                raise spec_error(src, s.key(want), "a 4x4 matrix (metres)", s.get(want))
            cam.T_fixed, cam.extrinsics_source = rigid_value(T, src, s.key(want)), f"spec {want}"
        else:
            raise spec_error(src, s.path, f"{want} (a {cam.mount} camera), key (a per-step pose feature) or file")
    if cam.K_source.startswith("file:") or cam.extrinsics_source.startswith("file:"):
        if cam.K_source.startswith("file:") != cam.extrinsics_source.startswith("file:"):
            raise spec_error(src, c.path, "intrinsics and extrinsics from the same file (or neither from a file)")
    return cam


def parse_spec(data: Any, src: str = "spec", path: str = "") -> RldsSpec:
    """Validate an RLDS spec mapping (as loaded from YAML) into an :class:`RldsSpec`."""
    top = Section(data, src, "", TOP_KEYS)
    if top.get("spec_version", 1) != 1:
        raise spec_error(src, "spec_version", "1", top.get("spec_version"))
    timing = parse_timing(top.sub("timestamps", TIMING_KEYS, required=True))
    ee, ee_ref = _pose(top, "ee_pose")
    ee_cmd, ee_cmd_ref = _pose(top, "ee_pose_cmd", inherit=ee)
    if ee_cmd is not None:
        ee_cmd.tcp_offset, ee_cmd.recorded = ee.tcp_offset, ee.recorded  # the commanded pose follows the measured one
    grip, grip_ref = _gripper(top, "gripper", required=True)
    grip_cmd, grip_cmd_ref = _gripper(top, "gripper_cmd", required=False)
    js = top.sub("joints", ("key", "unit"))
    lang = top.sub("language", ("keys", "value"))
    lang_keys = [] if lang is None else lang.get("keys") or []
    if not isinstance(lang_keys, list):
        raise spec_error(src, "language.keys", "a list of text features", lang_keys)
    lang_value = [] if lang is None or lang.get("value") is None else lang.get("value")
    lang_value = [lang_value] if isinstance(lang_value, str) else lang_value
    if not isinstance(lang_value, list) or not all(isinstance(v, str) for v in lang_value):
        raise spec_error(src, "language.value", "a text or a list of texts", lang_value)
    task = top.sub("task", ("key",))
    succ = top.sub("success", ("rule", "key", "value"), required=True)
    rule = succ.choice("rule", SUCCESS_RULES, required=True)
    if rule == "feature" and succ.get("key") is None:
        raise spec_error(src, "success.key", "a boolean feature (missing; needed for rule: feature)")
    if rule == "value" and not isinstance(succ.get("value"), bool):
        raise spec_error(src, "success.value", "true or false (needed for rule: value)", succ.get("value"))
    cams_raw = top.req("cameras", "a mapping camera name -> {image, mount, intrinsics, extrinsics}")
    if not isinstance(cams_raw, dict) or not cams_raw:
        raise spec_error(src, "cameras", "a non-empty mapping camera name -> {image, mount, intrinsics, extrinsics}")
    notes = top.get("notes") or ""
    if not isinstance(notes, str):
        raise spec_error(src, "notes", "text", notes)
    return RldsSpec(
        path=path,
        name=Path(path or src).stem,
        dataset=top.str_("dataset", "the TFDS dataset name"),
        robot=top.str_("robot", "the robot's name", default="unknown"),
        notes=" ".join(notes.split()),
        timing=timing,
        timing_ref=feature_ref(timing.key, src, "timestamps.key") if timing.key else None,
        ee_pose=ee,
        ee_ref=ee_ref,
        gripper=grip,
        gripper_ref=grip_ref,
        ee_pose_cmd=ee_cmd,
        ee_cmd_ref=ee_cmd_ref,
        gripper_cmd=grip_cmd,
        gripper_cmd_ref=grip_cmd_ref,
        joints_ref=feature_ref(js.req("key", "the joint positions feature"), src, "joints.key") if js else None,
        joints_unit=js.choice("unit", ANGLE_UNITS, default="rad") if js else "rad",
        language_refs=[feature_ref(k, src, f"language.keys[{i}]") for i, k in enumerate(lang_keys)],
        language_value=list(lang_value),
        task_ref=feature_ref(task.req("key", "a text feature"), src, "task.key") if task else None,
        success_rule=rule,
        success_ref=feature_ref(succ.get("key"), src, "success.key") if succ.get("key") else None,
        success_value=succ.get("value") if rule == "value" else None,
        cameras={str(n): _camera(str(n), v, src) for n, v in cams_raw.items()},
    )
