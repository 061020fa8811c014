"""The fixed cameras of a store's episodes, calibrated group by group (``pool.calibrate_group`` per group and
camera): the episodes' detections gathered into tracks, the result applied to every episode that agrees
with its group's pose, and one line per failure (a reason shared by a group's episodes is one line).
"""

from __future__ import annotations

import numpy as np

from . import gates
from .pool import METHOD_POOLED, EpisodeFit, GroupResult, Track, calibrate_group


def calibrate_groups(episodes: dict, groups: dict[str, list[int]], opts, tracks_of, log=None, systematic=None) -> dict:
    """Calibrate ``opts.fixed`` cameras (``episode.Options``) by pooled PnP per group. ``episodes``: store index
    -> ``reader.EpisodeView``; ``groups``: name -> store indices; ``tracks_of(ep, camera)`` -> (T,2) px of
    the end-effector point (NaN = not detected); ``systematic(width)`` -> (px, relative scale): the error the
    detections in an image that wide may share (``calibrate_group``'s ``systematic_px``/``systematic_scale``;
    None: ``BIAS_MIN_PX`` and no scale). Returns store index -> ``EpisodeCalibration``."""
    import time

    from ..errors import EpisodeError
    from .episode import CameraCalibration, EpisodeCalibration, _constant_K, visible_fraction

    say = log or (lambda msg: None)
    estimate = opts.intrinsics == "estimate"
    g = opts.gates
    results = {i: EpisodeCalibration(i, episodes[i].source_id, {}) for idx in groups.values() for i in idx}

    def failed(i, c, message):
        results[i].cameras[c] = CameraCalibration(c, False, False, message, method=METHOD_POOLED)

    for name, idx in groups.items():
        for c in opts.fixed:
            t0 = time.perf_counter()
            tracks, Ks = [], {}
            for i in idx:
                ep = episodes[i]
                ee = np.asarray(ep.ee_pose, dtype=np.float64)
                try:
                    Ks[i] = _constant_K(ep, c)
                except EpisodeError as exc:
                    failed(i, c, f"{exc.field}: {exc.expected}")
                    continue
                say(f"group {name}: {c}: detections of episode {i}")
                uv = np.asarray(tracks_of(ep, c), dtype=np.float64)
                if uv.shape != (len(ee), 2):
                    del Ks[i]
                    failed(i, c, f"detections/{c}: shape ({len(ee)}, 2) (one pixel per step), got {uv.shape}")
                    continue
                tracks.append(Track(i, ee[:, :3, 3], uv, str(ep.task or "")))
            cams = {(episodes[i].cameras[c].width, episodes[i].cameras[c].height) for i in Ks}
            ref = next(iter(Ks.values()), None)
            if len(cams) > 1 or (
                ref is not None and not estimate and any(not np.allclose(k, ref, rtol=1e-6) for k in Ks.values())
            ):
                for i in Ks:
                    failed(
                        i,
                        c,
                        f"the episodes of group {name!r} store different image sizes or K for it: "
                        "group by camera setup",
                    )
                continue
            if ref is None:
                continue
            W, H = cams.pop()
            say(f"group {name}: {c}: pooled PnP of {len(tracks)} episodes")
            bias, scale = systematic(W) if systematic else (None, None)
            try:
                res = calibrate_group(tracks, ref, W, H, estimate, g, name, bias, scale, opts.fit_track_scale)
            except Exception as exc:  # one group's solve crashed: report it for its episodes and go on
                res = GroupResult(name, False, f"pooled PnP crashed: {type(exc).__name__}: {exc}")
                res.fits = {t.episode: EpisodeFit(int(t.ok.sum()), float("nan"), 0.0, False) for t in tracks}
            n_kept = len(res.fits) - len(res.outliers)
            for t in tracks:
                i, ep = t.episode, episodes[t.episode]
                fit = res.fits.get(i)
                if fit is None:
                    failed(
                        i,
                        c,
                        f"no end-effector detection in its frames: nothing shows it shares the pose of group {name!r}",
                    )
                    continue
                if not res.ok:  # the group's pose failed: no episode of it is calibrated
                    fail = res.message
                elif i in res.outliers:
                    fail = (
                        gates.episode_agrees(fit.median_px, fit.inlier_fraction, fit.detections, name, n_kept, g)
                        or f"set aside while solving group {name!r} (it disagreed with an earlier pose of the group)"
                    )
                else:
                    vis = visible_fraction(res.K, res.T_base_cam, t.p_base, W, H)
                    fail = gates.visible(vis, g)
                results[i].cameras[c] = CameraCalibration(
                    c,
                    False,
                    fail is None,
                    fail or "",
                    T=res.T_base_cam,
                    K=res.K,
                    focal_estimated=estimate,
                    method=METHOD_POOLED,
                    reproj_px=res.rms_px,
                    frames=[int(s) for s in np.flatnonzero(t.ok)],
                    extra={**res.record(), "episode_median_px": fit.median_px, "episode_detections": fit.detections},
                )
            dt = time.perf_counter() - t0
            for i in idx:
                results[i].seconds += dt / max(len(idx), 1)
    return results


def tracks_source(detections: dict, detector, min_confidence: float):
    """``tracks_of(ep, camera)`` for ``calibrate_groups``: the detector's (``detector.Detector``, NaN below
    ``min_confidence``) when given, else the array '<episode>/<camera>' or '<camera>' of ``detections`` (the
    --detections .npz), else none (all NaN)."""

    def tracks_of(ep, c):
        if detector is not None:
            return detector.track(ep.cameras[c], min_confidence)[0]
        found = detections.get(f"{ep.index}/{c}", detections.get(c))
        return np.full((len(ep), 2), np.nan) if found is None else found

    return tracks_of


def _ranges(indices: list[int]) -> str:
    """[0, 1, 2, 5] -> '0:3,5'."""
    parts, idx, k = [], sorted(indices), 0
    while k < len(idx):
        m = k
        while m + 1 < len(idx) and idx[m + 1] == idx[m] + 1:
            m += 1
        parts.append(str(idx[k]) if m == k else f"{idx[k]}:{idx[m] + 1}")
        k = m + 1
    return ",".join(parts)


def failure_lines(episodes: dict, groups: dict[str, list[int]], cameras, results: dict) -> list[str]:
    """One line per rejected camera of an episode (``results`` of ``calibrate_groups``); a reason shared by
    several episodes of a group (the group's pose failed a gate) is one line for the group."""
    from collections import Counter

    from ..errors import EpisodeError

    lines = []
    for name, members in groups.items():
        for c in cameras:
            msgs = {i: results[i].cameras[c].message for i in members if not results[i].cameras[c].ok}
            counts = Counter(msgs.values())
            for m, n in counts.items():
                if n > 1:
                    lines.append(f"group {name!r} (episodes {_ranges([i for i in msgs if msgs[i] == m])}): {c}: {m}")
            lines += [
                str(EpisodeError(f"{i} ({episodes[i].source_id})", c, m)) for i, m in msgs.items() if counts[m] == 1
            ]
    return lines
