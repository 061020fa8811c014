"""Timing helpers shared by the benchmark scripts (imported as ``timing``: a script's own folder is on sys.path)."""

from __future__ import annotations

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
