"""Store validation: schema (array dtypes and shapes, a camera's image-shaped arrays at its stored size), finite
values, rigid rotations, sane intrinsics, targets that match the poses, label arrays holding only their labels
(robot_mask: 0 scene, 1 arm, 2 gripper), and the end-effector projecting in front of and inside the fixed
cameras.

``step_flags`` gives per-step booleans (used by `view`); ``validate_episode`` aggregates them into
failures that name the episode, the check and what was expected.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
from zarr.core.sync import sync

from . import geometry
from .episode import describe_labels
from .errors import E2DataError
from .schemas import optional_fields
from .store.arrays import specs as array_specs
from .targets import TargetSpec, compute_targets, future_indices, gripper_for_targets

ROT_TOL = geometry.RIGID_TOL
TARGET_TOL = 1e-4  # float32 storage
DEFAULT_MIN_VISIBLE = 0.5


@dataclass
class Failure:
    """One failed check. ``episode`` is the store index (None for a record the index hides)."""

    episode: int | None
    source_id: str
    check: str
    message: str
    segment: str = ""

    def __str__(self) -> str:
        where = f" (segment {self.segment})" if self.segment else ""
        who = f"episode {self.episode}" if self.episode is not None else "hidden record"
        return f"{who} ({self.source_id}): {self.check}: {self.message}{where}"


def _rigid_ok(T: np.ndarray) -> np.ndarray:
    return geometry.is_rigid(T, ROT_TOL)


def _K_ok(K: np.ndarray, w: int, h: int) -> np.ndarray:
    return geometry.is_pinhole(K, w, h)  # no skew: K[0,1] and K[1,0] both 0


def projection_flags(cam, ee_pose: np.ndarray) -> np.ndarray:
    """(T,) True where the end-effector is in front of the camera and inside the image (``geometry.visible``)."""
    return geometry.visible(cam.K, cam.pose, ee_pose[:, :3, 3], cam.width, cam.height)


def step_flags(ep) -> dict[str, np.ndarray]:
    """Per-step checks of one episode view: name -> (T,) bool (True = ok)."""
    T = len(ep)
    flags = {
        "ee_pose rigid": _rigid_ok(ep.ee_pose),
        "gripper in [0,1]": np.isfinite(ep.gripper) & (ep.gripper >= 0) & (ep.gripper <= 1),
    }
    for f in optional_fields("segment"):  # optional poses the schema declares 'rigid'
        value = getattr(ep, f.attribute) if f.check == "rigid" else None
        if value is not None:
            flags[f"{f.name} rigid"] = _rigid_ok(value)
    ts = ep.timestamps
    flags["timestamps increasing"] = np.concatenate([[True], np.diff(ts) >= 0]) & np.isfinite(ts)
    spec = TargetSpec(horizon=int(ep.target_spec.get("horizon", 32)), stride=int(ep.target_spec.get("stride", 1)))
    _, mask = future_indices(T, spec)
    flags["targets_mask"] = (ep.horizon_mask == mask).all(axis=1)
    g = gripper_for_targets(
        ep.gripper.astype(np.float64), None if ep.gripper_cmd is None else ep.gripper_cmd.astype(np.float64)
    )
    for name, cam in ep.cameras.items():
        flags[f"{name}: pose rigid"] = _rigid_ok(cam.pose)
        flags[f"{name}: K sane"] = _K_ok(cam.K, cam.width, cam.height)
        ref = compute_targets(cam.pose, ep.ee_pose, g, spec)
        stored = cam.targets
        flags[f"{name}: targets match poses"] = np.isfinite(stored).all(axis=(1, 2)) & (
            np.abs(stored - ref).max(axis=(1, 2)) < TARGET_TOL
        )
        if not cam.wrist and cam.calibrated:
            flags[f"{name}: ee projects into image"] = projection_flags(cam, ep.ee_pose)
    return flags


def _schema_failures(ep) -> list[str]:
    """The arrays against the schema: dtype, dims, rows, the segment's horizon H and, for a camera's arrays,
    its stored size (Hpx, Wpx)."""
    out = []
    seg = ep._seg
    cameras = ep.entry.segment.cameras
    for kind, prefixes in (("segment", [""]), ("camera", [f"cameras/{c}/" for c in ep.cameras])):
        for prefix in prefixes:
            size = {}
            if prefix:
                cam = cameras[prefix.split("/")[1]]
                size = {"Hpx": cam.height, "Wpx": cam.width}
            for name, spec in array_specs(kind).items():
                try:
                    a = seg.group[prefix + name]
                except KeyError:
                    if not spec.optional:
                        out.append(f"missing array {prefix + name}")
                    continue
                except Exception as exc:  # unreadable array metadata
                    out.append(f"{prefix + name}: metadata cannot be read ({type(exc).__name__}: {exc})")
                    continue
                rows = ep.entry.stop if spec.shape[0] == "N" else 0
                out += [f"{prefix + name}: {p}" for p in spec.problems(a, rows, H=ep.entry.segment.horizon, **size)]
    return out


def _integrity_failures(ep, checksums: bool) -> list[tuple[str, str]]:
    """(check, message) for missing chunks, a frame index that does not tile 'frames', a video camera's GOP
    positions that are not closed GOPs of the episode, and (``checksums``) frames (video packets) whose crc32
    or an episode whose content digest disagrees with what the writer recorded."""
    out = []
    try:  # the record's metadata is JSON text, decoded only when read (store/records.py)
        _ = ep.entry.metadata
    except E2DataError as exc:
        out.append(("record", str(exc).split(": ", 3)[-1]))
    seg, a, b = ep._seg, ep.entry.start, ep.entry.stop
    for path in chunk_paths(ep):
        missing = missing_chunks(seg.group[path], a, b)
        if missing:
            out.append(("chunks", f"array {path}: {len(missing)} chunk(s) missing, first {missing[0]}"))
    for name in ep.cameras:
        fi = seg.rows(f"cameras/{name}/frame_index", a, b, ep.index)
        nbytes = seg.group[f"cameras/{name}/frames"].shape[0]
        off, n = fi[:, 0], fi[:, 1]
        bad = np.flatnonzero(
            (n <= 0) | (off < 0) | (off + n > nbytes) | np.concatenate([off[1:] != off[:-1] + n[:-1], [False]])
        )
        if len(bad):
            out.append(
                (
                    f"{name}: frame_index",
                    f"step {bad[0]}: offset {off[bad[0]]}, length {n[bad[0]]} does not follow "
                    f"the previous frame inside the {nbytes} bytes of 'frames'",
                )
            )
        elif ep.cameras[name].video:
            out += _gop_failures(seg, name, a, b, ep)
    if checksums and not out:
        for name, cam in ep.cameras.items():
            for t in range(len(cam)):
                try:
                    cam.encoded(t)
                except E2DataError as exc:
                    out.append((f"{name}: checksums", str(exc).split(": ", 2)[-1]))
                    break
        if not out and content_digest(ep) != ep.entry.digest:
            out.append(("checksums", "the episode's content digest differs from the one recorded at commit"))
    return out


def _gop_failures(seg, name: str, a: int, b: int, ep) -> list[tuple[str, str]]:
    """(check, message) where a video-coded camera's ``gop_position`` rows [a, b) are not GOPs of at most the
    segment's ``gop`` steps, each starting at position 0 with the episode's first step (store/video.py)."""
    pos = seg.rows(f"cameras/{name}/gop_position", a, b, ep.index).astype(np.int64)
    gop = seg.info.cameras[name].gop or 0
    prev = np.concatenate([[-1], pos[:-1]])
    bad = np.flatnonzero(((pos != 0) & (pos != prev + 1)) | (pos >= gop))
    if len(bad):
        t = int(bad[0])
        return [(f"{name}: gop_position", f"step {t}: position {pos[t]} does not follow {prev[t]} in GOPs of {gop}")]
    return []


def chunk_paths(ep) -> list[str]:
    """Every array of the episode that the schema names and the segment holds (frames excluded: frame crc32s
    check them)."""
    paths = []
    for kind, prefixes in (("segment", [""]), ("camera", [f"cameras/{c}/" for c in ep.cameras])):
        for prefix in prefixes:
            for name in array_specs(kind):
                if name != "frames" and ep._seg.array(prefix + name) is not None:
                    paths.append(prefix + name)
    return paths


def missing_chunks(arr, a: int, b: int) -> list[str]:
    """Keys of the chunks that rows [a, b) of ``arr`` need and the store does not hold."""
    if b <= a:
        return []
    c = arr.chunks[0]
    keys = [arr.metadata.encode_chunk_key((i,) + (0,) * (arr.ndim - 1)) for i in range(a // c, (b - 1) // c + 1)]
    store, base = arr.store, arr.path
    return [k for k in keys if not sync(store.exists(f"{base}/{k}"))]


def content_digest(ep) -> int:
    """The crc32 content digest the writer records (store.writer): the rows of the segment arrays the schema
    marks 'digest' (timestamp, ee_pose, gripper), then per camera those of its 'digest' arrays (K, pose) and
    the frames' crc32s, in the schema's and the record's order."""
    digest = 0
    seg, a, b = ep._seg, ep.entry.start, ep.entry.stop
    folded = {kind: [name for name, spec in array_specs(kind).items() if spec.digest] for kind in ("segment", "camera")}
    for name in folded["segment"]:
        digest = zlib.crc32(np.ascontiguousarray(seg.rows(name, a, b, ep.index)).tobytes(), digest)
    for cam in ep.entry.cameras:
        for name in folded["camera"]:
            rows = seg.rows(f"cameras/{cam}/{name}", a, b, ep.index)
            digest = zlib.crc32(np.ascontiguousarray(rows).tobytes(), digest)
        crcs = seg.frame_index(cam)[a:b, 2].astype(np.int64)
        digest = zlib.crc32(np.ascontiguousarray(crcs).tobytes(), digest)
    return digest


