"""The spec of ``e2data convert lerobot``: which LeRobot features are the end-effector pose, the gripper, the
joints, the cameras and their geometry. Written in the vocabulary of ``convert custom`` (pose formats, units,
Euler orders, gripper ranges: ``spec_vocabulary``; camera_info calibration files: ``camera_info``), plus what
LeRobot adds:

* ``columns: [a, b]`` picks elements ``a..b-1`` of a vector feature (LeRobot packs state into one vector);
* per camera ``image`` (a video or image feature; ``{camera}`` is replaced by the camera name), ``transform``
  (``none``, ``fliplr``, ``flipud``, ``rot180``: what turns the stored frames into the camera's true image,
  which K and the extrinsics describe), ``intrinsics`` (a per-frame feature, fixed values, or a nominal
  ``fovy_deg``), ``extrinsics`` (a per-frame pose feature in the base frame, the base frame at the first step
  of a wrist camera that then follows the hand, or the end-effector frame), ``calibration`` (a camera_info
  YAML under ``--calibration``, or ``uncalibrated``);
* a camera named ``"*"`` stands for every ``observation.images.<camera>`` feature of the dataset;
* ``language``, ``task`` and ``success`` come from the episode's task text (``from: task``), a per-frame
  feature (``key``), a column of the episode table (``episode_column``), or a fixed ``value``.

Shipped specs (``e2data/specs/*_lerobot.yaml``) state the facts they rely on and their sources in comments.
Every mistake raises :class:`SpecError` naming the spec key and what was expected. Reference: docs/sources/lerobot.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import E2DataError
from .spec_vocabulary import (
    ANGLE_UNITS,
    POSE_FORMATS,
    POSE_KEYS,
    GripperSpec,
    PoseSpec,
    Section,
    SpecError,
    parse_gripper_spec,
    parse_pose_spec,
    spec_error,
)

SPECS_DIR = Path(__file__).resolve().parent.parent / "specs"
TRANSFORMS = ("none", "fliplr", "flipud", "rot180")
MOUNTS = ("fixed", "wrist", "auto")
EXTRINSIC_FRAMES = ("base", "base_first_step", "ee")
K_LAYOUTS = {"matrix": 9, "fx_fy_cx_cy": 4, "fx_cx_fy_cy": 4}
VALUE_KEYS = ("from", "key", "episode_column", "value")
WILDCARD = "*"


@dataclass
class Columns:
    """A feature and the element range [start, stop) of its vector (all of it when None)."""

    key: str
    start: int | None = None
    stop: int | None = None
    optional: bool = False


@dataclass
class PoseSource:
    pose: PoseSpec  # format / units / order; pose.key is the feature
    columns: Columns
    optional: bool = False  # skipped when the dataset has no such feature


@dataclass
class GripperSource:
    gripper: GripperSpec
    columns: Columns
    optional: bool = False


@dataclass
class ValueSource:
    kind: str  # 'task' | 'key' | 'episode_column' | 'value' | 'none'
    name: str | None = None
    value: Any = None


@dataclass
class IntrinsicsSpec:
    kind: str  # 'key' | 'value' | 'fovy'
    columns: Columns | None = None
    layout: str = "matrix"
    values: list[float] | None = None
    size: tuple[int, int] | None = None  # (W, H) the values refer to; None = the stored image size
    fovy_deg: float | None = None


@dataclass
class ExtrinsicsSpec:
    pose: PoseSource
    frame: str = "base"


@dataclass
class CameraSpec:
    name: str
    image: str
    transform: str = "none"
    mount: str = "fixed"
    calibration: str | None = None  # camera_info YAML (relative to --calibration), or None
    intrinsics: IntrinsicsSpec | None = None
    extrinsics: ExtrinsicsSpec | None = None


@dataclass
class LerobotSpec:
    path: str
    robot: str | None
    ee_pose: PoseSource
    gripper: GripperSource
    ee_pose_cmd: PoseSource | None = None
    gripper_cmd: GripperSource | None = None
    joints: Columns | None = None
    joints_unit: str = "rad"
    language: ValueSource = field(default_factory=lambda: ValueSource("task"))
    task: ValueSource = field(default_factory=lambda: ValueSource("none"))
    success: ValueSource = field(default_factory=lambda: ValueSource("none"))
    cameras: dict[str, CameraSpec] = field(default_factory=dict)


TOP_KEYS = (
    "spec_version",
    "robot",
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


def shipped_specs() -> list[str]:
    return sorted(p.stem.removesuffix("_lerobot") for p in SPECS_DIR.glob("*_lerobot.yaml"))


def resolve_spec(spec: str) -> Path:
    """A spec file, or a shipped spec's name (``libero`` or ``libero_lerobot`` -> e2data/specs/libero_lerobot.yaml)."""
    p = Path(spec)
    if p.is_file():
        return p
    if p.parent == Path("."):
        for name in (f"{p.stem}.yaml", f"{p.stem}_lerobot.yaml"):
            if (SPECS_DIR / name).is_file() and name.endswith("_lerobot.yaml"):
                return SPECS_DIR / name
    raise E2DataError(f"--spec {spec}: not a file, nor a shipped LeRobot spec ({', '.join(shipped_specs())})")


