"""``e2data convert rlds --inspect``: the features of any RLDS dataset and a spec skeleton with every key filled
in that can be guessed from names, dtypes and shapes (what cannot be guessed is marked TODO), so a new
dataset's spec starts from its real layout."""

from __future__ import annotations

import re

from .rlds_reader import RldsDataset

_LANGUAGE = re.compile(r"(instruction|language|task|text|prompt)", re.I)
_WRIST = re.compile(r"(wrist|hand|gripper|eye_in_hand)", re.I)
_POSE = re.compile(r"(eef|ee_|end_effector|tcp|cartesian|tool|pose)", re.I)
_GRIPPER = re.compile(r"(gripper|finger)", re.I)


def feature_rows(rlds: RldsDataset) -> list[dict]:
    """One row per leaf feature: path, kind (Tensor, Image, Text, Scalar), dtype, shape, encoding, description."""
    rows = []
    for path, f in sorted(rlds.leaves.items()):
        dtype = getattr(f, "dtype", "")
        rows.append(
            {
                "path": path,
                "kind": type(f).__name__,
                "dtype": str(getattr(dtype, "name", dtype)),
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
    if pose:
        n = pose["shape"][-1] if pose["shape"] else 0
        fmt = {
            6: "euler        # TODO check: or rotvec",
            7: "quat_xyzw    # TODO check: or quat_wxyz",
            16: "matrix",
        }.get(n, "TODO")
        key = pose["path"] + ("" if n in (6, 7, 16) else "[0:TODO]")
        lines += [
            f"  key: {key}      # shape {pose['shape']}: {pose['description'][:80] or 'no description'}",
            f"  format: {fmt}",
            "  position_unit: m",
        ] + (["  euler_order: TODO   # scipy sequence, e.g. xyz"] if n == 6 else [])
    else:
        lines += [
            "  key: TODO            # a per-step end-effector pose feature, sliced: steps/observation/state[0:6]",
            "  format: TODO",
        ]
    lines += [
        "",
        "gripper:",
        f"  key: {grip['path'] if grip else 'TODO'}" + ("[0]" if grip and grip["shape"] == [1] else ""),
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
