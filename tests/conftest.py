"""Shared fixtures. Stores are made by the tests from real simulation; nothing is downloaded."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest

METAWORLD_CAMERAS = ("corner", "corner2", "gripperPOV")


def make_metaworld_store(path, tasks=("reach-v3",), episodes=2, size=64, max_steps=60, cameras=METAWORLD_CAMERAS, **kw):
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    conv = make_converter(
        "metaworld",
        tasks=list(tasks),
        episodes=episodes,
        cameras=list(cameras),
        size=size,
        max_steps=max_steps,
        steps_after_success=kw.pop("steps_after_success", 8),
        **kw,
    )
    return run_conversion(conv, str(path))


@pytest.fixture(scope="session")
def metaworld_store(tmp_path_factory):
    """Path of a small real Meta-world store: reach-v3, 2 episodes, 64x64, cameras corner, corner2, gripperPOV.

    Treat it as read-only (copy it before modifying)."""
    path = tmp_path_factory.mktemp("mw") / "store.zarr"
    report = make_metaworld_store(path)
    assert report.written == 2, report.failed
    return path


@pytest.fixture(scope="session")
def docs_store(tmp_path_factory):
    """A folder holding ``store.zarr``: one small real Meta-world store (pick-place-v3 and drawer-open-v3, one
    episode each, 30 steps, cameras corner, corner2 and gripperPOV at 64 px; the demo store of ``make demo`` in
    miniature). The documentation's code blocks (tests/test_docs.py) and every ``--help`` example
    (tests/test_help_examples.py) run against copies of it. Read-only: copy it before modifying."""
    folder = tmp_path_factory.mktemp("docs")
    report = make_metaworld_store(
        folder / "store.zarr", tasks=("pick-place-v3", "drawer-open-v3"), episodes=1, max_steps=30
    )
    assert report.written == 2, report.failed
    return folder
