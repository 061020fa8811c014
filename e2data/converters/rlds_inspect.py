"""``e2data convert rlds --inspect``: the features of any RLDS dataset and a spec skeleton with every key filled
in that can be guessed from names, dtypes and shapes (what cannot be guessed is marked TODO), so a new
dataset's spec starts from its real layout.

The end-effector pose's layout is guessed from the values of its feature in the first ``SAMPLE_EPISODES``
episodes (one read of that feature only): a vector of 7 or 8 whose ``3:7`` are unit quaternions is
position + quaternion (+ gripper); a 7-vector whose ``3:6`` stay within [-pi, pi] and whose last value stays
within [0, 1] is position + roll/pitch/yaw + gripper (Bridge's state); else the guess is by length alone.
"""

from __future__ import annotations

import math
import re

import numpy as np

from .rlds_reader import RldsDataset

_LANGUAGE = re.compile(r"(instruction|language|task|text|prompt)", re.I)
_WRIST = re.compile(r"(wrist|hand|gripper|eye_in_hand)", re.I)
_POSE = re.compile(r"(eef|ee_|end_effector|tcp|cartesian|tool|pose)", re.I)
_GRIPPER = re.compile(r"(gripper|finger)", re.I)
SAMPLE_EPISODES = 2


def feature_rows(rlds: RldsDataset) -> list[dict]:
    """One row per leaf feature: path, kind (Tensor, Image, Text, Scalar), dtype, shape, encoding, description."""
    rows = []
    for path, f in sorted(rlds.leaves.items()):
        dtype = getattr(f, "tf_dtype", None)  # not ``dtype``: tensorflow-datasets warns that it is deprecated
        rows.append(
            {
                "path": path,
                "kind": type(f).__name__,
                "dtype": str(getattr(dtype, "name", dtype or "")),
                "shape": list(getattr(f, "shape", ()) or ()),
                "encoding": str(getattr(f, "_encoding_format", None) or getattr(f, "encoding_format", "") or ""),
                "description": " ".join(str(getattr(f, "doc", None) and f.doc.desc or "").split()),
            }
        )
    return rows


def _guess(rows: list[dict], pattern, kinds=("Tensor",)) -> dict | None:
    hits = [
        r
        for r in rows
        if r["kind"] in kinds and r["path"].startswith("steps/observation/") and pattern.search(r["path"])
    ]
    return hits[0] if hits else None


def _values(rlds: RldsDataset, path: str, rows: list[dict]) -> np.ndarray | None:
    """(steps, D) values of the step feature ``path`` over the first ``SAMPLE_EPISODES`` readable episodes (images
    not decoded), or None when none could be read."""
    keys = path.split("/")

    def select(example):
        for k in keys:
            example = example[k]
        return example

    images = [r["path"] for r in rows if r["kind"] == "Image"]
    first = range(min(SAMPLE_EPISODES, rlds.num_examples))
    found = [
        np.asarray(v, dtype=np.float64) for _, v in rlds.examples(first, select, images) if not isinstance(v, Exception)
    ]
    found = [v.reshape(len(v), -1) for v in found if v.size]
    return np.concatenate(found) if found else None


def pose_layout(values: np.ndarray | None, n: int) -> str | None:
    """'quat' (xyz + quaternion in 3:7, a gripper after it for 8), 'rpy_gripper' (xyz + roll/pitch/yaw + a
    gripper in [0, 1]) or None (no guess) for the (steps, n) ``values`` of a pose feature."""
    if values is None or not np.isfinite(values).all() or n not in (7, 8):
        return None
    if np.all(np.abs(np.linalg.norm(values[:, 3:7], axis=1) - 1) < 1e-2):
        return "quat"
    last = values[:, -1]
    if n == 7 and np.all(np.abs(values[:, 3:6]) <= math.pi + 1e-3) and last.min() >= -0.05 and last.max() <= 1.05:
        return "rpy_gripper"
    return None


