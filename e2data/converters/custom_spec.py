"""The declarative robot spec of ``e2data convert custom``: parsing and validation, plus the camera calibration
files it points to (OpenCV/ROS ``camera_info`` YAML).

A spec maps a lab's per-episode files onto the store. Every mistake raises :class:`E2DataError` naming the
spec key and what was expected. The format is documented in docs/custom.md; ``e2data/specs/ur5_robotiq.yaml``
is a complete example.

Frames and units after parsing: poses ``T_a_b`` 4x4 in metres, cameras in OpenCV axes (x right, y down,
z forward), K in pixels at the calibration image size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import geometry
from ..errors import E2DataError

POSE_FORMATS = {
    "rotvec": "(T,6) [x, y, z, rx, ry, rz]: rotation vector axis*angle (ur_rtde getActualTCPPose)",
    "quat_xyzw": "(T,7) [x, y, z, qx, qy, qz, qw] (ROS, scipy, robosuite)",
    "quat_wxyz": "(T,7) [x, y, z, qw, qx, qy, qz] (MuJoCo, SAPIEN)",
    "euler": "(T,6) [x, y, z, a, b, c] in the scipy sequence euler_order",
    "matrix": "(T,4,4) or (T,16) row-major homogeneous T_base_ee",
}
POSE_WIDTH = {"rotvec": 6, "quat_xyzw": 7, "quat_wxyz": 7, "euler": 6}
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
ANGLE_UNITS = ("rad", "deg")
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
MOUNTS = ("fixed", "wrist")
COLORS = ("rgb", "bgr")
UNDISTORT = ("same_K", "optimal")
DISTORTION_MODELS = {"plumb_bob": (4, 5, 8, 12, 14), "rational_polynomial": (8, 12, 14), "equidistant": (4,), "fisheye": (4,), "none": (0,)}
EE_FRAMES = ("ee", "tcp")  # parent frames of a wrist camera meaning the recorded end-effector frame
FLANGE_FRAMES = ("tool0", "flange")  # ... meaning the flange; needs ee_pose.tcp_offset (T_flange_tcp)
BASE_FRAMES = ("base",)


class SpecError(E2DataError):
    """A mistake in a spec or calibration file; the message names the file, the key and what was expected."""


def _err(src: str, key: str, expected: str, got: Any = None) -> SpecError:
    tail = "" if got is None else f", got {got!r}"
    return SpecError(f"{src}: {key}: expected {expected}{tail}")


class _Section:
    """Typed access to one mapping of the spec, with errors naming ``src`` and the dotted key path."""

    def __init__(self, data: Any, src: str, path: str, allowed: tuple[str, ...]):
        if not isinstance(data, dict):
            raise _err(src, path, "a mapping", type(data).__name__)
        unknown = [k for k in data if k not in allowed]
        if unknown:
            raise _err(src, f"{path}.{unknown[0]}" if path else unknown[0], f"one of the keys {', '.join(allowed)} (unknown key)")
        self.d, self.src, self.path = data, src, path

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def get(self, k, default=None):
        return self.d.get(k, default)

    def req(self, k: str, expected: str):
        if self.d.get(k) is None:
            raise _err(self.src, self.key(k), f"{expected} (missing)")
        return self.d[k]

    def str_(self, k: str, expected: str, default=None, required=False) -> str | None:
        v = self.req(k, expected) if required else self.d.get(k, default)
        if v is not None and not isinstance(v, str):
            raise _err(self.src, self.key(k), expected, v)
        return v

    def choice(self, k: str, choices, default=None, required=False) -> str:
        v = self.req(k, f"one of {', '.join(choices)}") if required else self.d.get(k, default)
        if v not in choices:
            raise _err(self.src, self.key(k), f"one of {', '.join(choices)}", v)
        return v

    def number(self, k: str, expected: str, default=None, required=False) -> float | None:
        v = self.req(k, expected) if required else self.d.get(k, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _err(self.src, self.key(k), expected, v)
        return float(v)

    def bool_(self, k: str, default: bool) -> bool:
        v = self.d.get(k, default)
        if not isinstance(v, bool):
            raise _err(self.src, self.key(k), "true or false", v)
        return v

    def sub(self, k: str, allowed: tuple[str, ...], required=False) -> "_Section | None":
        v = self.d.get(k)
        if v is None:
            if required:
                raise _err(self.src, self.key(k), f"a mapping with {', '.join(allowed)} (missing)")
            return None
        return _Section(v, self.src, self.key(k), allowed)


# ----------------------------------------------------------------------------------------- spec dataclasses
@dataclass
class PoseSpec:
    """How one pose array is stored: its key, format, units and (for Euler) the scipy sequence."""

    key: str
    format: str
    position_unit: str = "m"
    angle_unit: str = "rad"
    euler_order: str | None = None
    tcp_offset: np.ndarray | None = None  # T_flange_tcp 4x4 (only ee_pose)
    recorded: str = "tcp"  # 'tcp': the file holds the TCP pose; 'flange': the flange pose (then @ tcp_offset)

    def describe(self) -> str:
        extra = f", order {self.euler_order}" if self.format == "euler" else ""
        return f"{POSE_FORMATS[self.format]}{extra}; position in {self.position_unit}, angles in {self.angle_unit}"

    def to_matrix(self, a: np.ndarray) -> np.ndarray:
        """Raw (T,...) array -> (T,4,4) in metres. Raises ValueError naming what was expected."""
        a = np.asarray(a, dtype=np.float64)
        s = LENGTH_UNITS[self.position_unit]
        if self.format == "matrix":
            if a.ndim == 2 and a.shape[1] == 16:
                a = a.reshape(-1, 4, 4)
            if a.ndim != 3 or a.shape[1:] not in ((4, 4), (3, 4)):
                raise ValueError(f"{POSE_FORMATS['matrix']}, got shape {a.shape}")
            T = geometry.as_4x4(a).copy()
            T[:, :3, 3] *= s
            return T
        w = POSE_WIDTH[self.format]
        if a.ndim != 2 or a.shape[1] != w:
            raise ValueError(f"{POSE_FORMATS[self.format]}, got shape {a.shape}")
        pos = a[:, :3] * s
        rot = a[:, 3:]
        if self.format in ("rotvec", "euler") and self.angle_unit == "deg":
            rot = np.deg2rad(rot)
        if self.format == "rotvec":
            return geometry.pose_from_pos_rotvec(pos, rot)
        if self.format == "euler":
            return geometry.pose_from_pos_euler(pos, rot, seq=self.euler_order)
        norm = np.linalg.norm(rot, axis=1)
        if np.any(np.abs(norm - 1.0) > 1e-2):
            i = int(np.argmax(np.abs(norm - 1.0)))
            raise ValueError(f"unit quaternions ({self.format}), got norm {norm[i]:.4f} at step {i}")
        if self.format == "quat_xyzw":
            return geometry.pose_from_pos_quat_xyzw(pos, rot)
        return geometry.pose_from_pos_quat_wxyz(pos, rot)


@dataclass
class GripperSpec:
    """Raw gripper values -> openness: ``(raw - closed) / (open - closed)``, clipped to [0, 1]."""

    key: str
    open: float
    closed: float

    def openness(self, raw: np.ndarray) -> np.ndarray:
        return (np.asarray(raw, dtype=np.float64) - self.closed) / (self.open - self.closed)


@dataclass
class ValueSpec:
    """A per-episode value (language, task, success) read from the meta JSON, an HDF5 attribute, or fixed."""

    meta_key: str | None = None
    attr: str | None = None
    value: Any = None


@dataclass
class ImageSpec:
    kind: str  # 'key' (array in the data file) | 'files' (glob in the episode folder) | 'video' (file in the episode folder)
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
    timestamps_key: str | None
    time_unit: str
    rate_hz: float | None
    start_at_zero: bool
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
TOP_KEYS = ("spec_version", "robot", "episodes", "frames", "timestamps", "ee_pose", "ee_pose_cmd", "gripper", "gripper_cmd",
            "joints", "language", "task", "success", "cameras", "undistort")
POSE_KEYS = ("key", "format", "position_unit", "angle_unit", "euler_order", "tcp_offset", "recorded")


def load_spec(path: str | Path) -> Spec:
    """Read and validate a spec YAML file."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise SpecError(f"--spec {path}: file not found (a robot spec YAML, e.g. e2data/specs/ur5_robotiq.yaml)")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise SpecError(f"{p.name}: not valid YAML ({str(exc).splitlines()[0]})") from None
    return parse_spec(data, src=p.name, path=str(p.resolve()))


