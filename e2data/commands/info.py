"""`e2data info`."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import StoreOpt, json_option, out, user_errors


def register(app: typer.Typer) -> None:
    app.command("info", epilog="Example: e2data info --store store.zarr")(info)


def _human(n: int | None) -> str:
    if n is None:
        return "unknown"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024


@user_errors
def info(
    store: StoreOpt = None,
    as_json: json_option("Print machine-readable JSON.") = False,
    disk_usage: Annotated[
        bool, typer.Option("--disk-usage", help="Also add up the size of every file (slow on large or remote stores).")
    ] = False,
):
    """Summarise a store: episodes, steps, sources, tasks, robots, cameras and resolutions, success, data size
    (from the index; --disk-usage walks the files)."""
    import json
    from collections import Counter
    from operator import attrgetter

    from rich.table import Table

    from ..store.reader import open_store

    s = open_store(store)
    eps = s.index.episodes
    cams: dict[str, Counter] = {}
    calib = Counter()
    overlay = s.calibration_overlay  # e2data calibrate
    # episodes whose cameras are calibrated alike, grouped in C: those of one segment with one camera record
    # (the index shares equal records), or each episode alone where a calibration version is in force
    if s.calibrations_in_force:
        groups = list(map(id, eps))
    else:
        groups = list(zip(map(attrgetter("segment.name"), eps), map(id, map(attrgetter("cameras"), eps))))
    one_of = dict(zip(groups, eps))  # an episode of each group
    seen = Counter()  # (segment, camera, calibration version) -> episodes
    counted = Counter(groups)
    for group, n in counted.items():
        e = one_of[group]
        for c in e.cameras:
            calibrated, calibration = s.camera_calibrated(e, c)  # with the calibration in force
            seen[(e.segment.name, c, calibration.get("version", "source") if calibrated else "uncalibrated")] += n
    # robot masks: the segments that hold a camera's robot_mask array (metadata documents only, no zarr)
    pairs = sorted({(one_of[g].segment.name, c) for g in counted for c in one_of[g].cameras})
    masked = {p for p, held in zip(pairs, s.holds_arrays([(g, f"cameras/{c}/robot_mask") for g, c in pairs])) if held}
    mask_cams, mask_eps = Counter(), 0
    for g, n in counted.items():
        with_mask = [c for c in one_of[g].cameras if (one_of[g].segment.name, c) in masked]
        mask_cams.update({c: n for c in with_mask})
        mask_eps += n * bool(with_mask)
    for (segment, c, version), n in seen.items():
        m = s.index.segments[segment].cameras[c]
        cams.setdefault(c, Counter())[f"{m.width}x{m.height} {m.encoding}"] += n
        calib[(c, version)] += n
    summary = {
        "store": s.path,
        "episodes": len(eps),
        "steps": s.index.steps,
        "sources": dict(Counter(map(attrgetter("source"), eps))),
        "tasks": dict(Counter(map(attrgetter("task"), eps))),
        "robots": dict(Counter(map(attrgetter("robot"), eps))),
        "success": {str(k).lower(): n for k, n in Counter(map(attrgetter("success"), eps)).items()},
        "cameras": {c: dict(v) for c, v in cams.items()},
        "calibration": {f"{c}: {v}": n for (c, v), n in calib.items()},
        "calibration_in_force": overlay.name if overlay else "source",  # e2data calibrate
        "uncalibrated": {c: n for (c, v), n in calib.items() if v == "uncalibrated"},  # episodes per camera
        "robot_mask": {"episodes": mask_eps, "cameras": dict(mask_cams)},  # episodes with masks, in all / per camera
        "segments": len(s.index.segments),
        "duplicates_hidden": len(s.index.duplicates),
        "data_bytes": s.index.bytes,
    }
    if disk_usage:
        summary["disk_bytes"] = s.size_bytes()
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    t = Table(title=f"e2data store {s.path}", show_header=False)
    t.add_row("episodes", str(summary["episodes"]))
    t.add_row("steps", str(summary["steps"]))
    for key in ("sources", "robots", "tasks", "success", "calibration"):
        t.add_row(key, ", ".join(f"{k} ({v})" for k, v in summary[key].items()) or "-")
    t.add_row("calibration in force", summary["calibration_in_force"])  # e2data calibrate
    if summary["uncalibrated"]:  # targets masked until `e2data calibrate` covers them
        t.add_row(
            "uncalibrated",
            ", ".join(f"{c} ({n} of {sum(cams[c].values())} episodes)" for c, n in summary["uncalibrated"].items())
            + ": targets masked; see e2data calibrate",
        )
    t.add_row(
        "cameras",
        "; ".join(f"{c}: " + ", ".join(f"{k} ({n})" for k, n in v.items()) for c, v in summary["cameras"].items())
        or "-",
    )
    if mask_eps:
        t.add_row(
            "robot masks",
            f"{mask_eps} of {len(eps)} episodes: " + ", ".join(f"{c} ({n})" for c, n in mask_cams.items()),
        )
    t.add_row("segments", str(summary["segments"]))
    if summary["duplicates_hidden"]:
        t.add_row("duplicates hidden", f"{summary['duplicates_hidden']} (see e2data validate)")
    t.add_row("data size", _human(summary["data_bytes"]) + " (frames + arrays, from the index)")
    if disk_usage:
        t.add_row("size on disk", _human(summary["disk_bytes"]))
    out.print(t)
