"""`e2data info`."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import StoreOpt, out, user_errors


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
def info(store: StoreOpt = None,
         as_json: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")] = False):
    """Summarise a store: episodes, steps, sources, tasks, robots, cameras and resolutions, success, size on disk."""
    import json
    from collections import Counter

    from rich.table import Table

    from ..store.reader import open_store

    s = open_store(store)
    recs = s.records()
    steps = sum(r["stop"] - r["start"] for r in recs)
    cams: dict[str, Counter] = {}
    calib = Counter()
    for seg in s.segments:
        for r in seg.records:
            for c, meta in r["cameras"].items():
                m = seg.cameras[c]
                ov = s.calibration_overlay and s.calibration_overlay.lookup(seg.name, c, r)  # e2data calibrate overlay
                if ov:
                    meta = {"calibrated": True, "calibration": ov.calibration}
                cams.setdefault(c, Counter())[f"{m['width']}x{m['height']} {m['encoding']}"] += 1
                calib[(c, meta.get("calibration", {}).get("version", "source") if meta.get("calibrated", True) else "uncalibrated")] += 1
    summary = {
        "store": s.path, "episodes": len(recs), "steps": steps,
        "sources": dict(Counter(r["source"] for r in recs)), "tasks": dict(Counter(r["task"] for r in recs)),
        "robots": dict(Counter(r["robot"] for r in recs)),
        "success": dict(Counter(str(r["success"]).lower() for r in recs)),
        "cameras": {c: dict(v) for c, v in cams.items()},
        "calibration": {f"{c}: {v}": n for (c, v), n in calib.items()},
        "calibration_in_force": s.calibration_overlay.name if s.calibration_overlay else "source",  # e2data calibrate
        "segments": len(s.segments), "size_bytes": s.size_bytes(),
    }
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    t = Table(title=f"e2data store {s.path}", show_header=False)
    t.add_row("episodes", str(summary["episodes"]))
    t.add_row("steps", str(steps))
    for key in ("sources", "robots", "tasks", "success", "calibration"):
        t.add_row(key, ", ".join(f"{k} ({v})" for k, v in summary[key].items()) or "-")
    t.add_row("calibration in force", summary["calibration_in_force"])  # e2data calibrate
    t.add_row("cameras", "; ".join(f"{c}: " + ", ".join(f"{k} ({n})" for k, n in v.items()) for c, v in summary["cameras"].items()) or "-")
    t.add_row("segments", str(summary["segments"]))
    t.add_row("size on disk", _human(summary["size_bytes"]))
    out.print(t)
