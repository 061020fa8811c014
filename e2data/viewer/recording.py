"""Build rerun recordings of stored episodes (``e2data view episode``) and of a whole store (``e2data view store``).

Frames and conventions, converted here once:

* ``world`` is the episode's base frame (metres), Z up. Every transform logged is ``T_base_x``
  (child -> parent) as translation + 3x3 rotation, exactly the store's float64 values (rerun keeps float32).
* Cameras are OpenCV cameras: ``Pinhole(camera_xyz=RDF)`` (x right, y down, z forward), ``T_base_cam`` as the
  entity's transform. rerun puts pixel centres at (0.5, 0.5), e2data (OpenCV) at (0, 0): the principal
  point logged is the stored one + 0.5 px and every 2D position logged is the OpenCV pixel + 0.5 px.
  Focal lengths are the stored ones.
* Frames are logged as ``EncodedImage`` with the stored JPEG/PNG bytes, never decoded or re-encoded (a
  video-coded camera's frames are decoded, each GOP once, and logged as JPEG at quality 95); a
  camera's robot mask (where recorded) as a ``SegmentationImage`` over it, labels named (``masks``).
* Timelines: ``step`` (sequence = step index in the episode) and ``time`` (duration, the stored timestamps
  in seconds). ``--every N`` logs every N-th step with its true step index and time.

Everything per step is logged column-wise (``send_columns``), so a 500-step, 3-camera episode is a few
hundred chunks and opens in well under a second after the store is read.
"""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import rerun as rr

from .. import targets
from ..errors import E2DataError
from ..validate import step_flags, validate_episode
from . import paths
from .masks import log_robot_mask
from .overlay import EE_COLOR, OFF_COLOR, PATH_COLOR, camera_overlay, openness_colors

MEDIA_TYPES = {"jpeg": "image/jpeg", "png": "image/png"}


def image_blobs(cam, steps) -> tuple[list[bytes], str]:
    """(encoded images of ``steps``, their media type): the stored JPEG/PNG bytes, or a video-coded camera's
    frames decoded and encoded as JPEG (quality 95)."""
    if cam.video:
        from ..images import encode

        return [encode(f, "jpeg", 95) for f in cam.frames(steps)], "image/jpeg"
    return [cam.encoded(int(t)) for t in steps], MEDIA_TYPES.get(cam.encoding, "image/jpeg")


AXIS_LENGTH = 0.05  # m, end-effector axes
CMD_AXIS_LENGTH = 0.03  # m, commanded end-effector axes
TRAIL = 100  # steps of past trajectory drawn at each step (the full path is drawn faintly)
OK_COLOR = 0x4CAF50FF
FAIL_COLOR = 0xEF5350FF


def rerun_K(K: np.ndarray) -> np.ndarray:
    """OpenCV intrinsics (pixel centres at integers) -> rerun's (pixel centres at +0.5)."""
    K = np.array(K, dtype=np.float64, copy=True)
    K[..., 0, 2] += 0.5
    K[..., 1, 2] += 0.5
    return K


def rerun_px(uv: np.ndarray) -> np.ndarray:
    """OpenCV pixel coordinates -> rerun 2D coordinates."""
    return np.asarray(uv, dtype=np.float64) + 0.5


def select_cameras(ep, cameras) -> list[str]:
    names = list(ep.cameras)
    if not cameras:
        return names
    unknown = [c for c in cameras if c not in ep.cameras]
    if unknown:
        raise E2DataError(f"episode {ep.index}: --cameras {unknown[0]!r}: expected one of {', '.join(names)}")
    return list(cameras)


def select_steps(T: int, every: int) -> np.ndarray:
    if every < 1:
        raise E2DataError(f"--every {every}: expected a step count >= 1")
    return np.arange(0, T, every, dtype=np.int64)


def _constant(a: np.ndarray) -> bool:
    return bool(len(a) and np.all(a == a[:1]))


def _idx(steps: np.ndarray, ts: np.ndarray) -> list:
    return [
        rr.TimeColumn("step", sequence=steps),
        rr.TimeColumn("time", duration=np.asarray(ts[steps], dtype=np.float64)),
    ]


def _rows(arrays: list[np.ndarray]) -> tuple[np.ndarray, list[int]]:
    """Ragged rows -> (concatenated, lengths) for ``.partition``."""
    lengths = [len(a) for a in arrays]
    flat = (
        np.concatenate(arrays)
        if arrays and sum(lengths)
        else np.zeros((0,) + (arrays[0].shape[1:] if arrays else (2,)))
    )
    return flat, lengths


