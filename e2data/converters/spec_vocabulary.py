"""The vocabulary of e2data's declarative specs, shared by every spec-driven source (``convert custom``,
``convert rlds``, ``convert lerobot``): poses (formats, units, Euler sequences, TCP offsets), named frames,
gripper range and polarity, timestamps or a fixed rate, and typed access to a YAML mapping whose errors name
the file, the dotted key and what was expected.

Frames and units after parsing: poses ``T_a_b`` 4x4 in metres (``p_a = T_a_b p_b``), rotations from scipy
(quaternions in the named order, Euler in the named scipy sequence: lowercase extrinsic, uppercase
intrinsic), gripper openness 0 closed .. 1 open, timestamps in seconds. docs/sources/custom.md documents every key.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import geometry
from ..episode import pose_problem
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
EE_FRAMES = ("ee", "tcp")  # parent frames of a wrist camera meaning the recorded end-effector frame
FLANGE_FRAMES = ("tool0", "flange")  # ... meaning the flange; needs ee_pose.tcp_offset (T_flange_tcp)
BASE_FRAMES = ("base",)
GRIPPER_SLACK = 0.02  # raw gripper values may overshoot the declared range by 2 % before it is an error
MAX_VALUE_CHARS = 120  # a bad value is quoted in an error line up to this length
MAX_YAML_BYTES = 1 << 20  # specs and calibration files are small; anything larger is not one
MAX_YAML_NODES = 100_000
POSE_KEYS = ("key", "format", "position_unit", "angle_unit", "euler_order", "tcp_offset", "recorded")


class SpecError(E2DataError):
    """A mistake in a spec or calibration file; the message names the file, the key and what was expected."""


def short_repr(value: Any, limit: int = MAX_VALUE_CHARS) -> str:
    """``repr(value)`` bounded in both the work done and the length (deep or aliased YAML values stay short)."""
    import reprlib

    r = reprlib.Repr()
    r.maxlevel, r.maxlist, r.maxdict, r.maxtuple, r.maxstring, r.maxother = 3, 8, 6, 8, limit, limit
    text = r.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def spec_error(src: str, key: str, expected: str, got: Any = None) -> SpecError:
    tail = "" if got is None else f", got {short_repr(got)}"
    return SpecError(f"{src}: {key}: expected {expected}{tail}")


# ----------------------------------------------------------------------------------------- YAML
def read_text(path, src: str) -> str:
    """A spec or calibration file's text, refusing files larger than MAX_YAML_BYTES before reading them."""
    from pathlib import Path

    size = Path(path).stat().st_size
    if size > MAX_YAML_BYTES:
        raise SpecError(f"{src}: expected a file of at most {MAX_YAML_BYTES // 1024} KiB, got {size // 1024} KiB")
    try:
        return Path(path).read_text()
    except UnicodeDecodeError:
        raise SpecError(f"{src}: expected a UTF-8 text file") from None


def load_yaml(text: str, src: str) -> Any:
    """``yaml.safe_load`` with bounds: at most MAX_YAML_BYTES of text and MAX_YAML_NODES values once aliases
    are expanded (a "billion laughs" file of nested aliases fails at once with one line, before anything walks
    the expanded value); errors are one short line naming ``src``."""
    import yaml

    if len(text) > MAX_YAML_BYTES:
        raise SpecError(
            f"{src}: expected a YAML file of at most {MAX_YAML_BYTES // 1024} KiB, got {len(text) // 1024} KiB"
        )
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        sizes: dict[int, int] = {}

        def expanded(n) -> int:  # values in the document with every alias expanded (memoised: linear in the file)
            if id(n) not in sizes:
                sizes[id(n)] = 0  # a recursive alias counts once
                children = (
                    [c for pair in n.value for c in pair]
                    if isinstance(n, yaml.MappingNode)
                    else (n.value if isinstance(n, yaml.SequenceNode) else [])
                )
                sizes[id(n)] = 1 + sum(expanded(c) for c in children)
            return sizes[id(n)]

        if expanded(node) > MAX_YAML_NODES:
            raise SpecError(
                f"{src}: expected at most {MAX_YAML_NODES} values with aliases expanded, got "
                f"{expanded(node):.3g} (nested YAML aliases expand exponentially)"
            )
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SpecError(f"{src}: not valid YAML ({first[:MAX_VALUE_CHARS]})") from None
    except RecursionError:
        raise SpecError(f"{src}: expected a YAML file nested less deeply") from None
    finally:
        loader.dispose()