def _pose_vec(v, src: str, key: str) -> np.ndarray:
    """[x,y,z,rx,ry,rz] (metres, rotation vector radians) or a 4x4 list -> 4x4."""
    a = np.asarray(v, dtype=np.float64) if isinstance(v, list) else None
    if a is not None and a.shape == (6,):
        return geometry.pose_from_pos_rotvec(a[:3], a[3:])
    if a is not None and a.shape == (4, 4):
        if not np.allclose(a[3], [0, 0, 0, 1]) or np.abs(a[:3, :3] @ a[:3, :3].T - np.eye(3)).max() > 1e-4:
            raise _err(src, key, "a rigid 4x4 transform (orthonormal rotation, last row 0 0 0 1)")
        return a
    raise _err(src, key, "[x, y, z, rx, ry, rz] (metres, rotation vector in radians) or a 4x4 matrix", v)


def _pose_spec(sec: _Section, inherit: PoseSpec | None = None, allow_offset: bool = True) -> PoseSpec:
    src = sec.src
    key = sec.str_("key", "the array key holding the pose (HDF5 path or NPZ name)", required=True)
    fmt = sec.choice("format", tuple(POSE_FORMATS), default=inherit.format if inherit else None, required=inherit is None)
    pu = sec.choice("position_unit", tuple(LENGTH_UNITS), default=inherit.position_unit if inherit else "m")
    au = sec.choice("angle_unit", ANGLE_UNITS, default=inherit.angle_unit if inherit else "rad")
    order = sec.str_("euler_order", "a scipy Euler sequence such as xyz (extrinsic) or XYZ (intrinsic)",
                     default=inherit.euler_order if inherit else None)
    if fmt == "euler":
        if order is None:
            raise _err(src, sec.key("euler_order"), "a scipy Euler sequence such as xyz (extrinsic) or ZYX (intrinsic) (missing; needed for format euler)")
        if len(order) != 3 or not (set(order) <= set("xyz") or set(order) <= set("XYZ")):
            raise _err(src, sec.key("euler_order"), "3 letters from xyz (extrinsic) or XYZ (intrinsic)", order)
    elif sec.get("euler_order") is not None:
        raise _err(src, sec.key("euler_order"), f"no euler_order for format {fmt} (only for euler)")
    if fmt in ("quat_xyzw", "quat_wxyz", "matrix") and sec.get("angle_unit") is not None:
        raise _err(src, sec.key("angle_unit"), f"no angle_unit for format {fmt} (only rotvec and euler have angles)")
    off = None
    for k in ("tcp_offset", "recorded"):
        if sec.get(k) is not None and not allow_offset:
            raise _err(src, sec.key(k), f"{k} only under ee_pose (ee_pose_cmd follows it)")
    if sec.get("tcp_offset") is not None:
        off = _pose_vec(sec.get("tcp_offset"), src, sec.key("tcp_offset"))
    recorded = sec.choice("recorded", ("tcp", "flange"), default="tcp")
    if recorded == "flange" and off is None:
        raise _err(src, sec.key("tcp_offset"), "T_flange_tcp as [x, y, z, rx, ry, rz] (missing; needed when recorded: flange)")
    return PoseSpec(key=key, format=fmt, position_unit=pu, angle_unit=au, euler_order=order if fmt == "euler" else None,
                    tcp_offset=off, recorded=recorded)