def _series(rec, path: str, idx, values: np.ndarray, names: list[str], colors=None) -> None:
    rec.log(path, rr.SeriesLines(names=names, **({"colors": colors} if colors is not None else {})), static=True)
    rec.send_columns(path, idx, rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))


# --------------------------------------------------------------------------- one episode
def log_episode(
    rec: rr.RecordingStream, ep, cameras=None, every: int = 1, trail: int = TRAIL, progress=None
) -> list[str]:
    """Log episode view ``ep`` into ``rec``; returns the cameras logged. ``progress(n)`` is called once for
    the episode-wide entities and once per camera."""
    cams = select_cameras(ep, cameras)
    T = len(ep)
    steps = select_steps(T, every)
    ts = np.asarray(ep.timestamps, dtype=np.float64)
    idx = _idx(steps, ts)
    E = np.asarray(ep.ee_pose, dtype=np.float64)
    pos = E[:, :3, 3]
    spec = targets.TargetSpec.from_attrs(ep.target_spec)
    H, stride = spec.horizon, spec.stride

    flags = {k: v for k, v in step_flags(ep).items() if ":" not in k or k.split(":")[0] in cams}
    rec.log(
        paths.INFO,
        rr.TextDocument(_episode_markdown(ep, cams, flags, every), media_type=rr.MediaType.MARKDOWN),
        static=True,
    )
    rec.log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # end-effector, its commanded pose, gripper
    rec.log(paths.EE, rr.TransformAxes3D(AXIS_LENGTH), static=True)
    rec.send_columns(paths.EE, idx, rr.Transform3D.columns(translation=pos[steps], mat3x3=E[steps, :3, :3]))
    g = np.asarray(ep.gripper, dtype=np.float64)
    rec.send_columns(
        paths.EE_GRIPPER,
        idx,
        rr.Points3D.columns(
            positions=np.zeros((len(steps), 3)),
            radii=0.004 + 0.012 * g[steps],
            colors=openness_colors(g[steps]),
            labels=[f"gripper {x:.2f}" for x in g[steps]],
        ),
    )
    if ep.ee_pose_cmd is not None:
        Ec = np.asarray(ep.ee_pose_cmd, dtype=np.float64)
        rec.log(paths.EE_CMD, rr.TransformAxes3D(CMD_AXIS_LENGTH), static=True)
        rec.send_columns(
            paths.EE_CMD, idx, rr.Transform3D.columns(translation=Ec[steps, :3, 3], mat3x3=Ec[steps, :3, :3])
        )

    # trajectories: the whole path faintly, the recent past and the measured future over the target horizon
    rec.log(paths.TRAJ_FULL, rr.LineStrips3D([pos], colors=[(150, 150, 150)], radii=0.001), static=True)
    past = [pos[max(0, t - trail) : t + 1] for t in steps]
    future = [pos[t : min(T, t + H * stride + 1)] for t in steps]
    rec.log(paths.TRAJ_PAST, rr.LineStrips3D.from_fields(colors=[(90, 160, 255)], radii=0.002), static=True)
    rec.send_columns(paths.TRAJ_PAST, idx, rr.LineStrips3D.columns(strips=past))
    rec.log(paths.TRAJ_FUTURE, rr.LineStrips3D.from_fields(colors=[PATH_COLOR], radii=0.002), static=True)
    rec.send_columns(paths.TRAJ_FUTURE, idx, rr.LineStrips3D.columns(strips=future))

    # gripper plots
    _series(rec, paths.GRIPPER_MEASURED, idx, g[steps], ["measured"], [(90, 160, 255)])
    if ep.gripper_cmd is not None:
        _series(
            rec,
            paths.GRIPPER_COMMANDED,
            idx,
            np.asarray(ep.gripper_cmd, dtype=np.float64)[steps],
            ["commanded"],
            [(255, 160, 40)],
        )

    _log_checks(rec, flags, ts)
    if progress:
        progress(1)
    for name in cams:
        _log_camera(rec, ep, ep.cameras[name], steps, idx, pos)
        if progress:
            progress(1)
    return cams