def spec_skeleton(rlds: RldsDataset) -> str:
    """A YAML spec for ``rlds`` with what can be guessed filled in and TODO where a convention must be looked up."""
    rows = feature_rows(rlds)
    images = [
        r
        for r in rows
        if r["kind"] == "Image"
        and r["path"].startswith("steps/observation/")
        and len(r["shape"]) == 3
        and r["shape"][-1] == 3
    ]
    texts = [r["path"] for r in rows if r["kind"] == "Text" and _LANGUAGE.search(r["path"])]
    pose = _guess(rows, _POSE) or _guess(rows, re.compile("state"))
    grip = _guess(rows, _GRIPPER)
    has_reward = any(r["path"] == "steps/reward" for r in rows)
    lines = [
        f"# Spec skeleton for {rlds.name} {rlds.version} (written by e2data convert rlds --inspect).",
        "# Fill in every TODO from the dataset's documentation and say in a comment where each fact comes from;",
        "# where a convention cannot be established, say so in `notes` (it is stored with every episode).",
        "spec_version: 1",
        f"dataset: {rlds.name}",
        "robot: TODO",
        "notes: >",
        "  TODO: what could not be established.",
        "",
        "timestamps:",
        "  rate_hz: TODO        # or key: <a per-step time feature> + unit: s|ms|us|ns",
        "",
        "ee_pose:",
    ]
    grip_key = f"{grip['path']}" + ("[0]" if grip["shape"] == [1] else "") if grip else "TODO"
    if pose:
        n = pose["shape"][-1] if pose["shape"] else 0
        layout = pose_layout(_values(rlds, pose["path"], rows), n) if n in (7, 8) else None
        fmt = {
            6: "euler        # TODO check: or rotvec",
            7: "quat_xyzw    # TODO check: or quat_wxyz",
            16: "matrix",
        }.get(n, "TODO")
        key = pose["path"] + ("" if n in (6, 7, 16) else "[0:TODO]")
        seen = f"guessed from its values in the first {SAMPLE_EPISODES} episodes"
        guess = []
        if layout == "rpy_gripper":
            fmt, key = "euler", f"{pose['path']}[0:6]"
            grip_key = f"{pose['path']}[6]      # {seen}: the last value stays within [0, 1]"
            guess = [f"  # {seen}: 3:6 stay within [-pi, pi], so x, y, z, roll, pitch, yaw, gripper"]
        elif layout == "quat":
            key = f"{pose['path']}[0:7]"
            guess = [f"  # {seen}: 3:7 are unit quaternions"]
            if n == 8:
                grip_key = f"{pose['path']}[7]      # {seen}: the value after the quaternion"
        euler = fmt.startswith("euler")
        lines += [
            *guess,
            f"  key: {key}      # shape {pose['shape']}: {pose['description'][:80] or 'no description'}",
            f"  format: {fmt}",
            "  position_unit: m",
        ] + (["  euler_order: TODO   # scipy sequence, e.g. xyz", "  angle_unit: rad"] if euler else [])
    else:
        lines += [
            "  key: TODO            # a per-step end-effector pose feature, sliced: steps/observation/state[0:6]",
            "  format: TODO",
        ]
    lines += [
        "",
        "gripper:",
        f"  key: {grip_key}",
        "  open: TODO           # the raw value when fully open",
        "  closed: TODO",
        "",
        "language:",
        f"  keys: [{', '.join(texts)}]" if texts else "  value: TODO",
        "",
        "success:",
        f"  rule: {'last_reward  # or unknown' if has_reward else 'unknown'}",
        "",
        "cameras:",
    ]
    for r in images:
        name = r["path"].rsplit("/", 1)[-1]
        lines += [
            f"  {name}:",
            f"    image: {r['path']}      # {r['shape']} {r['encoding']}",
            f"    mount: {'wrist' if _WRIST.search(name) else 'fixed'}",
            "    intrinsics: unknown    # or {fx, fy, cx, cy} / {K: 3x3} / {file: camera_info.yaml}",
            "    extrinsics: unknown    # or {T_base_cam: 4x4} / {T_ee_cam: 4x4} / {key: a pose feature, format}",
        ]
    return "\n".join(lines) + "\n"
