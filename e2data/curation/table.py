"""The episode index as tables: one row per committed episode (``episodes``), per episode camera
(``cameras``), and the per-camera geometry that ``validate`` checks (``geometry``).

``episodes`` columns: index (the position, renumbered by a delete), key, run, uid (run/key), source,
source_id, id (the stable 12-digit id), task, robot, language (list), instruction (the first one), success,
length (steps), duration (s, last minus first timestamp), fps, cameras (list), calibrated (every camera
calibrated), has_robot_mask (at least one of its cameras records a ``robot_mask``: ``cameras.has_robot_mask``
says which), calibration (a struct per camera name: calibrated, version, pose_source, residual_rot_deg,
residual_trans_mm, reproj_px, quality), split (from the store's default split, else NULL), deleted, segment,
store, metadata (JSON text) and every metadata field flattened as ``meta_<path>`` (nested keys joined by
``_``; a field whose type differs between episodes becomes JSON text); and, read from the poses only when a
query names them, ee_visible_fraction / ee_in_front_fraction: over the fixed, calibrated cameras (the ones
``validate``'s --min-visible check applies to), the smallest fraction of steps where the end-effector
projects inside the image / in front of the camera. ``validate`` fails an episode's check exactly when
ee_visible_fraction < --min-visible; NULL when the episode has no fixed, calibrated camera.

``cameras``: index, camera, width, height, encoding, wrist, has_robot_mask (the camera records a
``robot_mask``: per-pixel robot labels, schemas/v3.json), calibrated, version, pose_source,
residual_rot_deg, residual_trans_mm, reproj_px, quality.

``has_robot_mask`` comes from the segments' array metadata documents (``Store.holds_arrays``: one read per
segment and camera, no array read).

``geometry`` (read from the pose and K arrays, built only when a query names it): index, camera, steps,
ee_in_front and ee_visible = the fraction of steps where the end-effector is in front of the camera /
in front and inside the image (``e2data.validate.projection_flags``, the check ``validate`` applies).
"""

from __future__ import annotations

import json
import re

import numpy as np

GEOMETRY_COLUMNS = ("ee_visible_fraction", "ee_in_front_fraction")
CALIBRATION_FIELDS = (
    "calibrated",
    "version",
    "pose_source",
    "residual_rot_deg",
    "residual_trans_mm",
    "reproj_px",
    "quality",
)
TABLES = ("episodes", "cameras", "geometry")


def _float(x):
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


def calibration_fields(calibrated: bool, calibration: dict | None) -> dict:
    """The calibration state of one camera (the version in force) as flat fields."""
    c = calibration or {}
    quality = c.get("quality")
    return {
        "calibrated": bool(calibrated),
        "version": str(c.get("version") or ("source" if calibrated else "none")),
        "pose_source": None if c.get("pose") is None else str(c.get("pose")),
        "residual_rot_deg": _float(c.get("residual_rot_deg")),
        "residual_trans_mm": _float(c.get("residual_trans_mm")),
        "reproj_px": _float(c.get("reproj_px")),
        "quality": None if quality is None else str(quality),
    }


def entry_cameras(store, entry) -> dict[str, dict]:
    """camera -> calibration fields of an index entry, with the calibration version in force applied
    (the one of the store the segment lives in: a merged store's inputs keep theirs)."""
    overlay = store.segment(entry.segment.name).store.calibration_overlay
    out = {}
    for name, cam in entry.cameras.items():
        found = overlay.lookup(entry, name) if overlay is not None else None
        out[name] = (
            calibration_fields(True, found.calibration)
            if found is not None
            else calibration_fields(cam.calibrated, cam.calibration)
        )
    return out


def robot_masks(store, entries) -> set[tuple[str, str]]:
    """The (segment, camera) pairs of ``entries`` whose segment holds that camera's ``robot_mask``."""
    pairs = sorted({(e.segment.name, c) for e in entries for c in e.cameras})
    held = store.holds_arrays([(seg, f"cameras/{c}/robot_mask") for seg, c in pairs])
    return {p for p, h in zip(pairs, held) if h}