def _gripper_spec(sec: _Section) -> GripperSpec:
    key = sec.str_("key", "the array key of the gripper values", required=True)
    o = sec.number("open", "the raw value when fully open (e.g. 0 for a Robotiq 0..255 position)", required=True)
    c = sec.number("closed", "the raw value when fully closed (e.g. 255 for a Robotiq 0..255 position)", required=True)
    if o == c:
        raise _err(sec.src, sec.key("closed"), "a value different from open", c)
    return GripperSpec(key=key, open=o, closed=c)


def _value_spec(sec: _Section | None, kind: type | tuple) -> ValueSpec:
    if sec is None:
        return ValueSpec()
    v = sec.get("value")
    if v is not None and not isinstance(v, kind) and not (isinstance(v, list) and all(isinstance(x, str) for x in v) and kind is str):
        raise _err(sec.src, sec.key("value"), f"a {getattr(kind, '__name__', kind)}", v)
    return ValueSpec(meta_key=sec.str_("meta_key", "a key of the per-episode meta JSON"),
                     attr=sec.str_("attr", "an HDF5 root attribute name"), value=v)


def _image_spec(sec: _Section) -> ImageSpec:
    kinds = [k for k in ("key", "files", "video") if sec.get(k) is not None]
    if len(kinds) != 1:
        raise _err(sec.src, sec.path, "exactly one of key (array (T,H,W,3) uint8 in the data file), files (a glob of image "
                                      "files in the episode folder) or video (a video file in the episode folder)")
    kind = kinds[0]
    src = sec.str_(kind, "a string")
    fi = sec.str_("frame_index", "the key of a (T,) integer array giving the frame of each step")
    if fi and kind == "key":
        raise _err(sec.src, sec.key("frame_index"), "frame_index only with files or video")
    return ImageSpec(kind=kind, source=src, frame_index=fi)