def _log_camera(rec, ep, cam, steps, idx, pos) -> None:
    path = paths.camera(cam.name)
    pose = np.asarray(cam.pose, dtype=np.float64)
    K = rerun_K(cam.K)
    # Transform T_base_cam: static when the camera does not move in this episode.
    if _constant(pose):
        rec.log(path, rr.Transform3D(translation=pose[0, :3, 3], mat3x3=pose[0, :3, :3]), static=True)
    else:
        rec.send_columns(path, idx, rr.Transform3D.columns(translation=pose[steps, :3, 3], mat3x3=pose[steps, :3, :3]))
    dist = np.linalg.norm(pos - pose[:, :3, 3], axis=-1)
    plane = float(np.clip(0.25 * np.median(dist), 0.03, 1.0))
    # (the viewer needs the resolution in the same row as image_from_camera)
    rec.log(path, rr.Pinhole.from_fields(camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=plane), static=True)
    res = [float(cam.width), float(cam.height)]
    if _constant(K):
        rec.log(path, rr.Pinhole.from_fields(image_from_camera=K[0], resolution=res), static=True)
    else:
        rec.send_columns(path, idx, rr.Pinhole.columns(image_from_camera=K[steps], resolution=[res] * len(steps)))

    blobs, media = image_blobs(cam, steps)
    rec.send_columns(paths.image(cam.name), idx, rr.EncodedImage.columns(blob=blobs, media_type=[media] * len(steps)))
    log_robot_mask(rec, cam, steps, idx)

    # 2D overlay: measured EE + D_r-decoded stored targets, markers for what falls outside
    ov = camera_overlay(ep, cam, steps)
    ee_in, t_in, valid = ov.ee_inside, ov.tgt_inside, ov.tgt_valid
    n = len(steps)
    flat, lens = _rows([rerun_px(ov.ee_uv[i : i + 1]) if ee_in[i] else np.zeros((0, 2)) for i in range(n)])
    rec.log(
        paths.overlay(cam.name, "ee"),
        rr.Points2D.from_fields(colors=[EE_COLOR], radii=rr.Radius.ui_points(5.0), draw_order=30.0),
        static=True,
    )
    rec.send_columns(paths.overlay(cam.name, "ee"), idx, rr.Points2D.columns(positions=flat).partition(lens))

    sel = [np.flatnonzero(valid[i] & t_in[i]) for i in range(n)]
    flat, lens = _rows([rerun_px(ov.tgt_uv[i, s]) for i, s in enumerate(sel)])
    cols = (
        np.concatenate([openness_colors(ov.tgt_open[i, s]) for i, s in enumerate(sel)])
        if n
        else np.zeros((0, 3), np.uint8)
    )
    rec.log(
        paths.overlay(cam.name, "targets"),
        rr.Points2D.from_fields(radii=rr.Radius.ui_points(3.0), draw_order=20.0),
        static=True,
    )
    rec.send_columns(
        paths.overlay(cam.name, "targets"), idx, rr.Points2D.columns(positions=flat, colors=cols).partition(lens)
    )
    strips = [
        rerun_px(np.concatenate([ov.ee_uv[i : i + 1] if ee_in[i] else np.zeros((0, 2)), ov.tgt_uv[i, s]]))
        for i, s in enumerate(sel)
    ]
    rec.log(
        paths.overlay(cam.name, "target_path"),
        rr.LineStrips2D.from_fields(colors=[PATH_COLOR], radii=rr.Radius.ui_points(1.0), draw_order=10.0),
        static=True,
    )
    rec.send_columns(paths.overlay(cam.name, "target_path"), idx, rr.LineStrips2D.columns(strips=strips))

    # off-image / behind-camera markers on the border, labelled for the end-effector
    ee_edge, tgt_edge = ov.ee_edge(), ov.tgt_edge()
    pts, labels = [], []
    for i in range(n):
        off = np.flatnonzero(valid[i] & ~t_in[i])
        p = [tgt_edge[i, off]]
        behind = int((ov.tgt_z[i, off] <= 0).sum())
        lab = [""] * len(off)  # one label for all the targets, on the first marker
        if len(off):
            lab[0] = f"{len(off)}/{int(valid[i].sum())} targets off-image" + (f" ({behind} behind)" if behind else "")
        if not ee_in[i]:
            p.insert(0, ee_edge[i : i + 1])
            lab.insert(0, "EE behind camera" if ov.ee_z[i] <= 0 else "EE off-image")
        pts.append(rerun_px(np.concatenate(p)))
        labels.append(lab)
    flat, lens = _rows(pts)
    rec.log(
        paths.overlay(cam.name, "off_image"),
        rr.Points2D.from_fields(colors=[OFF_COLOR], radii=rr.Radius.ui_points(6.0), draw_order=40.0),
        static=True,
    )
    rec.send_columns(
        paths.overlay(cam.name, "off_image"),
        idx,
        rr.Points2D.columns(positions=flat, labels=[x for lab in labels for x in lab]).partition(lens),
    )

    frac = np.array([(valid[i] & t_in[i]).sum() / max(1, valid[i].sum()) for i in range(n)])
    _series(
        rec,
        paths.visible_plot(cam.name),
        idx,
        np.stack([ee_in.astype(np.float64), frac], axis=1),
        [f"{cam.name}: EE in image", f"{cam.name}: targets in image"],
    )

    # the stored target components at the end of the horizon (k = H)
    y = np.asarray(cam.targets[steps][:, -1], dtype=np.float64)
    names = list(targets.COMPONENTS)
    _series(
        rec, paths.targets_plot(cam.name, "translation"), idx, y[:, targets.TRANSLATION], names[targets.TRANSLATION]
    )
    _series(rec, paths.targets_plot(cam.name, "rotation"), idx, y[:, targets.ROTATION], names[targets.ROTATION])
    _series(rec, paths.targets_plot(cam.name, "gripper"), idx, y[:, targets.GRIPPER], ["gripper target"])