def validate_episode(
    ep, min_visible: float = DEFAULT_MIN_VISIBLE, decode_frames: str = "ends", checksums: bool = False
) -> list[Failure]:
    """All failures of one episode. ``decode_frames``: 'ends' (first and last frame), 'all' or 'none';
    ``checksums``: verify every frame's crc32 and the episode's content digest."""
    fails = []

    def add(check, msg):
        fails.append(Failure(ep.index, ep.source_id, check, msg, ep.segment))

    try:
        for msg in _schema_failures(ep):
            add("schema", msg)
        if fails:
            return fails
        for check, msg in _integrity_failures(ep, checksums or decode_frames == "all"):
            add(check, msg)
        if fails:
            return fails
        _value_checks(ep, add, min_visible, decode_frames)
    except E2DataError as exc:  # a damaged chunk met while reading: the reader names segment, episode, array
        add("read", str(exc).removeprefix(f"damaged store: segment {ep.segment}: "))
    return fails


def _value_checks(ep, add, min_visible: float, decode_frames: str) -> None:
    if not ep.language:
        add("language", "at least one non-empty instruction")
    for name, ok in step_flags(ep).items():
        bad = np.flatnonzero(~ok)
        if name.endswith("ee projects into image"):
            frac = ok.mean()
            if frac < min_visible:
                add(name, f"in front of and inside the image for >= {min_visible:.0%} of steps, got {frac:.0%}")
        elif len(bad):
            add(name, f"{len(bad)} of {len(ok)} steps fail (first at step {bad[0]})")
    for name, cam in ep.cameras.items():
        for check, msg in label_failures(cam):
            add(f"{name}: {check}", msg)
        steps = {"ends": sorted({0, len(cam) - 1}), "all": range(len(cam)), "none": []}[decode_frames]
        decoded = cam.frames(steps) if cam.video and len(steps) else None  # each GOP decoded once
        for k, t in enumerate(steps):
            try:
                img = cam.frame(t) if decoded is None else decoded[k]
            except E2DataError:
                raise
            except Exception as exc:
                add(f"{name}: frames", f"step {t} decodes ({exc})")
                break
            if img.shape != (cam.height, cam.width, 3):
                add(f"{name}: frames", f"step {t}: {cam.width}x{cam.height} RGB, got shape {img.shape}")
                break