def parse_spec(data: Any, src: str = "spec", path: str = "") -> Spec:
    """Validate a spec mapping (as loaded from YAML) into a :class:`Spec`."""
    top = _Section(data, src, "", TOP_KEYS)
    ver = top.get("spec_version", 1)
    if ver != 1:
        raise _err(src, "spec_version", "1", ver)
    robot = top.str_("robot", "the robot's name (text)", default="custom")
    ep = top.sub("episodes", ("glob", "data", "meta"), required=True)
    glob = ep.str_("glob", "a glob of episode folders (or files) under --input, e.g. episode_*", default="episode_*")
    data_file = ep.str_("data", "the per-episode data file inside each episode folder (.h5/.hdf5/.npz), or {episode} "
                                "when the glob matches the data files themselves", required=True)
    suffix = Path(glob if data_file == "{episode}" else data_file).suffix.lower()
    if suffix not in (".h5", ".hdf5", ".npz", ""):
        raise _err(src, "episodes.data", "an HDF5 (.h5, .hdf5) or NPZ (.npz) file", data_file)
    meta = ep.str_("meta", "a per-episode JSON file inside each episode folder, e.g. meta.json")

    frames = {}
    fsec = top.get("frames") or {}
    if not isinstance(fsec, dict):
        raise _err(src, "frames", "a mapping frame name -> {pose: [x, y, z, rx, ry, rz]} relative to the robot base")
    for name, v in fsec.items():
        s = _Section(v, src, f"frames.{name}", ("pose",))
        frames[str(name)] = _pose_vec(s.req("pose", "[x, y, z, rx, ry, rz] or 4x4: T_base_<frame>"), src, f"frames.{name}.pose")
    for reserved in BASE_FRAMES + EE_FRAMES + FLANGE_FRAMES:
        if reserved in frames:
            raise _err(src, f"frames.{reserved}", f"a name other than the built-in frames {', '.join(BASE_FRAMES + EE_FRAMES + FLANGE_FRAMES)}")

    ts = top.sub("timestamps", ("key", "unit", "rate_hz", "start_at_zero"), required=True)
    tkey = ts.str_("key", "the array key of the (T,) timestamps")
    rate = ts.number("rate_hz", "the recording rate in Hz (> 0), used when there is no timestamps key")
    if (tkey is None) == (rate is None):
        raise _err(src, "timestamps", "exactly one of key (an array of timestamps) or rate_hz (a fixed rate)")
    if rate is not None and rate <= 0:
        raise _err(src, "timestamps.rate_hz", "a rate > 0", rate)
    tunit = ts.choice("unit", tuple(TIME_UNITS), default="s")
    zero = ts.bool_("start_at_zero", True)

    ee = _pose_spec(top.sub("ee_pose", POSE_KEYS, required=True))
    cmd_sec = top.sub("ee_pose_cmd", POSE_KEYS)
    ee_cmd = _pose_spec(cmd_sec, inherit=ee, allow_offset=False) if cmd_sec else None
    if ee_cmd is not None:
        ee_cmd.tcp_offset, ee_cmd.recorded = None, "tcp"
    grip = _gripper_spec(top.sub("gripper", ("key", "open", "closed"), required=True))
    gc = top.sub("gripper_cmd", ("key", "open", "closed"))
    grip_cmd = _gripper_spec(gc) if gc else None
    js = top.sub("joints", ("key", "unit"))
    jkey = js.str_("key", "the array key of the (T,J) joint positions", required=True) if js else None
    junit = js.choice("unit", ANGLE_UNITS, default="rad") if js else "rad"

    lang = _value_spec(top.sub("language", ("meta_key", "attr", "value")), str)
    task = _value_spec(top.sub("task", ("meta_key", "attr", "value")), str)
    succ = _value_spec(top.sub("success", ("meta_key", "attr", "value")), bool)
    if lang.meta_key and not meta or task.meta_key and not meta or succ.meta_key and not meta:
        raise _err(src, "episodes.meta", "the per-episode meta JSON file name (meta_key is used)")

    cams_raw = top.req("cameras", "a mapping camera name -> {image, calibration, mount}")
    if not isinstance(cams_raw, dict) or not cams_raw:
        raise _err(src, "cameras", "a non-empty mapping camera name -> {image, calibration, mount}")
    cams = {}
    for name, v in cams_raw.items():
        c = _Section(v, src, f"cameras.{name}", ("image", "calibration", "mount", "color", "depth"))
        img = _image_spec(c.sub("image", ("key", "files", "video", "frame_index"), required=True))
        calib = c.str_("calibration", "the camera's calibration YAML (OpenCV/ROS camera_info with T_base_cam or T_ee_cam), "
                                      "relative to --input", required=True)
        mount = c.choice("mount", MOUNTS, required=True)
        color = c.choice("color", COLORS, default="rgb")
        ds = c.sub("depth", ("key", "unit"))
        depth = DepthSpec(key=ds.str_("key", "the array key of (T,H,W) depth", required=True),
                          unit=ds.choice("unit", tuple(LENGTH_UNITS), default="mm")) if ds else None
        cams[str(name)] = CameraSpec(name=str(name), image=img, calibration=calib, mount=mount, color=color, depth=depth)
    und = top.choice("undistort", UNDISTORT, default="same_K")
    return Spec(path=path, robot=robot, episode_glob=glob, data=data_file, meta=meta, timestamps_key=tkey, time_unit=tunit,
                rate_hz=rate, start_at_zero=zero, ee_pose=ee, ee_pose_cmd=ee_cmd, gripper=grip, gripper_cmd=grip_cmd,
                joints_key=jkey, joints_unit=junit, language=lang, task=task, success=succ, cameras=cams, frames=frames,
                undistort=und, raw=data)