def load_spec(path: str | Path) -> LerobotSpec:
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise SpecError(f"{p.name}: not valid YAML ({str(exc).splitlines()[0]})") from None
    return parse_spec(data, src=p.name, path=str(p.resolve()))


def _columns(sec: Section, key: str) -> Columns:
    cols = sec.get("columns")
    if cols is None:
        return Columns(key)
    if not (
        isinstance(cols, list)
        and len(cols) == 2
        and all(isinstance(c, int) and not isinstance(c, bool) for c in cols)
        and 0 <= cols[0] < cols[1]
    ):
        raise spec_error(
            sec.src, sec.key("columns"), "[start, stop]: elements start..stop-1 of the feature's vector", cols
        )
    return Columns(key, cols[0], cols[1])


def _without(sec: Section, *keys: str) -> Section:
    """The section minus LeRobot's own keys, for custom_spec's parsers."""
    return Section({k: v for k, v in sec.d.items() if k not in keys}, sec.src, sec.path, tuple(sec.d))


def _pose_source(sec: Section, inherit: PoseSpec | None = None, allow_offset: bool = True) -> PoseSource:
    pose = parse_pose_spec(_without(sec, "columns", "frame", "optional"), inherit=inherit, allow_offset=allow_offset)
    return PoseSource(pose, _columns(sec, pose.key), sec.bool_("optional", False))


def _gripper_source(sec: Section) -> GripperSource:
    g = parse_gripper_spec(_without(sec, "columns", "optional"))
    return GripperSource(g, _columns(sec, g.key), sec.bool_("optional", False))


def _value_source(sec: Section | None, default: str) -> ValueSource:
    if sec is None:
        return ValueSource(default)
    given = [k for k in VALUE_KEYS if sec.get(k) is not None]
    if len(given) != 1:
        raise spec_error(
            sec.src, sec.path, "exactly one of from: task, key: <feature>, episode_column: <column> or value: ..."
        )
    k = given[0]
    if k == "from":
        if sec.get("from") != "task":
            raise spec_error(sec.src, sec.key("from"), "task (the episode's task text in meta/tasks)", sec.get("from"))
        return ValueSource("task")
    if k == "value":
        return ValueSource("value", value=sec.get("value"))
    return ValueSource(k, name=sec.str_(k, "a feature or column name"))


def _intrinsics(sec: Section | None) -> IntrinsicsSpec | None:
    if sec is None:
        return None
    given = [k for k in ("key", "value", "fovy_deg") if sec.get(k) is not None]
    if len(given) != 1:
        raise spec_error(
            sec.src,
            sec.path,
            "exactly one of key (a per-frame feature), value (fixed numbers) or fovy_deg "
            "(nominal K from the vertical field of view)",
        )
    size = sec.get("size")
    if size is not None and not (
        isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)
    ):
        raise spec_error(sec.src, sec.key("size"), "[width, height] in pixels that the values refer to", size)
    layout = sec.choice("layout", tuple(K_LAYOUTS), default="matrix")
    if given[0] == "fovy_deg":
        fovy = sec.number("fovy_deg", "the vertical field of view in degrees (0 < fovy < 180)")
        if not 0 < fovy < 180:
            raise spec_error(sec.src, sec.key("fovy_deg"), "0 < fovy < 180 degrees", fovy)
        return IntrinsicsSpec("fovy", fovy_deg=fovy)
    if given[0] == "value":
        v = sec.get("value")
        if not (isinstance(v, list) and len(v) == K_LAYOUTS[layout] and all(isinstance(x, (int, float)) for x in v)):
            raise spec_error(sec.src, sec.key("value"), f"{K_LAYOUTS[layout]} numbers ({layout})", v)
        return IntrinsicsSpec("value", layout=layout, values=[float(x) for x in v], size=tuple(size) if size else None)
    key = sec.str_("key", "the per-frame intrinsics feature")
    return IntrinsicsSpec("key", columns=_columns(sec, key), layout=layout, size=tuple(size) if size else None)