def _log_checks(rec, flags: dict[str, np.ndarray], ts: np.ndarray) -> None:
    """Per-step validation flags: a state lane per check (logged at each change) and the failing count."""
    T = len(ts)
    for name, ok in flags.items():
        ok = np.asarray(ok, dtype=bool)
        change = np.flatnonzero(np.concatenate([[True], ok[1:] != ok[:-1]]))
        path = paths.check(name)
        rec.log(
            path,
            rr.StateConfiguration(
                values=["ok", "FAIL"], labels=[f"{name}: ok", f"{name}: FAIL"], colors=[OK_COLOR, FAIL_COLOR]
            ),
            static=True,
        )
        rec.send_columns(
            path, _idx(change, ts), rr.StateChange.columns(state=["ok" if ok[i] else "FAIL" for i in change])
        )
    failing = np.zeros(T) if not flags else np.sum([~np.asarray(v, dtype=bool) for v in flags.values()], axis=0)
    _series(rec, paths.FAILING, _idx(np.arange(T), ts), failing.astype(np.float64), ["failing checks"], [(239, 83, 80)])


def _episode_markdown(ep, cams, flags, every) -> str:
    spec = ep.target_spec
    T = len(ep)
    ts = np.asarray(ep.timestamps)
    dur = float(ts[-1] - ts[0]) if T > 1 else 0.0
    lines = [f"## Episode {ep.index}: `{ep.source}:{ep.source_id}`", "", "| | |", "|---|---|"]
    for lang in ep.language or [""]:
        lines.append(f"| language | {_md(lang)} |")
    lines += [
        f"| source | {_md(ep.source)} |",
        f"| task | {_md(ep.task)} |",
        f"| robot | {_md(ep.robot)} |",
        f"| success | {'unknown' if ep.success is None else str(ep.success).lower()} |",
        f"| steps | {T} ({dur:.2f} s){'' if every == 1 else f', every {every}th logged'} |",
        f"| targets | horizon {spec.get('horizon')}, stride {spec.get('stride')}; "
        "2D points decoded from the stored targets with D_r |",
        f"| store | `{_md(ep.store.path)}` segment `{ep.segment}` |",
        "",
        "### Cameras",
        "",
        "| camera | size | frames | wrist | calibrated | calibration | robot mask |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cams:
        cam = ep.cameras[c]
        enc = cam.encoding + (f" q{cam.quality}" if cam.quality else "")
        cal = "; ".join(f"{k}: {v}" for k, v in (cam.calibration or {}).items()) or "-"
        lines.append(
            f"| {c} | {cam.width}x{cam.height} | {enc} | {'yes' if cam.wrist else 'no'} | "
            f"{'yes' if cam.calibrated else '**NO**'} | {_md(cal)} | "
            f"{'no' if ep.recorded(f'cameras/{c}/robot_mask') is None else 'yes'} |"
        )
    lines += ["", "### Checks", ""]
    bad = {k: int((~np.asarray(v, dtype=bool)).sum()) for k, v in flags.items()}
    if not any(bad.values()):
        lines.append(f"All {len(flags)} per-step checks pass at every step.")
    for k, n in bad.items():
        if n:
            lines.append(f"- {_md(k)}: fails at {n} of {T} steps")
    if ep.metadata:
        lines += ["", "### Metadata", "", "```json", json.dumps(ep.metadata, indent=1, default=str)[:4000], "```"]
    return "\n".join(lines)


def _md(s) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


# --------------------------------------------------------------------------- a whole store
def log_store(rec: rr.RecordingStream, store, indices, checks: bool = True, progress=None) -> list[str]:
    """Summary across episodes on an ``episode`` timeline: each episode's EE path, every camera's pose, K and
    first frame (calibration outliers jump out), per-episode plots (steps, success, failed checks) and
    text; static camera positions of all episodes. Returns the camera names seen."""
    rec.log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    cam_positions: dict[str, list] = {}
    seen: list[str] = []
    sources, tasks, success, steps_total, nfail = Counter(), Counter(), Counter(), 0, 0
    rec.log(f"{paths.STORE_PLOTS}/steps", rr.SeriesPoints(names=["steps"], markers="circle"), static=True)
    rec.log(f"{paths.STORE_PLOTS}/success", rr.SeriesPoints(names=["success (1/0)"], markers="diamond"), static=True)
    if checks:
        rec.log(
            f"{paths.STORE_PLOTS}/failed_checks", rr.SeriesPoints(names=["failed checks"], markers="cross"), static=True
        )
    for i in indices:
        ep = store.episode(i)
        rec.set_time("episode", sequence=int(i))
        T = len(ep)
        steps_total += T
        sources[ep.source] += 1
        tasks[ep.task] += 1
        success[str(ep.success).lower()] += 1
        E = np.asarray(ep.ee_pose, dtype=np.float64)
        rec.log(paths.STORE_EPISODE_PATH, rr.LineStrips3D([E[:, :3, 3]], colors=[PATH_COLOR], radii=0.002))
        for c in seen:
            if c not in ep.cameras:
                rec.log(paths.camera(c), rr.Clear(recursive=True))
        for c, cam in ep.cameras.items():
            if c not in seen:
                seen.append(c)
            pose, K = np.asarray(cam.pose[0], dtype=np.float64), rerun_K(cam.K[0])
            rec.log(paths.camera(c), rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
            rec.log(
                paths.camera(c),
                rr.Pinhole(
                    image_from_camera=K,
                    resolution=[cam.width, cam.height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.1,
                ),
            )
            (blob,), media = image_blobs(cam, [0])
            rec.log(paths.image(c), rr.EncodedImage(contents=blob, media_type=media))
            if not cam.wrist:
                cam_positions.setdefault(c, []).append((int(i), pose[:3, 3]))
        rec.log(f"{paths.STORE_PLOTS}/steps", rr.Scalars(float(T)))
        if ep.success is not None:
            rec.log(f"{paths.STORE_PLOTS}/success", rr.Scalars(float(ep.success)))
        fails = validate_episode(ep, decode_frames="none") if checks else []
        if checks:
            nfail += bool(fails)
            rec.log(f"{paths.STORE_PLOTS}/failed_checks", rr.Scalars(float(len(fails))))
        text = [
            f"## Episode {i}: `{ep.source}:{ep.source_id}`",
            "",
            f"- task: {_md(ep.task)}",
            f"- language: {_md('; '.join(ep.language))}",
            f"- steps: {T}",
            f"- success: {'unknown' if ep.success is None else str(ep.success).lower()}",
            "- cameras: "
            + ", ".join(f"{c} ({'calibrated' if cam.calibrated else 'UNCALIBRATED'})" for c, cam in ep.cameras.items()),
        ]
        if checks:
            text += ["", "### Failed checks" if fails else "All checks pass.", ""] + [
                f"- {_md(f.check)}: {_md(f.message)}" for f in fails
            ]
        rec.log(paths.INFO, rr.TextDocument("\n".join(text), media_type=rr.MediaType.MARKDOWN))
        if progress:
            progress(1)
    for c, items in cam_positions.items():
        rec.log(
            f"{paths.STORE_CAMERA_POSITIONS}/{paths._part(c)}",
            rr.Points3D([p for _, p in items], labels=[f"{c} ep {i}" for i, _ in items], radii=0.01),
            static=True,
        )
    n = len(indices)
    summary = [
        f"## Store `{_md(store.path)}`",
        "",
        f"{n} episodes shown, {steps_total} steps.",
        "",
        "| | |",
        "|---|---|",
        "| sources | " + ", ".join(f"{k} ({v})" for k, v in sources.items()) + " |",
        "| tasks | " + ", ".join(f"{_md(k)} ({v})" for k, v in tasks.items()) + " |",
        "| success | " + ", ".join(f"{k} ({v})" for k, v in success.items()) + " |",
        "| cameras | " + ", ".join(seen) + " |",
    ]
    if checks:
        summary.append(f"| episodes failing a check | {nfail} of {n} |")
    rec.log("store_info", rr.TextDocument("\n".join(summary), media_type=rr.MediaType.MARKDOWN), static=True)
    return seen