# ----------------------------------------------------------------------------------------- calibration files
@dataclass
class Calibration:
    """One camera's calibration: K (3,3) px at ``size`` (W,H), distortion, and the extrinsic.

    ``T_parent_cam`` maps camera (OpenCV axes) -> ``parent`` ('base', a named frame of the spec, 'ee' or 'flange').
    """

    path: str
    K: np.ndarray
    size: tuple[int, int]
    distortion_model: str
    D: np.ndarray
    parent: str
    T_parent_cam: np.ndarray

    @property
    def distorted(self) -> bool:
        return bool(np.any(np.abs(self.D) > 0))


def _matrix(v, src: str, key: str, shape: tuple[int, int]) -> np.ndarray:
    """A {rows, cols, data} block, a flat list or nested lists -> array of ``shape``."""
    if isinstance(v, dict):
        if "data" not in v:
            raise _err(src, key, "{rows, cols, data: [...]}")
        v = v["data"]
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise _err(src, key, f"numbers forming a {shape[0]}x{shape[1]} matrix") from None
    if a.size != shape[0] * shape[1]:
        raise _err(src, key, f"{shape[0] * shape[1]} numbers ({shape[0]}x{shape[1]}), got {a.size}")
    return a.reshape(shape)


def _load_yaml_like(p: Path) -> dict:
    text = p.read_text()
    if text.lstrip().startswith("%YAML:1.0") or "!!opencv-matrix" in text:
        import cv2

        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        out: dict = {}
        for k in fs.root().keys():
            n = fs.getNode(k)
            if n.isMap():  # !!opencv-matrix
                m = n.mat()
                out[k] = None if m is None else m.tolist()
            elif n.isSeq():
                out[k] = [n.at(i).real() for i in range(n.size())]
            elif n.isInt():
                out[k] = int(n.real())
            elif n.isReal():
                out[k] = n.real()
            elif n.isString():
                out[k] = n.string()
        fs.release()
        return out
    import yaml

    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SpecError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(d, dict):
        raise SpecError(f"{p}: expected a camera_info mapping (image_width, image_height, camera_matrix, ...)")
    return d


