"""Stores for the curation tests: synthetic ones (many small episodes, fast) and a real DROID RLDS store
(written by tensorflow-datasets in DROID's feature spec, converted by the DROID converter)."""

from __future__ import annotations

import numpy as np
from synthetic import synthetic_episode

from e2data.store import RunInfo, StoreWriter


def synthetic_store(path, n=6, source="synthetic", run_input="t", seed0=0, max_episodes_per_segment=256, **kw):
    """n synthetic episodes: tasks alternate pick/place, episode 3 fails, camera 'front' of episode 4 is
    uncalibrated, metadata with a scene id, a nested field and a field of mixed type."""
    w = StoreWriter(
        str(path), RunInfo(source=source, input=run_input), max_episodes_per_segment=max_episodes_per_segment, **kw
    )
    for i in range(n):
        ep = synthetic_episode(T=6 + 2 * (i % 6), seed=seed0 + i, source_id=f"{source}-{seed0 + i}")
        ep.source = source
        ep.task = "pick" if i % 2 else "place"
        ep.success = i % 6 != 3
        ep.metadata = {"scene_id": i // 2, "nested": {"a": i}, "mixed": i if i % 2 else "x"}
        if i % 6 == 4:
            ep.cameras["front"].calibrated = False
        w.write(ep, key=str(seed0 + i), ordinal=seed0 + i)
    return path


def droid_store(root):
    """The DROID converter's store of the standard 1.0.1 fixture (6 episodes; 'failure' fails, 'missing' has
    an uncalibrated exterior camera)."""
    import droid_fixtures

    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    eps = [e.build() for e in droid_fixtures.standard_episodes()]
    data = droid_fixtures.write_droid_rlds(root / "tfds", eps, version="1.0.1", name="droid", num_shards=1)
    release = droid_fixtures.standard_release(root / "release", eps)
    out = root / "droid.zarr"
    report = run_conversion(make_converter("droid", input=str(data), calibration_dir=str(release)), str(out))
    assert report.written == len(eps), report.failed
    return out


def all_bytes(ep) -> dict:
    """Everything a reader sees of one episode (arrays and encoded frames), for equality checks."""
    out = {
        "ee_pose": np.asarray(ep.ee_pose),
        "gripper": np.asarray(ep.gripper),
        "timestamps": np.asarray(ep.timestamps),
    }
    for n, c in ep.cameras.items():
        out[f"{n}/K"], out[f"{n}/pose"], out[f"{n}/targets"] = (
            np.asarray(c.K),
            np.asarray(c.pose),
            np.asarray(c.targets),
        )
        out[f"{n}/frames"] = [c.encoded(t) for t in range(len(c))]
    return out