def optional_columns(sql: str) -> set[str]:
    """Which costly column groups a query may use: 'timing' (duration, fps: a read per segment) and
    'metadata' (metadata, meta_*), 'calibration' (the per-camera struct); all of them for SELECT *."""
    words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*|\*", sql.lower()))
    out = set()
    if "*" in words or words & {"duration", "fps"}:
        out.add("timing")
    if "*" in words or "metadata" in words or any(w.startswith("meta_") for w in words):
        out.add("metadata")
    if "*" in words or "calibration" in words:
        out.add("calibration")
    if words & set(GEOMETRY_COLUMNS):  # reads every episode's poses: only when named, even for SELECT *
        out.add("geometry")
    return out


def _flatten(d: dict, prefix: str, out: dict) -> None:
    for k, v in d.items():
        name = f"{prefix}_{k}"
        if isinstance(v, dict) and v:
            _flatten(v, name, out)
        else:
            out[name] = v


def _kind(v) -> str | None:
    if v is None:
        return None
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, (int, float)):
        return "number"
    if isinstance(v, str):
        return "str"
    if isinstance(v, list) and all(isinstance(x, str) for x in v):
        return "list[str]"
    if isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return "list[number]"
    return "json"


def _column_values(values: list):
    """One metadata column: keep a consistent type, else JSON text."""
    kinds = {k for k in map(_kind, values) if k is not None}
    if len(kinds) == 1 and "json" not in kinds:
        kind = kinds.pop()
        if kind == "number":
            if all(v is None or isinstance(v, int) for v in values):
                return values
            return [None if v is None else float(v) for v in values]
        if kind == "list[number]":
            return [None if v is None else [float(x) for x in v] for v in values]
        return values
    return [None if v is None else json.dumps(v, sort_keys=True) for v in values]


class _Timestamps:
    """Per-segment timestamp arrays, read once each (duration and fps without a read per episode)."""

    def __init__(self, store):
        self.store = store
        self._cache: dict[str, np.ndarray] = {}

    def span(self, entry) -> float:
        name = entry.segment.name
        arr = self._cache.get(name)
        if arr is None:
            seg = self.store.segment(name)
            arr = self._cache[name] = np.asarray(seg.array("timestamp")[: seg.info.rows], dtype=np.float64)
        return float(arr[entry.stop - 1] - arr[entry.start]) if entry.stop > entry.start else 0.0


def episode_columns(
    store,
    entries=None,
    *,
    splits: dict | None = None,
    deleted: set | None = None,
    columns: set[str] = frozenset(("timing", "metadata", "calibration")),
) -> dict[str, list]:
    """The ``episodes`` table (column -> values) for index ``entries`` (default: every live episode).

    ``splits``: uid -> part; ``deleted``: uids of tombstoned episodes; ``columns``: the optional column
    groups to fill ('timing', 'metadata', 'calibration'; see ``optional_columns``)."""
    entries = list(store.index) if entries is None else list(entries)
    uids = [f"{e.run}/{e.key}" for e in entries]
    overlays = any(store.segment(n).store.calibration_overlay is not None for n in {e.segment.name for e in entries})
    calib = [entry_cameras(store, e) for e in entries] if (overlays or "calibration" in columns) else None
    splits, deleted = splits or {}, deleted or set()
    masked = robot_masks(store, entries)
    cols: dict[str, list] = {
        "index": [e.index if e.index >= 0 else None for e in entries],
        "key": [e.key for e in entries],
        "run": [e.run for e in entries],
        "uid": uids,
        "source": [e.source for e in entries],
        "source_id": [e.source_id for e in entries],
        "id": [e.id for e in entries],
        "task": [e.task for e in entries],
        "robot": [e.robot for e in entries],
        "language": [list(e.language) for e in entries],
        "instruction": [e.language[0] if e.language else None for e in entries],
        "success": [e.success for e in entries],
        "length": [e.steps for e in entries],
        "cameras": [list(e.cameras) for e in entries],
        "calibrated": (
            [all(c["calibrated"] for c in cams.values()) for cams in calib]
            if calib is not None
            else [all(c.calibrated for c in e.cameras.values()) for e in entries]
        ),
        "has_robot_mask": [any((e.segment.name, c) in masked for c in e.cameras) for e in entries],
        "split": [splits.get(u) for u in uids],
        "deleted": [u in deleted for u in uids],
        "segment": [e.segment.name for e in entries],
        "store": [store.segment(e.segment.name).store.path for e in entries],
    }
    if "calibration" in columns:
        cols["calibration"] = calib
    if "timing" in columns:
        times = _Timestamps(store)
        cols["duration"] = [times.span(e) for e in entries]
        cols["fps"] = [
            (e.steps - 1) / d if d > 0 else _float((e.metadata or {}).get("fps"))
            for e, d in zip(entries, cols["duration"])
        ]
    if "metadata" in columns:
        cols["metadata"] = [json.dumps(e.metadata or {}, sort_keys=True) for e in entries]
        metas = []
        for e in entries:
            flat: dict = {}
            _flatten(e.metadata or {}, "meta", flat)
            metas.append(flat)
        for name in sorted({k for m in metas for k in m} - set(cols)):
            cols[name] = _column_values([m.get(name) for m in metas])
    if "geometry" in columns:
        summaries = [geometry_summary(_view(store, e)) for e in entries]
        for name in GEOMETRY_COLUMNS:
            cols[name] = [g[name] for g in summaries]
    return cols