class Section:
    """Typed access to one mapping of the spec, with errors naming ``src`` and the dotted key path."""

    def __init__(self, data: Any, src: str, path: str, allowed: tuple[str, ...]):
        if not isinstance(data, dict):
            raise spec_error(src, path, "a mapping", type(data).__name__)
        unknown = [k for k in data if k not in allowed]
        if unknown:
            raise spec_error(
                src,
                f"{path}.{unknown[0]}" if path else unknown[0],
                f"one of the keys {', '.join(allowed)} (unknown key)",
            )
        self.d, self.src, self.path = data, src, path

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def get(self, k, default=None):
        return self.d.get(k, default)

    def req(self, k: str, expected: str):
        if self.d.get(k) is None:
            raise spec_error(self.src, self.key(k), f"{expected} (missing)")
        return self.d[k]

    def str_(self, k: str, expected: str, default=None, required=False) -> str | None:
        v = self.req(k, expected) if required else self.d.get(k, default)
        if v is not None and not isinstance(v, str):
            raise spec_error(self.src, self.key(k), expected, v)
        return v

    def choice(self, k: str, choices, default=None, required=False) -> str:
        v = self.req(k, f"one of {', '.join(choices)}") if required else self.d.get(k, default)
        if v not in choices:
            raise spec_error(self.src, self.key(k), f"one of {', '.join(choices)}", v)
        return v

    def number(self, k: str, expected: str, default=None, required=False) -> float | None:
        v = self.req(k, expected) if required else self.d.get(k, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise spec_error(self.src, self.key(k), expected, v)
        return float(v)

    def bool_(self, k: str, default: bool) -> bool:
        v = self.d.get(k, default)
        if not isinstance(v, bool):
            raise spec_error(self.src, self.key(k), "true or false", v)
        return v

    def sub(self, k: str, allowed: tuple[str, ...], required=False) -> Section | None:
        v = self.d.get(k)
        if v is None:
            if required:
                raise spec_error(self.src, self.key(k), f"a mapping with {', '.join(allowed)} (missing)")
            return None
        return Section(v, self.src, self.key(k), allowed)


# ----------------------------------------------------------------------------------------- poses and gripper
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

    def checked_openness(self, raw: np.ndarray) -> np.ndarray:
        """Openness clipped to [0, 1]; ValueError when a value is not finite or overshoots the declared range
        by more than GRIPPER_SLACK (which would mean a wrong range or polarity in the spec)."""
        raw = np.asarray(raw, dtype=np.float64)
        o = self.openness(raw)
        if o.size and (not np.all(np.isfinite(o)) or o.min() < -GRIPPER_SLACK or o.max() > 1 + GRIPPER_SLACK):
            raise ValueError(
                f"values between open={self.open:g} and closed={self.closed:g}, got "
                f"[{np.nanmin(raw):g}, {np.nanmax(raw):g}]"
            )
        return np.clip(o, 0.0, 1.0)


def rigid_value(T: np.ndarray, src: str, key: str) -> np.ndarray:
    """A 4x4 from a spec or calibration file that must be a rigid transform in metres (``geometry.is_rigid``;
    a scale, mirror or shear is refused) with a position within ``MAX_POSITION_M``."""
    problem = pose_problem(T)
    if problem:
        raise spec_error(src, key, problem)
    return T


def pose_value(v, src: str, key: str) -> np.ndarray:
    """[x,y,z,rx,ry,rz] (metres, rotation vector radians) or a 4x4 list -> 4x4."""
    try:
        a = np.asarray(v, dtype=np.float64) if isinstance(v, list) else None
    except (TypeError, ValueError):
        a = None
    if a is not None and a.shape == (6,):
        return rigid_value(geometry.pose_from_pos_rotvec(a[:3], a[3:]), src, key)
    if a is not None and a.shape == (4, 4):
        return rigid_value(a, src, key)
    raise spec_error(src, key, "[x, y, z, rx, ry, rz] (metres, rotation vector in radians) or a 4x4 matrix", v)


def parse_pose_spec(sec: Section, inherit: PoseSpec | None = None, allow_offset: bool = True) -> PoseSpec:
    src = sec.src
    key = sec.str_("key", "the array key holding the pose (HDF5 path or NPZ name)", required=True)
    fmt = sec.choice(
        "format", tuple(POSE_FORMATS), default=inherit.format if inherit else None, required=inherit is None
    )
    pu = sec.choice("position_unit", tuple(LENGTH_UNITS), default=inherit.position_unit if inherit else "m")
    au = sec.choice("angle_unit", ANGLE_UNITS, default=inherit.angle_unit if inherit else "rad")
    order = sec.str_(
        "euler_order",
        "a scipy Euler sequence such as xyz (extrinsic) or XYZ (intrinsic)",
        default=inherit.euler_order if inherit else None,
    )
    if fmt == "euler":
        if order is None:
            raise spec_error(
                src,
                sec.key("euler_order"),
                "a scipy Euler sequence such as xyz (extrinsic) or ZYX (intrinsic) (missing; needed for format euler)",
            )
        if len(order) != 3 or not (set(order) <= set("xyz") or set(order) <= set("XYZ")):
            raise spec_error(src, sec.key("euler_order"), "3 letters from xyz (extrinsic) or XYZ (intrinsic)", order)
    elif sec.get("euler_order") is not None:
        raise spec_error(src, sec.key("euler_order"), f"no euler_order for format {fmt} (only for euler)")
    if fmt in ("quat_xyzw", "quat_wxyz", "matrix") and sec.get("angle_unit") is not None:
        raise spec_error(
            src, sec.key("angle_unit"), f"no angle_unit for format {fmt} (only rotvec and euler have angles)"
        )
    off = None
    for k in ("tcp_offset", "recorded"):
        if sec.get(k) is not None and not allow_offset:
            raise spec_error(src, sec.key(k), f"{k} only under ee_pose (ee_pose_cmd follows it)")
    if sec.get("tcp_offset") is not None:
        off = pose_value(sec.get("tcp_offset"), src, sec.key("tcp_offset"))
    recorded = sec.choice("recorded", ("tcp", "flange"), default="tcp")
    if recorded == "flange" and off is None:
        raise spec_error(
            src, sec.key("tcp_offset"), "T_flange_tcp as [x, y, z, rx, ry, rz] (missing; needed when recorded: flange)"
        )
    return PoseSpec(
        key=key,
        format=fmt,
        position_unit=pu,
        angle_unit=au,
        euler_order=order if fmt == "euler" else None,
        tcp_offset=off,
        recorded=recorded,
    )


def parse_gripper_spec(sec: Section) -> GripperSpec:
    key = sec.str_("key", "the array key of the gripper values", required=True)
    o = sec.number("open", "the raw value when fully open (e.g. 0 for a Robotiq 0..255 position)", required=True)
    c = sec.number("closed", "the raw value when fully closed (e.g. 255 for a Robotiq 0..255 position)", required=True)
    if o == c:
        raise spec_error(sec.src, sec.key("closed"), "a value different from open", c)
    return GripperSpec(key=key, open=o, closed=c)


# ----------------------------------------------------------------------------------------- time
@dataclass
class TimingSpec:
    """Per-step time: an array ``key`` in ``unit`` (s, ms, us, ns), or a fixed ``rate_hz``."""

    key: str | None
    unit: str = "s"
    rate_hz: float | None = None
    start_at_zero: bool = True

    def seconds(self, raw: np.ndarray | None, T: int) -> tuple[np.ndarray, float]:
        """(T,) timestamps in seconds and the recorded start time (s). Raises ValueError naming the expectation."""
        if self.key is None:
            return np.arange(T) / self.rate_hz, 0.0
        ts = np.asarray(raw).ravel()
        if ts.shape != (T,):
            raise ValueError(f"({T},) timestamps, got {ts.shape}")
        if not (np.issubdtype(ts.dtype, np.integer) or np.issubdtype(ts.dtype, np.floating)):
            raise ValueError(f"numeric timestamps in {self.unit}, got dtype {ts.dtype}")
        scale = TIME_UNITS[self.unit]
        start = float(ts[0]) * scale
        if np.issubdtype(ts.dtype, np.integer):  # ns counters: subtract in integers before going to float
            rel = (ts - ts[0]).astype(np.float64) * scale
        else:
            rel = (ts.astype(np.float64) - float(ts[0])) * scale
        if not np.all(np.isfinite(rel)):
            raise ValueError("finite timestamps")
        if np.any(np.diff(rel) < 0):
            raise ValueError("non-decreasing timestamps")
        return (rel if self.start_at_zero else rel + start), start


TIMING_KEYS = ("key", "unit", "rate_hz", "start_at_zero")


def parse_timing(ts: Section) -> TimingSpec:
    """A ``timestamps:`` section: exactly one of ``key`` (+ ``unit``, ``start_at_zero``) or ``rate_hz``."""
    tkey = ts.str_("key", "the array key of the (T,) timestamps")
    rate = ts.number("rate_hz", "the recording rate in Hz (> 0), used when there is no timestamps key")
    if (tkey is None) == (rate is None):
        raise spec_error(ts.src, ts.path, "exactly one of key (an array of timestamps) or rate_hz (a fixed rate)")
    if rate is not None and (rate <= 0 or not np.isfinite(rate)):
        raise spec_error(ts.src, ts.key("rate_hz"), "a rate > 0", rate)
    return TimingSpec(
        key=tkey,
        unit=ts.choice("unit", tuple(TIME_UNITS), default="s"),
        rate_hz=rate,
        start_at_zero=ts.bool_("start_at_zero", True),
    )


# ----------------------------------------------------------------------------------------- frames
def parse_frames(value, src: str) -> dict[str, np.ndarray]:
    """A ``frames:`` mapping name -> {pose: [x, y, z, rx, ry, rz] or 4x4} -> name -> T_base_<name>."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise spec_error(
            src, "frames", "a mapping frame name -> {pose: [x, y, z, rx, ry, rz]} relative to the robot base"
        )
    frames = {}
    for name, v in value.items():
        section = Section(v, src, f"frames.{name}", ("pose",))
        frames[str(name)] = pose_value(
            section.req("pose", "[x, y, z, rx, ry, rz] or 4x4: T_base_<frame>"), src, f"frames.{name}.pose"
        )
    builtin = BASE_FRAMES + EE_FRAMES + FLANGE_FRAMES
    for reserved in builtin:
        if reserved in frames:
            raise spec_error(src, f"frames.{reserved}", f"a name other than the built-in frames {', '.join(builtin)}")
    return frames
