"""The common in-memory episode every converter produces and the store writer consumes.

Frames and units: poses are ``T_base_*`` 4x4 (metres) in the source's base/world frame, cameras in OpenCV
axes, intrinsics K in pixels at the stored resolution, gripper openness in [0 closed, 1 open],
timestamps in seconds. Converters translate their source conventions into this once; nothing downstream
knows where an episode came from.

Every per-step array of the store comes from an attribute of ``Episode`` (segment arrays) or ``Camera``
(camera arrays) that the schema names (``schemas/v3.json``: the array's name, or its ``episode_field``).
The optional ones (``gripper_cmd``, ``ee_pose_cmd``, ``joints``, a camera's ``depth`` and ``robot_mask``) are
generic: a new one is its schema entry plus its field here; ``normalise`` checks it from the schema (shape,
finite floats, its declared check), the writer stores it, the reader, the store copy, the transforms and the
exports carry it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import geometry
from .errors import EpisodeError
from .schemas import optional_fields

# Positions beyond this are not a robot's workspace but a unit or parsing mistake (1e200 m would pass "finite").
MAX_POSITION_M = 1000.0
# Camera.robot_mask's labels (schemas/v3.json, camera array robot_mask): value -> name
SCENE, ARM, GRIPPER = 0, 1, 2
ROBOT_MASK_LABELS = {SCENE: "scene", ARM: "arm", GRIPPER: "gripper"}


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer, np.floating, np.bool_)):
        return o.item()
    return str(o)


def json_problem(value: Any) -> str | None:
    """None when ``value`` (metadata, provenance) is standard JSON once numpy is converted, else why not
    (NaN and infinity are not JSON; the store's attributes must stay readable by any JSON parser)."""
    try:
        json.dumps(value, default=_json_default, allow_nan=False)
    except ValueError as exc:
        return f"standard JSON values, no NaN or infinity ({exc})"
    return None


def describe_labels(labels: dict[int, str]) -> str:
    """'{0 scene, 1 arm, 2 gripper}': a label array's allowed values, for error messages."""
    return "{" + ", ".join(f"{v} {n}" for v, n in sorted(labels.items())) + "}"


def pose_problem(T: np.ndarray) -> str | None:
    """None when (T,4,4) poses are rigid transforms with positions within MAX_POSITION_M, else what is wrong."""
    problem = geometry.rigid_problem(T)
    if problem:
        return f"{geometry.RIGID_EXPECTED}; {problem}"
    far = np.abs(np.asarray(T)[..., :3, 3]).max(initial=0.0)
    if far > MAX_POSITION_M:
        return f"positions within {MAX_POSITION_M:g} m of the base (metres), got {far:.3g}"
    return None


@dataclass(frozen=True)
class VideoPackets:
    """A camera's frames as a video-coded store holds them (``store/video.py``), handed on by the store source
    so that a copy can store them as they are: one packet per step of one stream of closed GOPs coded as
    ``codec`` ('av1', 'h264') at rate factor ``crf`` in GOPs of at most ``gop`` frames, at the camera's
    ``width`` x ``height``; ``positions`` (T,) int16 each step's position in its GOP (0 at a keyframe, so the
    first step's is 0). The writer stores them unchanged (no decode, no encode) when it writes that codec, crf
    and gop (``store.writer``), else decodes them."""

    codec: str
    crf: int
    gop: int
    packets: tuple[bytes, ...]
    positions: np.ndarray

    def __len__(self) -> int:
        return len(self.packets)

    def problem(self) -> str | None:
        """None when the packets and positions describe whole closed GOPs, else what is wrong."""
        pos = np.asarray(self.positions, dtype=np.int64)
        if pos.shape != (len(self.packets),):
            return f"one GOP position per packet, got {pos.shape} for {len(self.packets)} packets"
        prev = np.concatenate([[-1], pos[:-1]])
        bad = np.flatnonzero(((pos != 0) & (pos != prev + 1)) | (pos >= self.gop))
        if len(bad):
            return f"GOPs of at most {self.gop} frames from a keyframe; step {bad[0]} is at position {pos[bad[0]]}"
        return None

    def take(self, steps: np.ndarray) -> VideoPackets | None:
        """The packets of ``steps`` (increasing step numbers) when they keep whole GOPs only (each GOP all
        kept or all dropped: the positions stay true and every GOP still starts at its keyframe), else None
        (a GOP is cut: its kept frames must be decoded and encoded again)."""
        steps = np.asarray(steps, dtype=np.int64)
        if len(steps) == 0 or np.any(np.diff(steps) <= 0):
            return None
        gop_of = np.cumsum(np.asarray(self.positions) == 0) - 1  # each step's GOP number
        sizes = np.bincount(gop_of)
        kept = np.bincount(gop_of[steps], minlength=len(sizes))
        if np.any((kept != 0) & (kept != sizes)):
            return None
        return VideoPackets(
            self.codec, self.crf, self.gop, tuple(self.packets[i] for i in steps), np.asarray(self.positions)[steps]
        )


@dataclass
class Camera:
    """One camera stream of an episode.

    Exactly one of ``rgb`` (T,H,W,3 uint8, RGB, row 0 = top of the image), ``jpeg`` (T encoded frames
    at the stored size, kept as-is) or ``packets`` (a video store's coded frames at the stored size,
    ``VideoPackets``; the store source only) is given. ``K`` is (3,3) or (T,3,3); ``T_base_cam`` is (4,4) or
    (T,4,4), camera -> base, OpenCV axes.

    ``robot_mask`` (T,H,W) uint8 labels the robot in each frame, pixel (row, col) of the mask for pixel
    (row, col) of the frame of the same step (same size and orientation): ``ROBOT_MASK_LABELS``, 0 scene,
    1 arm (links, mount, base), 2 gripper (hand, fingers); no other value.
    """

    K: np.ndarray
    T_base_cam: np.ndarray
    rgb: np.ndarray | None = None
    jpeg: list[bytes] | None = None
    packets: VideoPackets | None = None
    width: int | None = None
    height: int | None = None
    wrist: bool = False
    calibrated: bool = True
    calibration: dict[str, Any] = field(default_factory=dict)  # provenance: source of K and pose
    # optional per-step arrays: the schema's (schemas.optional_fields("camera")); None = not recorded
    depth: np.ndarray | None = None  # (T,H,W) float32 metres, 0 = invalid
    robot_mask: np.ndarray | None = None  # (T,H,W) uint8 labels: 0 scene, 1 arm, 2 gripper


@dataclass(frozen=True)
class Parent:
    """The stored episode an episode is a copy of (the store source: ``curate``, ``merge --copy``), and what
    the copy changes.

    ``identity``: the parent's record identity; ``horizon``, ``stride`` and ``encoding``: how the parent is
    stored (its segment's target spec, its frames' encoding); ``changes``: the copy's content changes by name
    (``trim_idle``, ``upright``, ``resize`` (px), ``cameras`` (the subset kept)), empty when it copies the
    content unchanged. The writer keeps ``identity`` for a copy that changes nothing (no change, the same
    horizon, stride and encoding), else gives the copy a new identity derived from it and records the parent's
    id as ``metadata["parent"]`` (``store.writer.copy_identity``)."""

    identity: str
    horizon: int
    stride: int
    encoding: str
    changes: dict[str, Any] = field(default_factory=dict)


@dataclass
class Episode:
    """One demonstration: T steps, aligned across all fields. ``parent`` is set by the store source only (the
    stored episode this one copies, which decides its identity); other sources leave it None."""

    source: str
    source_id: str
    ee_pose: np.ndarray  # (T,4,4) T_base_ee
    gripper: np.ndarray  # (T,) openness in [0,1], measured
    timestamps: np.ndarray  # (T,) seconds
    cameras: dict[str, Camera]
    language: list[str] = field(default_factory=list)
    task: str = ""
    robot: str = ""
    success: bool | None = None
    # optional per-step arrays: the schema's (schemas.optional_fields("segment")); None = not recorded
    gripper_cmd: np.ndarray | None = None  # (T,) commanded openness in [0,1]
    ee_pose_cmd: np.ndarray | None = None  # (T,4,4) commanded T_base_ee
    joints: np.ndarray | None = None  # (T,J) radians
    metadata: dict[str, Any] = field(default_factory=dict)  # source-specific extras (seed, file path, ...)
    parent: Parent | None = None  # a copy's stored origin (curate, merge --copy)

    def __len__(self) -> int:
        return int(len(self.ee_pose))

    def add_warning(self, message: str) -> None:
        """Record a non-fatal problem. Stored in ``metadata["warnings"]``; the pipeline reports it once."""
        self.metadata.setdefault("warnings", []).append(str(message))

    def normalise(self) -> Episode:
        """Check shapes and finite values and broadcast per-episode K/poses to per-frame arrays.

        Raises EpisodeError naming the field and what was expected.
        """
        T = len(self)
        eid = f"{self.source}:{self.source_id}"
        if T < 1:
            raise EpisodeError(eid, "ee_pose", "at least one step")

        def arr(name, value, shape, dtype=np.float64):
            a = np.asarray(value, dtype=dtype)
            if a.shape != shape:
                raise EpisodeError(eid, name, f"shape {shape}, got {a.shape}")
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise EpisodeError(eid, name, "finite values")
            return a

        def rigid(name, value):
            problem = pose_problem(value)
            if problem:
                raise EpisodeError(eid, name, problem)
            return value

        def labels(name, value, allowed: dict[int, str]):
            """Integer labels, every one a key of ``allowed`` (checked before the cast to the stored dtype)."""
            a = np.asarray(value)
            if a.dtype.kind not in "iu":
                raise EpisodeError(eid, name, f"integer labels, got {a.dtype}")
            bad = ~np.isin(a, list(allowed))
            if bad.any():
                step = int(np.argwhere(bad)[0][0])
                raise EpisodeError(eid, name, f"labels in {describe_labels(allowed)}; step {step} holds {a[bad][0]}")
            return a

        def optional(obj, kind: str, prefix: str = "", **dims: int) -> None:
            """The schema's optional arrays that ``obj`` (this episode, a camera) records: shape (symbolic dims
            N = T, Hpx/Wpx = the camera's size, other names free), finite floats, their declared 'rigid' and
            'labels' checks."""
            for f in optional_fields(kind):
                value = getattr(obj, f.attribute, None)
                if value is None:
                    continue
                name, got, known = prefix + f.attribute, np.shape(value), {"N": T, **dims}
                want = tuple(
                    known.get(d, got[i] if i < len(got) else d) if isinstance(d, str) else d
                    for i, d in enumerate(f.shape)
                )
                if f.check == "labels" and got == want:  # another shape: arr says so
                    value = labels(name, value, f.labels)
                value = arr(name, value, want, f.episode_dtype)
                setattr(obj, f.attribute, rigid(name, value) if f.check == "rigid" else value)

        self.ee_pose = rigid("ee_pose", arr("ee_pose", self.ee_pose, (T, 4, 4)))
        self.gripper = arr("gripper", self.gripper, (T,))
        self.timestamps = arr("timestamps", self.timestamps, (T,))
        optional(self, "segment")
        openness = ["gripper"] + [f.attribute for f in optional_fields("segment") if f.check == "openness"]
        for g in openness:
            v = getattr(self, g, None)
            if v is not None and (v.min() < -1e-3 or v.max() > 1 + 1e-3):
                raise EpisodeError(eid, g, f"openness in [0, 1] (0 closed, 1 open), got [{v.min():.3f}, {v.max():.3f}]")
            if v is not None:
                setattr(self, g, np.clip(v, 0.0, 1.0))
        if not self.cameras:
            raise EpisodeError(eid, "cameras", "at least one camera")
        for name, cam in self.cameras.items():
            f = f"cameras/{name}"
            if sum(v is not None for v in (cam.rgb, cam.jpeg, cam.packets)) != 1:
                raise EpisodeError(eid, f, "exactly one of rgb frames, jpeg bytes or video packets")
            if cam.rgb is not None:
                rgb = np.asarray(cam.rgb)
                if rgb.dtype != np.uint8 or rgb.ndim != 4 or rgb.shape[0] != T or rgb.shape[3] != 3:
                    raise EpisodeError(eid, f + "/rgb", f"uint8 (T={T},H,W,3), got {rgb.dtype} {rgb.shape}")
                cam.rgb = rgb
                cam.height, cam.width = rgb.shape[1:3]
            else:
                kind, coded = ("jpeg", cam.jpeg) if cam.jpeg is not None else ("packets", cam.packets)
                if len(coded) != T:
                    raise EpisodeError(eid, f"{f}/{kind}", f"{T} frames, got {len(coded)}")
                problem = cam.packets.problem() if cam.packets is not None else None
                if problem:
                    raise EpisodeError(eid, f + "/packets", problem)
                if not cam.width or not cam.height:
                    raise EpisodeError(eid, f + "/width,height", f"the stored image size for {kind} frames")
            K = np.asarray(cam.K, dtype=np.float64)
            cam.K = arr(f + "/K", np.broadcast_to(K, (T, 3, 3)) if K.shape == (3, 3) else K, (T, 3, 3)).copy()
            problem = geometry.pinhole_problem(cam.K, cam.width, cam.height)
            if problem:
                raise EpisodeError(eid, f + "/K", f"{geometry.PINHOLE_EXPECTED} at {cam.width}x{cam.height}; {problem}")
            P = np.asarray(cam.T_base_cam, dtype=np.float64)
            cam.T_base_cam = rigid(
                f + "/T_base_cam",
                arr(f + "/T_base_cam", np.broadcast_to(P, (T, 4, 4)) if P.shape == (4, 4) else P, (T, 4, 4)).copy(),
            )
            optional(cam, "camera", f + "/", Hpx=cam.height, Wpx=cam.width)
            problem = json_problem(cam.calibration)
            if problem:
                raise EpisodeError(eid, f + "/calibration", problem)
        problem = json_problem(self.metadata)
        if problem:
            raise EpisodeError(eid, "metadata", problem)
        return self
