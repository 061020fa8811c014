"""Opt-in profiling: where a run's CPU goes, reported by the code that does the work, off by default.

One observer per process. It is off unless ``E2DATA_PROFILE=1`` is set in the environment (every process
started with it profiles, Dask workers included) or a caller (a benchmark) calls :func:`enable`. While it is
off, :func:`clock` returns a shared clock whose ``lap`` does nothing and :func:`event` returns at once, so the
code that reports (the store writer per episode, the Dask runner per shard) pays one attribute lookup per
call and keeps no state.

What is recorded while it is on:

- ``phases``: CPU seconds of the calling thread (``time.thread_time``) per named phase, summed over every
  clock of the process (the store writer's phases: normalise, segment, rows, targets, depth, encode, files,
  commit).
- ``events``: one dict per event (``name``, ``time`` = wall-clock seconds since the epoch, and the fields
  given), e.g. the Dask runner's shard start/stop with the worker's pid and cores.

:func:`snapshot` returns both as plain JSON data and :func:`merge` adds another process's snapshot (a
worker's, returned with its shard's result), so the client sees the whole run.
"""

from __future__ import annotations

import os
import time
from typing import Any

ENV = "E2DATA_PROFILE"


class Profile:
    """What one process recorded: CPU seconds per phase and a list of events."""

    def __init__(self) -> None:
        self.phases: dict[str, float] = {}
        self.events: list[dict[str, Any]] = []

    def snapshot(self) -> dict:
        return {"phases": dict(self.phases), "events": [dict(e) for e in self.events]}

    def merge(self, snapshot: dict | None) -> None:
        for phase, seconds in (snapshot or {}).get("phases", {}).items():
            self.phases[phase] = self.phases.get(phase, 0.0) + float(seconds)
        self.events += [dict(e) for e in (snapshot or {}).get("events", [])]


class PhaseClock:
    """CPU seconds of the calling thread charged to named phases of one ``profile``."""

    def __init__(self, profile: Profile):
        self.profile = profile
        self._t = time.thread_time()

    def start(self) -> None:
        self._t = time.thread_time()

    def lap(self, phase: str) -> None:
        """Charge the thread's CPU time since the last lap (or start) to ``phase``."""
        now = time.thread_time()
        phases = self.profile.phases
        phases[phase] = phases.get(phase, 0.0) + now - self._t
        self._t = now


class _Off:
    """The clock handed out while profiling is off: every call does nothing."""

    def start(self) -> None:
        pass

    def lap(self, phase: str) -> None:
        pass


_OFF = _Off()
_active: Profile | None = Profile() if os.environ.get(ENV, "") not in ("", "0") else None


def active() -> Profile | None:
    """The process's profile, or None while profiling is off."""
    return _active


def enable(*, children: bool = True) -> Profile:
    """Switch profiling on in this process (a fresh profile) and, with ``children``, in the processes it starts
    from now on (``E2DATA_PROFILE=1`` in the environment)."""
    global _active
    _active = Profile()
    if children:
        os.environ[ENV] = "1"
    return _active


def disable() -> None:
    global _active
    _active = None
    os.environ.pop(ENV, None)


def clock() -> PhaseClock | _Off:
    """A clock charging the active profile, or the do-nothing clock while profiling is off."""
    return _OFF if _active is None else PhaseClock(_active)


def event(name: str, **fields: Any) -> None:
    """Record an event (no-op while profiling is off)."""
    if _active is not None:
        _active.events.append({"name": name, "time": time.time(), **fields})


def snapshot() -> dict | None:
    """The active profile as JSON data (None while off): what a worker returns with its result."""
    return None if _active is None else _active.snapshot()


def merge(snapshot: dict | None) -> None:
    """Add another process's ``snapshot`` to the active profile (no-op while off or for None)."""
    if _active is not None and snapshot:
        _active.merge(snapshot)