def _camera(name: str, v: Any, src: str) -> CameraSpec:
    c = Section(v, src, f"cameras.{name}", ("image", "transform", "mount", "calibration", "intrinsics", "extrinsics"))
    default_image = "observation.images.{camera}" if name == WILDCARD else f"observation.images.{name}"
    image = c.str_("image", "the video or image feature of this camera", default=default_image)
    ext = c.sub("extrinsics", POSE_KEYS + ("columns", "frame"))
    extr = None
    if ext is not None:
        extr = ExtrinsicsSpec(
            _pose_source(ext, allow_offset=False), ext.choice("frame", EXTRINSIC_FRAMES, default="base")
        )
    calib = c.str_("calibration", "a camera_info YAML under --calibration (may contain {camera}) or uncalibrated")
    mount = c.choice("mount", MOUNTS, default="auto" if name == WILDCARD else "fixed")
    if extr is not None and extr.frame in ("base_first_step", "ee") and mount == "fixed":
        raise spec_error(
            src,
            f"cameras.{name}.extrinsics.frame",
            f"base for a fixed camera ({extr.frame} is for a wrist camera; set mount: wrist)",
        )
    return CameraSpec(
        name=name,
        image=image,
        transform=c.choice("transform", TRANSFORMS, default="none"),
        mount=mount,
        calibration=None if calib in (None, "uncalibrated") else calib,
        intrinsics=_intrinsics(c.sub("intrinsics", ("key", "value", "fovy_deg", "layout", "size", "columns"))),
        extrinsics=extr,
    )


def parse_spec(data: Any, src: str = "spec", path: str = "") -> LerobotSpec:
    top = Section(data, src, "", TOP_KEYS)
    if top.get("spec_version", 1) != 1:
        raise spec_error(src, "spec_version", "1", top.get("spec_version"))
    pose_keys = POSE_KEYS + ("columns", "optional")
    ee = _pose_source(top.sub("ee_pose", pose_keys, required=True))
    cmd = top.sub("ee_pose_cmd", pose_keys)
    ee_cmd = _pose_source(cmd, inherit=ee.pose, allow_offset=False) if cmd else None
    if ee_cmd is not None:
        ee_cmd.pose.tcp_offset, ee_cmd.pose.recorded = ee.pose.tcp_offset, ee.pose.recorded
    grip = _gripper_source(top.sub("gripper", ("key", "open", "closed", "columns"), required=True))
    gc = top.sub("gripper_cmd", ("key", "open", "closed", "columns", "optional"))
    js = top.sub("joints", ("key", "unit", "columns", "optional"))
    joints = None
    if js:
        joints = _columns(js, js.str_("key", "the joint positions feature", required=True))
        joints.optional = js.bool_("optional", False)
    cams_raw = top.req("cameras", "a mapping camera name -> {image, intrinsics, extrinsics, calibration, mount}")
    if not isinstance(cams_raw, dict) or not cams_raw:
        raise spec_error(src, "cameras", "a non-empty mapping camera name -> {image, ...}")
    if WILDCARD in cams_raw and len(cams_raw) > 1:
        raise spec_error(src, "cameras", f"either named cameras or the single wildcard {WILDCARD!r}")
    return LerobotSpec(
        path=path,
        robot=top.str_("robot", "the robot's name (text)"),
        ee_pose=ee,
        gripper=grip,
        ee_pose_cmd=ee_cmd,
        gripper_cmd=_gripper_source(gc) if gc else None,
        joints=joints,
        joints_unit=js.choice("unit", ANGLE_UNITS, default="rad") if js else "rad",
        language=_value_source(top.sub("language", VALUE_KEYS), "task"),
        task=_value_source(top.sub("task", VALUE_KEYS), "none"),
        success=_value_source(top.sub("success", VALUE_KEYS), "none"),
        cameras={str(n): _camera(str(n), v, src) for n, v in cams_raw.items()},
    )


__all__ = ["POSE_FORMATS", "LerobotSpec", "SpecError", "load_spec", "parse_spec", "resolve_spec", "shipped_specs"]
