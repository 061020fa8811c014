"""The one error and warning rule of e2data.converters.base, applied by the pipeline to every source."""

import numpy as np
import pytest

from e2data import open_store
from e2data.converters.base import Converter, Item
from e2data.episode import Camera, Episode
from e2data.errors import Dropped, E2DataError, EpisodeError
from e2data.pipeline import run_conversion


def _episode(key: str) -> Episode:
    T = 3
    ee = np.tile(np.eye(4), (T, 1, 1))
    ee[:, 0, 3] = np.linspace(0.3, 0.4, T)
    cam_pose = np.eye(4)
    cam_pose[2, 3] = -1.0
    K = np.array([[50.0, 0, 16], [0, 50, 16], [0, 0, 1]])
    rgb = np.zeros((T, 32, 32, 3), np.uint8)
    return Episode(
        source="rules",
        source_id=key,
        ee_pose=ee,
        gripper=np.ones(T),
        timestamps=np.arange(T) / 10,
        cameras={"c": Camera(K=K, T_base_cam=cam_pose, rgb=rgb)},
        language=["do it"],
    )


class Scripted(Converter):
    """Real converter code paths: each item's behaviour is named by its key."""

    name = "rules"

    def items(self):
        return [Item(key=k, ordinal=i) for i, k in enumerate(self.options["keys"])]

    def convert(self, item):
        if item.key == "bad":
            raise EpisodeError(item.key, "field", "what was expected")
        if item.key == "drop":
            raise Dropped(item.key, "replay", "success (the source's rule)")
        if item.key == "bug":
            raise ValueError("boom")
        if item.key == "spec":
            raise E2DataError("spec.yaml: key: expected something")
        ep = _episode(item.key)
        if item.key == "warn":
            ep.add_warning("something odd")
        return ep


def test_episode_errors_drops_and_warnings_are_reported_once(tmp_path):
    seen = {"error": [], "warning": [], "drop": []}
    report = run_conversion(
        Scripted(keys=["ok", "bad", "drop", "bug", "warn"]),
        str(tmp_path / "s.zarr"),
        on_error=lambda k, m: seen["error"].append(k),
        on_warning=lambda k, m: seen["warning"].append(m),
        on_drop=lambda k, m: seen["drop"].append(k),
    )
    assert report.written == 2
    assert [k for k, _ in report.failed] == ["bad", "bug"] == seen["error"]
    assert "ValueError: boom" in report.failed[1][1] and "what was expected" in report.failed[0][1]
    assert [k for k, _ in report.dropped] == ["drop"] == seen["drop"]
    assert report.warnings == [("warn", "something odd")] and seen["warning"] == ["something odd"]
    store = open_store(str(tmp_path / "s.zarr"))
    assert [store.episode(i).metadata.get("warnings") for i in range(2)] == [None, ["something odd"]]


def test_strict_stops_at_episode_errors_but_not_at_drops(tmp_path):
    report = run_conversion(Scripted(keys=["drop", "ok"]), str(tmp_path / "a.zarr"), strict=True)
    assert report.written == 1 and len(report.dropped) == 1
    with pytest.raises(E2DataError, match="stopped: --strict"):
        run_conversion(Scripted(keys=["ok", "bad", "ok2"]), str(tmp_path / "b.zarr"), strict=True)


def test_a_mistake_that_concerns_every_episode_stops_the_run(tmp_path):
    with pytest.raises(E2DataError, match="spec.yaml: key"):
        run_conversion(Scripted(keys=["ok", "spec", "ok2"]), str(tmp_path / "c.zarr"))
    assert len(open_store(str(tmp_path / "c.zarr"))) == 1  # what came before is committed