def _view(store, entry):
    from ..store.reader import EpisodeView

    return EpisodeView(store, entry)


def camera_geometry(ep) -> dict[str, dict]:
    """camera -> {ee_in_front, ee_visible}: the fractions of the episode's steps where the end-effector
    is in front of the camera / in front and inside its image (``validate.projection_flags``)."""
    from .. import geometry as geom
    from ..validate import projection_flags

    ee = np.asarray(ep.ee_pose, dtype=np.float64)
    out = {}
    for name, cam in ep.cameras.items():
        _, z = geom.project(cam.K, cam.pose, ee[:, :3, 3])
        out[name] = {
            "ee_in_front": float(np.mean(z > 0)) if len(ep) else 0.0,
            "ee_visible": float(np.mean(projection_flags(cam, ee))) if len(ep) else 0.0,
        }
    return out


def geometry_summary(ep) -> dict[str, float | None]:
    """The episode's ``GEOMETRY_COLUMNS``: the smallest fractions over its fixed, calibrated cameras."""
    fixed = [g for name, g in camera_geometry(ep).items() if not ep.cameras[name].wrist and ep.cameras[name].calibrated]
    return {
        "ee_visible_fraction": min((g["ee_visible"] for g in fixed), default=None),
        "ee_in_front_fraction": min((g["ee_in_front"] for g in fixed), default=None),
    }


def camera_rows(store) -> list[dict]:
    rows = []
    masked = robot_masks(store, store.index)
    for e in store.index:
        for name, fields in entry_cameras(store, e).items():
            cam = e.segment.cameras[name]
            rows.append(
                {
                    "index": e.index,
                    "camera": name,
                    "width": cam.width,
                    "height": cam.height,
                    "encoding": cam.encoding,
                    "wrist": bool(e.cameras[name].wrist),
                    "has_robot_mask": (e.segment.name, name) in masked,
                    **fields,
                }
            )
    return rows


def geometry_rows(store) -> list[dict]:
    return [
        {"index": ep.index, "camera": name, "steps": len(ep), **g}
        for ep in store
        for name, g in camera_geometry(ep).items()
    ]


def arrow_table(data: list[dict] | dict[str, list], schema_hint: dict | None = None):
    """Rows (or columns) -> a pyarrow Table (an empty one keeps the columns of ``schema_hint``)."""
    import pyarrow as pa

    empty = not data or (isinstance(data, dict) and not next(iter(data.values()), None))
    if empty and schema_hint:
        return pa.table({k: pa.array([], type=t) for k, t in schema_hint.items()})
    return pa.table(data) if isinstance(data, dict) else pa.Table.from_pylist(data)
