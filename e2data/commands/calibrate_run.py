"""The work of `e2data calibrate run` below its options (``commands/calibrate.py``): given tracks or a detector's,
the --group-by groups, the per-episode and the pooled calibration runs, and the per-episode report (JSON and the
table). Nothing here parses a flag; every function returns what the command prints or writes."""

from __future__ import annotations

from .common import progress_bar


def load_detections(path: str | None) -> dict:
    """npz arrays named '<camera>' (every episode) or '<episode>/<camera>': (T,2) px, NaN = not detected."""
    if not path:
        return {}
    import numpy as np

    from ..errors import E2DataError

    try:
        with np.load(path) as z:
            return {k: np.asarray(z[k], dtype=np.float64) for k in z.files}
    except (OSError, ValueError) as exc:
        raise E2DataError(f"--detections {path}: cannot read an .npz of (T,2) pixel tracks ({exc})") from None


def _brief(record: dict) -> dict:
    """The per-episode provenance kept with each calibrated camera (the full record stays in the version)."""
    keep = (
        "method",
        "T_ee_cam",
        "T_base_cam",
        "focal_px",
        "focal_estimated",
        "residual_rot_deg",
        "residual_trans_mm",
        "reproj_px",
        "std_deg",
        "std_mm",
        "focal_std_rel",
        "group",
    )
    return {**{k: record[k] for k in keep if record.get(k) is not None}, "frames_used": len(record.get("frames", []))}


def detect(s, idx, cameras, det, min_confidence: float) -> dict:
    """'<episode>/<camera>' -> (T,2) px detected by ``det`` (NaN below ``min_confidence``), as --detections."""
    out = {}
    with progress_bar() as bar:
        task = bar.add_task("detecting the end-effector", total=len(idx) * len(cameras))
        for i in idx:
            ep = s.episode(i)
            for c in cameras:
                if c in ep.cameras:
                    out[f"{i}/{c}"] = det.track(ep.cameras[c], min_confidence)[0]
                bar.advance(task)
    return out


def group_episodes(s, idx: list[int], group_by: str | None) -> dict[str, list[int]]:
    """Group name -> the selected episodes with that value of ``group_by`` (SQL over the episode table);
    without it, each episode alone."""
    if not group_by:
        return {f"episode {i}": [i] for i in idx}
    from ..curation import sql

    expr = group_by.strip()
    con = sql.EpisodeSQL(s, needed=sql.referenced_tables(expr), columns=sql.tables.optional_columns(expr))
    _, rows = con.query(f"SELECT index, ({expr}) FROM episodes ORDER BY index", what=f"--group-by {group_by!r}")
    chosen, groups = set(idx), {}
    for i, value in rows:
        if i in chosen:
            groups.setdefault("null" if value is None else str(value), []).append(int(i))
    return groups


def _compare(ep, res) -> dict | None:
    """Error of the new result against the calibration in force in the store (median over steps)."""
    import numpy as np

    from .. import geometry

    cam = ep.cameras[res.camera]
    if not cam.calibrated or res.T is None:
        return None
    new = res.poses(ep.ee_pose)
    old = np.asarray(cam.pose, dtype=np.float64)
    rel = geometry.inv(old) @ new
    ang = np.degrees(geometry.rotation_angle(np.broadcast_to(np.eye(3), rel[:, :3, :3].shape), rel[:, :3, :3]))
    if res.wrist:  # compare mounts in the end-effector frame
        d = np.linalg.norm((geometry.inv(ep.ee_pose) @ old)[:, :3, 3] - res.T[:3, 3], axis=1)
    else:
        d = np.linalg.norm(old[:, :3, 3] - new[:, :3, 3], axis=1)
    f_old = float(np.median(cam.K[:, 0, 0]))
    return {
        "rot_deg": float(np.median(ang)),
        "trans_mm": float(np.median(d) * 1000.0),
        "focal_rel": float(res.K[0, 0] / f_old - 1.0) if res.K is not None else None,
        "against": cam.calibration.get("version", "source"),
    }