def label_failures(cam) -> list[tuple[str, str]]:
    """(check, message) for each label array of camera view ``cam`` (the schema's 'labels' check: robot_mask)
    holding a value that is not one of its labels; reads those arrays whole."""
    out = []
    for f in optional_fields("camera"):
        values = getattr(cam, f.attribute) if f.check == "labels" else None
        if values is None:
            continue
        bad = ~np.isin(values, list(f.labels))
        steps = np.flatnonzero(bad.reshape(len(values), -1).any(axis=1))
        if len(steps):
            t = int(steps[0])
            out.append(
                (
                    f"{f.name} labels",
                    f"labels in {describe_labels(f.labels)}; {len(steps)} of {len(values)} steps hold others "
                    f"(first: step {t}, value {values[t][bad[t]][0]})",
                )
            )
    return out


def index_failures(store) -> list[Failure]:
    """Store-level failures: committed records that the index hides as duplicates of an earlier one."""
    out = []
    for d in store.index.duplicates:
        same = (
            "identical content"
            if d.same_content
            else "DIFFERENT content (the source id is not unique, or the converter is not deterministic)"
        )
        out.append(
            Failure(
                None,
                d.hidden.source_id,
                "duplicate",
                f"{d.hidden.where} has the identity of episode {d.kept.index} ({same}); hidden; "
                "`e2data delete --duplicates` removes it",
                d.hidden.segment.name,
            )
        )
    return out


def validate_store(
    store,
    episodes=None,
    min_visible: float = DEFAULT_MIN_VISIBLE,
    decode_frames: str = "ends",
    progress=None,
    checksums: bool = False,
) -> list[Failure]:
    fails = index_failures(store)
    idx = range(len(store)) if episodes is None else episodes
    for i in idx:
        fails += validate_episode(store.episode(i), min_visible, decode_frames, checksums)
        if progress:
            progress(1)
    return fails
