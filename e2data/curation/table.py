"""The episode index as tables: one row per committed episode (``episodes``), per episode camera
(``cameras``), and the per-camera geometry that ``validate`` checks (``geometry``).

``episodes`` columns: index, key, run, uid (run/key), source, source_id, task, robot, language (list),
instruction (the first one), success, length (steps), duration (s, last minus first timestamp), fps,
cameras (list), calibrated (every camera calibrated), calibration (a struct per camera name:
calibrated, version, pose_source, residual_rot_deg, residual_trans_mm, reproj_px, quality), split
(from the store's default split, else NULL), deleted, segment, store, metadata (JSON text) and every
metadata field flattened as ``meta_<path>`` (nested keys joined by ``_``; a field whose type differs
between episodes becomes JSON text).

``cameras``: index, camera, width, height, encoding, wrist, calibrated, version, pose_source,
residual_rot_deg, residual_trans_mm, reproj_px, quality.

``geometry`` (read from the pose and K arrays, built only when a query names it): index, camera, steps,
ee_in_front and ee_visible = the fraction of steps where the end-effector is in front of the camera /
in front and inside the image (``e2data.validate.projection_flags``, the check ``validate`` applies).
"""

from __future__ import annotations

import json

import numpy as np

CALIBRATION_FIELDS = ("calibrated", "version", "pose_source", "residual_rot_deg", "residual_trans_mm", "reproj_px", "quality")
TABLES = ("episodes", "cameras", "geometry")


def _float(x):
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


def camera_calibration(cam) -> dict:
    """The calibration state of one ``CameraView`` (the version in force) as flat fields."""
    c = cam.calibration or {}
    quality = c.get("quality")
    return {"calibrated": bool(cam.calibrated),
            "version": str(c.get("version") or ("source" if cam.calibrated else "none")),
            "pose_source": None if c.get("pose") is None else str(c.get("pose")),
            "residual_rot_deg": _float(c.get("residual_rot_deg")), "residual_trans_mm": _float(c.get("residual_trans_mm")),
            "reproj_px": _float(c.get("reproj_px")), "quality": None if quality is None else str(quality)}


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

    def __init__(self):
        self._cache: dict[int, np.ndarray] = {}

    def span(self, ep) -> float:
        seg = ep._seg
        arr = self._cache.get(id(seg))
        if arr is None:
            stop = seg.info.rows
            arr = self._cache[id(seg)] = np.asarray(seg.array("timestamp")[:stop], dtype=np.float64)
        a, b = ep.record["start"], ep.record["stop"]
        return float(arr[b - 1] - arr[a]) if b > a else 0.0


def episode_rows(store, episodes=None, *, splits: dict | None = None, deleted: set | None = None,
                 store_names: dict | None = None) -> list[dict]:
    """Rows of the ``episodes`` table for ``episodes`` (EpisodeViews; default: every live episode).

    ``splits``: uid -> split name; ``deleted``: uids of tombstoned episodes; ``store_names``: segment
    name -> the store it lives in (merged stores)."""
    eps = list(store) if episodes is None else list(episodes)
    times = _Timestamps()
    rows, metas = [], []
    for ep in eps:
        rec = ep.record
        uid = f"{rec['run']}/{rec['key']}"
        cams = ep.cameras
        calib = {n: camera_calibration(c) for n, c in cams.items()}
        T = len(ep)
        duration = times.span(ep)
        fps = (T - 1) / duration if duration > 0 else _float((ep.metadata or {}).get("fps"))
        language = list(ep.language)
        rows.append({
            "index": ep.index, "key": str(rec["key"]), "run": str(rec["run"]), "uid": uid, "source": ep.source,
            "source_id": ep.source_id, "task": ep.task, "robot": ep.robot, "language": language,
            "instruction": language[0] if language else None, "success": ep.success, "length": T,
            "duration": duration, "fps": fps, "cameras": list(cams), "calibrated": all(c["calibrated"] for c in calib.values()),
            "calibration": calib, "split": (splits or {}).get(uid), "deleted": uid in (deleted or ()),
            "segment": ep.segment, "store": (store_names or {}).get(ep.segment, store.path),
            "metadata": json.dumps(ep.metadata or {}, sort_keys=True)})
        flat: dict = {}
        _flatten(ep.metadata or {}, "meta", flat)
        metas.append(flat)
    names = sorted({k for m in metas for k in m} - set(rows[0] if rows else ()))
    for name in names:
        for row, v in zip(rows, _column_values([m.get(name) for m in metas])):
            row[name] = v
    return rows


def camera_rows(store, episodes=None) -> list[dict]:
    rows = []
    for ep in (store if episodes is None else episodes):
        for name, cam in ep.cameras.items():
            rows.append({"index": ep.index, "camera": name, "width": int(cam.width), "height": int(cam.height),
                         "encoding": cam.encoding, "wrist": bool(cam.wrist), **camera_calibration(cam)})
    return rows


def geometry_rows(store, episodes=None) -> list[dict]:
    from ..validate import projection_flags
    from .. import geometry as geom

    rows = []
    for ep in (store if episodes is None else episodes):
        ee = np.asarray(ep.ee_pose, dtype=np.float64)
        for name, cam in ep.cameras.items():
            _, z = geom.project(cam.K, cam.pose, ee[:, :3, 3])
            visible = projection_flags(cam, ee)
            rows.append({"index": ep.index, "camera": name, "steps": len(ep),
                         "ee_in_front": float(np.mean(z > 0)) if len(ep) else 0.0,
                         "ee_visible": float(np.mean(visible)) if len(ep) else 0.0})
    return rows


def arrow_table(rows: list[dict], schema_hint: dict | None = None):
    """Rows -> a pyarrow Table (an empty table keeps the columns of ``schema_hint``)."""
    import pyarrow as pa

    if not rows and schema_hint:
        return pa.table({k: pa.array([], type=t) for k, t in schema_hint.items()})
    return pa.Table.from_pylist(rows)
