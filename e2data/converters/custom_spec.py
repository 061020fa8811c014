"""The declarative robot spec of ``e2data convert custom``: the layout of a lab's per-episode files (episode
folders, data file, meta JSON, images as arrays, files or video, cameras with their calibration files) on top
of the shared spec vocabulary (``spec_vocabulary``: poses, frames, gripper, timestamps).

A spec maps a lab's per-episode files onto the store. Every mistake raises :class:`SpecError` naming the
spec key and what was expected. The format is documented in docs/sources/custom.md; ``e2data/specs/ur5_robotiq.yaml``
is a complete example.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .spec_vocabulary import (
    ANGLE_UNITS,
    LENGTH_UNITS,
    POSE_KEYS,
    TIMING_KEYS,
    GripperSpec,
    PoseSpec,
    Section,
    SpecError,
    TimingSpec,
    load_yaml,
    parse_frames,
    parse_gripper_spec,
    parse_pose_spec,
    parse_timing,
    read_text,
    spec_error,
)

MOUNTS = ("fixed", "wrist")
COLORS = ("rgb", "bgr")
UNDISTORT = ("same_K", "optimal")


@dataclass
class ValueSpec:
    """A per-episode value (language, task, success) read from the meta JSON, an HDF5 attribute, or fixed."""

    meta_key: str | None = None
    attr: str | None = None
    value: Any = None


@dataclass
class ImageSpec:
    # 'key' (array in the data file) | 'files' (glob in the episode folder) | 'video' (file in the episode folder)
    kind: str
    source: str
    frame_index: str | None = None  # key of a (T,) int array: frame used at each step (files / video)


@dataclass
class DepthSpec:
    key: str
    unit: str = "mm"


@dataclass
class CameraSpec:
    name: str
    image: ImageSpec
    calibration: str  # path, relative to --input; may contain {episode}
    mount: str = "fixed"
    color: str = "rgb"
    depth: DepthSpec | None = None


@dataclass
class Spec:
    path: str
    robot: str
    episode_glob: str
    data: str
    meta: str | None
    timing: TimingSpec
    ee_pose: PoseSpec
    ee_pose_cmd: PoseSpec | None
    gripper: GripperSpec
    gripper_cmd: GripperSpec | None
    joints_key: str | None
    joints_unit: str
    language: ValueSpec
    task: ValueSpec
    success: ValueSpec
    cameras: dict[str, CameraSpec]
    frames: dict[str, np.ndarray] = field(default_factory=dict)  # name -> T_base_frame
    undistort: str = "same_K"
    raw: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------- parsing
TOP_KEYS = (
    "spec_version",
    "robot",
    "episodes",
    "frames",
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
    "undistort",
)


def load_spec(path: str | Path) -> Spec:
    """Read and validate a spec YAML file (bounded: ``spec_vocabulary.load_yaml``)."""
    p = Path(path)
    if not p.is_file():
        raise SpecError(f"--spec {path}: file not found (a robot spec YAML, e.g. e2data/specs/ur5_robotiq.yaml)")
    data = load_yaml(read_text(p, p.name), p.name)
    return parse_spec(data, src=p.name, path=str(p.resolve()))


def _value_spec(sec: Section | None, kind: type | tuple) -> ValueSpec:
    if sec is None:
        return ValueSpec()
    v = sec.get("value")
    if (
        v is not None
        and not isinstance(v, kind)
        and not (isinstance(v, list) and all(isinstance(x, str) for x in v) and kind is str)
    ):
        raise spec_error(sec.src, sec.key("value"), f"a {getattr(kind, '__name__', kind)}", v)
    return ValueSpec(
        meta_key=sec.str_("meta_key", "a key of the per-episode meta JSON"),
        attr=sec.str_("attr", "an HDF5 root attribute name"),
        value=v,
    )


def _image_spec(sec: Section) -> ImageSpec:
    kinds = [k for k in ("key", "files", "video") if sec.get(k) is not None]
    if len(kinds) != 1:
        raise spec_error(
            sec.src,
            sec.path,
            "exactly one of key (array (T,H,W,3) uint8 in the data file), files (a glob of image "
            "files in the episode folder) or video (a video file in the episode folder)",
        )
    kind = kinds[0]
    src = sec.str_(kind, "a string")
    fi = sec.str_("frame_index", "the key of a (T,) integer array giving the frame of each step")
    if fi and kind == "key":
        raise spec_error(sec.src, sec.key("frame_index"), "frame_index only with files or video")
    return ImageSpec(kind=kind, source=src, frame_index=fi)


def parse_spec(data: Any, src: str = "spec", path: str = "") -> Spec:
    """Validate a spec mapping (as loaded from YAML) into a :class:`Spec`."""
    top = Section(data, src, "", TOP_KEYS)
    ver = top.get("spec_version", 1)
    if ver != 1:
        raise spec_error(src, "spec_version", "1", ver)
    robot = top.str_("robot", "the robot's name (text)", default="custom")
    ep = top.sub("episodes", ("glob", "data", "meta"), required=True)
    glob = ep.str_("glob", "a glob of episode folders (or files) under --input, e.g. episode_*", default="episode_*")
    data_file = ep.str_(
        "data",
        "the per-episode data file inside each episode folder (.h5/.hdf5/.npz), or {episode} "
        "when the glob matches the data files themselves",
        required=True,
    )
    suffix = Path(glob if data_file == "{episode}" else data_file).suffix.lower()
    if suffix not in (".h5", ".hdf5", ".npz", ""):
        raise spec_error(src, "episodes.data", "an HDF5 (.h5, .hdf5) or NPZ (.npz) file", data_file)
    meta = ep.str_("meta", "a per-episode JSON file inside each episode folder, e.g. meta.json")

    frames = parse_frames(top.get("frames"), src)

    timing = parse_timing(top.sub("timestamps", TIMING_KEYS, required=True))

    ee = parse_pose_spec(top.sub("ee_pose", POSE_KEYS, required=True))
    cmd_sec = top.sub("ee_pose_cmd", POSE_KEYS)
    ee_cmd = parse_pose_spec(cmd_sec, inherit=ee, allow_offset=False) if cmd_sec else None
    if ee_cmd is not None:
        ee_cmd.tcp_offset, ee_cmd.recorded = None, "tcp"
    grip = parse_gripper_spec(top.sub("gripper", ("key", "open", "closed"), required=True))
    gc = top.sub("gripper_cmd", ("key", "open", "closed"))
    grip_cmd = parse_gripper_spec(gc) if gc else None
    js = top.sub("joints", ("key", "unit"))
    jkey = js.str_("key", "the array key of the (T,J) joint positions", required=True) if js else None
    junit = js.choice("unit", ANGLE_UNITS, default="rad") if js else "rad"

    lang = _value_spec(top.sub("language", ("meta_key", "attr", "value")), str)
    task = _value_spec(top.sub("task", ("meta_key", "attr", "value")), str)
    succ = _value_spec(top.sub("success", ("meta_key", "attr", "value")), bool)
    if lang.meta_key and not meta or task.meta_key and not meta or succ.meta_key and not meta:
        raise spec_error(src, "episodes.meta", "the per-episode meta JSON file name (meta_key is used)")

    cams_raw = top.req("cameras", "a mapping camera name -> {image, calibration, mount}")
    if not isinstance(cams_raw, dict) or not cams_raw:
        raise spec_error(src, "cameras", "a non-empty mapping camera name -> {image, calibration, mount}")
    cams = {}
    for name, v in cams_raw.items():
        c = Section(v, src, f"cameras.{name}", ("image", "calibration", "mount", "color", "depth"))
        img = _image_spec(c.sub("image", ("key", "files", "video", "frame_index"), required=True))
        calib = c.str_(
            "calibration",
            "the camera's calibration YAML (OpenCV/ROS camera_info with T_base_cam or T_ee_cam), relative to --input",
            required=True,
        )
        mount = c.choice("mount", MOUNTS, required=True)
        color = c.choice("color", COLORS, default="rgb")
        ds = c.sub("depth", ("key", "unit"))
        depth = (
            DepthSpec(
                key=ds.str_("key", "the array key of (T,H,W) depth", required=True),
                unit=ds.choice("unit", tuple(LENGTH_UNITS), default="mm"),
            )
            if ds
            else None
        )
        cams[str(name)] = CameraSpec(
            name=str(name), image=img, calibration=calib, mount=mount, color=color, depth=depth
        )
    und = top.choice("undistort", UNDISTORT, default="same_K")
    return Spec(
        path=path,
        robot=robot,
        episode_glob=glob,
        data=data_file,
        meta=meta,
        timing=timing,
        ee_pose=ee,
        ee_pose_cmd=ee_cmd,
        gripper=grip,
        gripper_cmd=grip_cmd,
        joints_key=jkey,
        joints_unit=junit,
        language=lang,
        task=task,
        success=succ,
        cameras=cams,
        frames=frames,
        undistort=und,
        raw=data,
    )
