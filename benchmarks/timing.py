"""Timing helpers shared by the benchmark scripts (imported as ``timing``: a script's own folder is on sys.path)."""

from __future__ import annotations

import os
import statistics
import time


def timed(fn):
    """(fn(), wall seconds, CPU seconds of this process)."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def best(fn, repeat: int = 3) -> float:
    """The fastest wall time of ``repeat`` calls of ``fn`` (the least disturbed by a shared machine)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def load() -> str:
    """The 1-minute load average, to print beside every number measured on a shared machine."""
    return f"load {os.getloadavg()[0]:.1f}"


def writer_phases(episodes: int, phases: dict[str, float] | None = None) -> str:
    """The store writer's CPU ms per episode by phase, largest first: ``phases`` (CPU seconds per phase), by
    default those of the active profile (``e2data.profiling.active()``: the benchmark calls
    ``profiling.enable()`` before converting); ``normalise`` (the episode's checks) is paid by the converter
    measured alone too."""
    if phases is None:
        from e2data import profiling

        profile = profiling.active()
        phases = {} if profile is None else profile.phases
    per = {phase: spent * 1000 / max(episodes, 1) for phase, spent in phases.items()}
    inside = sum(ms for phase, ms in per.items() if phase != "normalise")
    return f"in write() {inside:.1f} ms besides normalise: " + ", ".join(
        f"{phase} {ms:.1f}" for phase, ms in sorted(per.items(), key=lambda kv: -kv[1])
    )


def print_rounds(rounds, episodes: int) -> None:
    """``rounds``: (converter alone (n, wall, cpu), conversion (report, wall, cpu), load, the writer's CPU seconds
    per phase in that conversion). Per round: conversion / converter alone by CPU (steps per core-second) and by
    wall time, the writer's CPU per episode (the conversion's CPU minus the converter's, all of it: store set-up,
    pipeline, writer) and its phases inside ``StoreWriter.write``; then the median ratios (the writer's
    contract: >= 0.7x) and the ratio of the least CPU each took in any round."""
    cpu_ratios, wall_ratios = [], []
    for i, ((n_tr, w_tr, c_tr), (report, w_conv, c_conv), at, phases) in enumerate(rounds):
        cpu_ratios.append((report.steps / c_conv) / (n_tr / c_tr))
        wall_ratios.append((report.steps / w_conv) / (n_tr / w_tr))
        per_ep = (c_conv - c_tr) / max(report.written, 1) * 1000
        print(
            f"round {i + 1} ({at}): conversion / converter alone {cpu_ratios[-1]:.2f}x by CPU, {wall_ratios[-1]:.2f}x "
            f"by wall; CPU ms per episode: the writer {per_ep:.1f} (converter alone {c_tr / episodes * 1000:.1f}); "
            f"{writer_phases(report.written, phases)}"
        )
    # contention on a shared machine only adds CPU time: the least CPU of each over the rounds is the least disturbed
    best = (rounds[0][1][0].steps / min(c for _, (_, _, c), _, _ in rounds)) / (
        rounds[0][0][0] / min(c for (_, _, c), _, _, _ in rounds)
    )
    print(
        f"ratio conversion / converter alone (steps per core-second), median of {len(rounds)}: "
        f"{statistics.median(cpu_ratios):.2f}x (by wall time {statistics.median(wall_ratios):.2f}x; "
        f"least CPU of each over the rounds: {best:.2f}x)"
    )
