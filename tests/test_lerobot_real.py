"""The real lerobot package reads what `e2data export lerobot` writes: LeRobotDataset(repo_id, root=DIR) in its own
venv (`make test` and `make test-lerobot` create .venv-lerobot and set E2DATA_LEROBOT_PYTHON). pytest run by hand
without E2DATA_LEROBOT_PYTHON skips these tests; the format itself is covered by tests/test_lerobot.py with pyarrow
and PyAV."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

LEROBOT_PYTHON = os.environ.get("E2DATA_LEROBOT_PYTHON")
pytestmark = pytest.mark.skipif(not LEROBOT_PYTHON, reason="needs the lerobot venv: make test-lerobot")

import e2data  # noqa: E402
from e2data.export.lerobot import ExportOptions, export_lerobot  # noqa: E402
from e2data.formats.video import psnr  # noqa: E402

PROBE = Path(__file__).parent / "lerobot_probe.py"


def _load(root, out, which):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "SVT_LOG": "1"}
    subprocess.run(
        [LEROBOT_PYTHON, str(PROBE), str(root), str(out), ",".join(map(str, which))],
        check=True,
        env=env,
        stdout=sys.stderr,
    )
    return dict(np.load(out))


@pytest.mark.parametrize("video,min_psnr", [("av1", 30.0), ("h264", 30.0), ("none", 40.0)])
def test_lerobot_dataset_loads_the_export(metaworld_store, tmp_path, video, min_psnr):
    store = e2data.open_store(metaworld_store)
    export_lerobot(store, tmp_path / "ds", ExportOptions(video=video, targets=True))
    flat = [(e, t) for e in range(len(store)) for t in range(len(store[e]))]
    which = [0, len(store[0]) - 1, len(store[0]), len(flat) - 1]
    got = _load(tmp_path / "ds", tmp_path / "probe.npz", which)
    assert int(got["len"]) == len(flat) and int(got["episodes"]) == len(store)
    cams = list(store[0].cameras)
    assert sorted(got["cameras"]) == sorted(f"observation.images.{c}" for c in cams)
    for c in cams:
        assert f"observation.cameras.{c}.T_base_cam" in set(got["features"])
    for i in which:
        e, t = flat[i]
        ep = store[e]
        assert np.allclose(got[f"{i}/observation.ee_pose"].reshape(4, 4), ep.ee_pose[t])
        assert int(got[f"{i}/episode_index"]) == e and int(got[f"{i}/frame_index"]) == t
        for c, cam in ep.cameras.items():  # the parquet holds float64; LeRobotDataset hands out float32 tensors
            assert np.allclose(
                got[f"{i}/observation.cameras.{c}.T_base_cam"].reshape(4, 4), cam.pose[t], rtol=1e-6, atol=1e-6
            )
            assert np.allclose(got[f"{i}/observation.cameras.{c}.intrinsics"].reshape(3, 3), cam.K[t], rtol=1e-6)
            frame = np.round(np.transpose(got[f"{i}/observation.images.{c}"], (1, 2, 0)) * 255).astype(np.uint8)
            assert frame.shape == (cam.height, cam.width, 3)
            assert psnr(frame, cam.frame(t)) > min_psnr, (c, i)


def test_lerobot_dataset_reads_copied_gops_as_the_stores_frames(tmp_path):
    """An AV1 store exported with its GOPs copied (export/videos.py): LeRobotDataset (torchcodec) hands out, at
    every index, the frame of that step decoded from the store's own packets. Its RGB is FFmpeg's conversion of
    the decoded YUV (swscale, integer arithmetic: at most 1 grey level apart between its CPU code paths);
    e2data's reader converts the same YUV with OpenCV (a few grey levels at colour edges, docs/store.md)."""
    import av
    from synthetic import bar_episode, frame_number

    from e2data.store import RunInfo, StoreWriter, video

    path = tmp_path / "av1.zarr"
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="copy"), encoding="av1", gop=5)
    for i, T in enumerate((13, 9)):
        w.write(bar_episode(T=T, seed=i, size=(64, 48)), key=f"ep{i}", ordinal=i)
    store = e2data.open_store(path)
    report = export_lerobot(store, tmp_path / "ds", ExportOptions(video="av1", action_space="ee"))
    assert set(report.cameras.values()) == {"copied"}
    flat = [(e, t) for e in range(len(store)) for t in range(len(store[e]))]
    got = _load(tmp_path / "ds", tmp_path / "probe.npz", range(len(flat)))
    for i, (e, t) in enumerate(flat):
        for c, cam in store[e].cameras.items():
            frame = np.round(np.transpose(got[f"{i}/observation.images.{c}"], (1, 2, 0)) * 255).astype(np.uint8)
            row = cam._a + t
            first = cam._seg.gop_first(c, row, cam._a)
            yuv = video.decode("av1", [cam._seg.frame_bytes(c, r) for r in range(first, row + 1)])[-1]
            swscale = yuv.to_ndarray(format="rgb24")
            assert isinstance(yuv, av.VideoFrame) and frame_number(frame) == t, (c, i)
            assert np.abs(frame.astype(int) - swscale).max() <= 1, (c, i)
            assert psnr(frame, cam.frame(t)) > 40, (c, i)
        assert abs(float(got[f"{i}/timestamp"]) - t / report.fps) < 1e-6
