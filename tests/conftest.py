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


# --------------------------------------------------------------------------- stores of each image format
STORE_FORMATS = (
    "jpeg",
    "av1",
)  # what every command is tested on (tests/test_video_commands.py); h264 in test_video_store
FORMAT_GOP = 5


def format_episodes():
    """Three small episodes (44, 21 and 17 steps; cameras front, wrist and top at 64x48) whose frames show
    their own step (``synthetic.bar_frames``), with depth (whole mm) and robot masks on front, an idle stretch in the
    first (joints still over steps 17..26, which ``--trim-idle`` removes) and ``top`` upside down (front's
    view turned 180 deg about the optical axis: image and pose, so ``--upright`` restores front's)."""
    import numpy as np
    from synthetic import bar_episode

    from e2data.episode import Camera

    eps = []
    for i, T in enumerate((44, 21, 17)):
        ep = bar_episode(T=T, seed=i, size=(64, 48))
        rng = np.random.default_rng(10 + i)
        front = ep.cameras["front"]
        mm = np.where(rng.random((T, 48, 64)) < 0.1, 0, rng.integers(200, 3000, (T, 48, 64)))  # stored as uint16 mm
        front.depth = (mm / 1000).astype(np.float32)
        front.robot_mask = rng.integers(0, 3, (T, 48, 64)).astype(np.uint8)
        ep.cameras["top"] = Camera(
            K=front.K,
            T_base_cam=front.T_base_cam @ np.diag([-1.0, -1.0, 1.0, 1.0]),
            rgb=np.ascontiguousarray(front.rgb[:, ::-1, ::-1]),
            calibration={"pose": "synthetic"},
        )
        if i == 0:
            ep.joints[17:27] = ep.joints[17]
        eps.append(ep)
    return eps


@pytest.fixture(scope="session", params=STORE_FORMATS)
def format_store(request, tmp_path_factory):
    """(image format, path) of a store of ``format_episodes()`` with its frames as JPEG or AV1 (GOPs of 5).
    Read-only: copy it before modifying."""
    from e2data.store import RunInfo, StoreWriter

    fmt = request.param
    path = tmp_path_factory.mktemp(f"formats-{fmt}") / "s.zarr"
    kw = {"gop": FORMAT_GOP} if fmt != "jpeg" else {}
    w = StoreWriter(str(path), RunInfo(source="synthetic", input=f"formats-{fmt}"), encoding=fmt, **kw)
    for i, ep in enumerate(format_episodes()):
        w.write(ep, key=ep.source_id, ordinal=i)
    return fmt, str(path)