def load_calibration(path: str | Path, mount: str, frames: dict[str, np.ndarray]) -> Calibration:
    """Read an OpenCV/ROS camera_info YAML (ROS camera_calibration format, a ``rostopic echo`` of CameraInfo
    with K/D/width/height (ROS 1) or k/d (ROS 2), or an OpenCV FileStorage YAML) plus the extrinsic.

    Extrinsic keys: ``T_base_cam`` (fixed cameras: camera -> robot base), ``T_ee_cam`` (wrist cameras: camera ->
    the recorded end-effector frame), or ``extrinsics: {parent_frame, T_parent_cam | translation +
    rotation_quat_xyzw | rotation_rotvec}``; camera axes are OpenCV (optical frame).
    """
    p = Path(path)
    src = str(p)
    if not p.is_file():
        raise SpecError(f"{src}: calibration file not found (spec cameras.<name>.calibration, relative to --input)")
    d = _load_yaml_like(p)

    def first(*keys):
        for k in keys:
            if d.get(k) is not None:
                return k, d[k]
        return None, None

    kk, Kv = first("camera_matrix", "K", "k")
    if Kv is None:
        raise _err(src, "camera_matrix", "the 3x3 intrinsics (camera_matrix: {rows: 3, cols: 3, data: [...]}, or K / k)")
    K = _matrix(Kv, src, kk, (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or abs(K[1, 0]) > 1e-9:
        raise _err(src, kk, "a pinhole K [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0", K.tolist())
    wk, W = first("image_width", "width")
    hk, H = first("image_height", "height")
    if not isinstance(W, (int, float)) or not isinstance(H, (int, float)) or W <= 0 or H <= 0:
        raise _err(src, "image_width, image_height", "the calibrated image size in pixels")
    model = d.get("distortion_model") or "plumb_bob"
    if model not in DISTORTION_MODELS:
        raise _err(src, "distortion_model", f"one of {', '.join(DISTORTION_MODELS)}", model)
    dk, Dv = first("distortion_coefficients", "D", "d")
    if Dv is None:
        D = np.zeros(0 if model == "none" else DISTORTION_MODELS[model][0])
    else:
        D = np.asarray(Dv["data"] if isinstance(Dv, dict) else Dv, dtype=np.float64).ravel()
        if len(D) not in DISTORTION_MODELS[model] and not (len(D) == 0):
            raise _err(src, dk, f"{' or '.join(map(str, DISTORTION_MODELS[model]))} coefficients for {model}", len(D))
    parent, T = _extrinsic(d, src, mount, frames)
    return Calibration(path=src, K=K, size=(int(W), int(H)), distortion_model=model, D=D, parent=parent, T_parent_cam=T)


def _extrinsic(d: dict, src: str, mount: str, frames: dict) -> tuple[str, np.ndarray]:
    fixed_names = BASE_FRAMES + tuple(frames)
    wrist_names = EE_FRAMES + FLANGE_FRAMES
    if d.get("T_base_cam") is not None:
        parent, T = "base", _rigid(_matrix(d["T_base_cam"], src, "T_base_cam", (4, 4)), src, "T_base_cam")
    elif d.get("T_ee_cam") is not None:
        parent, T = "ee", _rigid(_matrix(d["T_ee_cam"], src, "T_ee_cam", (4, 4)), src, "T_ee_cam")
    elif d.get("extrinsics") is not None:
        e = _Section(d["extrinsics"], src, "extrinsics", ("parent_frame", "child_frame", "T_parent_cam", "translation",
                                                          "rotation_quat_xyzw", "rotation_rotvec", "eye_on_hand"))
        parent = e.str_("parent_frame", "the frame the camera pose is given in", required=True)
        if e.get("T_parent_cam") is not None:
            T = _rigid(_matrix(e.get("T_parent_cam"), src, "extrinsics.T_parent_cam", (4, 4)), src, "extrinsics.T_parent_cam")
        else:
            t = np.asarray(e.req("translation", "[x, y, z] metres (or T_parent_cam)"), dtype=np.float64)
            if t.shape != (3,):
                raise _err(src, "extrinsics.translation", "[x, y, z] metres", e.get("translation"))
            if e.get("rotation_quat_xyzw") is not None:
                q = np.asarray(e.get("rotation_quat_xyzw"), dtype=np.float64)
                if q.shape != (4,) or abs(np.linalg.norm(q) - 1) > 1e-3:
                    raise _err(src, "extrinsics.rotation_quat_xyzw", "a unit quaternion [qx, qy, qz, qw]", e.get("rotation_quat_xyzw"))
                T = geometry.pose_from_pos_quat_xyzw(t, q)
            elif e.get("rotation_rotvec") is not None:
                r = np.asarray(e.get("rotation_rotvec"), dtype=np.float64)
                if r.shape != (3,):
                    raise _err(src, "extrinsics.rotation_rotvec", "[rx, ry, rz] radians", e.get("rotation_rotvec"))
                T = geometry.pose_from_pos_rotvec(t, r)
            else:
                raise _err(src, "extrinsics", "rotation_quat_xyzw [qx, qy, qz, qw] or rotation_rotvec [rx, ry, rz] (missing)")
    else:
        want = "T_base_cam (camera -> robot base)" if mount == "fixed" else "T_ee_cam (camera -> end-effector)"
        raise _err(src, want.split()[0], f"the camera extrinsic: {want}, or extrinsics: {{parent_frame, ...}} (missing)")
    if mount == "fixed" and parent not in fixed_names:
        raise _err(src, "extrinsics.parent_frame" if parent not in ("ee",) else "T_ee_cam",
                   f"a fixed camera's pose relative to the base ({', '.join(fixed_names)}); this one is relative to {parent!r} "
                   f"(set mount: wrist for a camera on the hand)")
    if mount == "wrist" and parent not in wrist_names:
        raise _err(src, "T_base_cam" if parent == "base" else "extrinsics.parent_frame",
                   f"a wrist camera's pose relative to the hand ({', '.join(wrist_names)}); this one is relative to {parent!r} "
                   f"(set mount: fixed for a camera that does not move with the hand)")
    return parent, T


def _rigid(T: np.ndarray, src: str, key: str) -> np.ndarray:
    if not np.allclose(T[3], [0, 0, 0, 1]) or np.abs(T[:3, :3] @ T[:3, :3].T - np.eye(3)).max() > 1e-4 or np.linalg.det(T[:3, :3]) < 0:
        raise _err(src, key, "a rigid 4x4 transform (orthonormal rotation with det +1, last row 0 0 0 1), metres")
    return T