def run_episodes(s, idx: list[int], base, dets: dict):
    """Calibrate each episode of ``idx`` with the options ``base``. Returns (results [(episode, result)],
    to_write [(episode, {camera: arrays})], failure lines, number of cameras of episodes that failed whole)."""
    from dataclasses import replace

    from ..calibration.episode import calibrate_episode
    from ..errors import E2DataError, EpisodeError

    n_per_episode = len(base.fixed) + (1 if base.wrist else 0)
    results, to_write, failures, n_skipped = [], [], [], 0
    with progress_bar() as bar:
        task = bar.add_task("calibrating", total=len(idx))
        for i in idx:
            ep = s.episode(i)
            ep_dets = {c: v for c, v in dets.items() if "/" not in c}
            ep_dets.update({k.split("/", 1)[1]: v for k, v in dets.items() if k.split("/", 1)[0] == str(i)})

            def log(msg, _i=i):
                bar.update(task, description=f"episode {_i}: {msg}")

            try:
                r = calibrate_episode(ep, replace(base, detections=ep_dets), log=log)
            except E2DataError as exc:
                if not isinstance(exc, EpisodeError):
                    raise  # a user mistake (unknown camera, bad option): stop
                failures.append(str(exc))
                n_skipped += n_per_episode
                bar.advance(task)
                continue
            except Exception as exc:  # one episode's reconstruction crashed: report it and go on
                failures.append(f"episode {i} ({ep.source_id}): {type(exc).__name__}: {exc}")
                n_skipped += n_per_episode
                bar.advance(task)
                continue
            results.append((ep, r))
            failures += r.failures()
            good = _passed(ep, r)
            if good:
                to_write.append((ep, good))
            bar.advance(task)
    return results, to_write, failures, n_skipped


def _passed(ep, r) -> dict:
    """{camera: arrays to write} of the cameras of one episode's result that passed."""
    import numpy as np

    return {
        c: {
            "poses": res.poses(ep.ee_pose),
            "K": np.broadcast_to(res.K, (len(ep), 3, 3)).copy(),
            "record": _brief(res.record()),
        }
        for c, res in r.cameras.items()
        if res.ok
    }


def run_groups(s, idx: list[int], base, groups: dict[str, list[int]], tracks_of, systematic=None):
    """Pooled PnP of the fixed cameras per group (``calibration.pool``); returns what ``run_episodes``
    returns."""
    from ..calibration.groups import calibrate_groups, failure_lines
    from ..errors import E2DataError

    episodes = {i: s.episode(i) for i in idx}
    for i, ep in episodes.items():
        for c in base.fixed:
            if c not in ep.cameras:
                raise E2DataError(f"episode {i} ({ep.source_id}): no camera {c!r}; cameras: {', '.join(ep.cameras)}")
    with progress_bar() as bar:
        task = bar.add_task("calibrating", total=None)
        by_ep = calibrate_groups(
            episodes, groups, base, tracks_of, lambda msg: bar.update(task, description=msg), systematic
        )
    results, to_write = [], []
    for i in idx:
        ep, r = episodes[i], by_ep[i]
        results.append((ep, r))
        good = _passed(ep, r)
        if good:
            to_write.append((ep, good))
    return results, to_write, failure_lines(episodes, groups, base.fixed, by_ep), 0


def report(results, compare: bool) -> list[dict]:
    """The JSON-able per-episode report (also stored as provenance with a written version)."""
    report = []
    for ep, r in results:
        cams = {}
        for c, res in r.cameras.items():
            d = res.record()
            if compare and res.ok:
                d["compare"] = _compare(ep, res)
            cams[c] = d
        report.append(
            {
                "episode": ep.index,
                "id": ep.id,
                "source_id": ep.source_id,
                "seconds": round(r.seconds, 2),
                "scale_m_per_unit": r.scale,
                "timings": {k: round(v, 2) for k, v in r.timings.items()},
                "attempts": r.attempts,
                "cameras": cams,
            }
        )
    return report


def table(path: str, report: list[dict]):
    from rich.table import Table
    from rich.text import Text

    t = Table(title=f"calibration of {path}")
    for col in ("episode", "camera", "result", "method", "residual", "focal px", "frames", "compare", "time"):
        t.add_column(col)
    for rep in report:
        for c, d in rep["cameras"].items():
            resid = (
                f"{d['residual_rot_deg']:.3f} deg / {d['residual_trans_mm']:.2f} mm"
                if d.get("residual_rot_deg") is not None
                else (f"{d['reproj_px']:.2f} px" if d.get("reproj_px") else "-")
            )
            cmp = d.get("compare")
            cmp_s = f"{cmp['rot_deg']:.2f} deg / {cmp['trans_mm']:.1f} mm vs {cmp['against']}" if cmp else "-"
            t.add_row(
                f"{rep['episode']} {rep['id']}",
                c,
                Text("ok") if d["ok"] else Text("rejected", style="red"),
                d["method"] or "-",
                resid,
                f"{d['focal_px']:.1f}" if d.get("focal_px") else "-",
                str(len(d["frames"])),
                cmp_s,
                f"{rep['seconds']:.1f} s",
            )
    return t
