"""The loader's episode index (learning/episodes.py), built column by column, against the per-episode rules it
replaced (``reference`` below, the loop the dataset ran before: one calibration lookup per episode and
camera, one split hash per episode), on two multi-segment synthetic stores with mixed calibrated,
uncalibrated and overlay-calibrated cameras, failed episodes, a --where selection and a named split."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

pytest.importorskip("torch")

from curation_fixtures import synthetic_store  # noqa: E402

import e2data  # noqa: E402
from e2data.curation.select import select_episodes  # noqa: E402
from e2data.curation.splits import assignment, split_value, split_values, write_split  # noqa: E402
from e2data.learning.dataset import DataConfig, StoreDataset  # noqa: E402
from e2data.learning.episodes import build_index  # noqa: E402
from e2data.store import calibrations  # noqa: E402


def reference(stores, c: DataConfig, split: str) -> dict:
    """The index as the dataset built it per episode (before learning/episodes.py)."""
    skipped = {"cameras": {}, "episodes": 0, "samples": 0}
    out, sizes, ranges, offset = [], {}, [], 0
    for d, s in enumerate(stores):
        eps, split_vals = [], []
        parts = assignment(s) if c.split is not None else None
        chosen = set(select_episodes(s, where=c.where)) if c.where else None
        for entry in s.index:
            if chosen is not None and entry.index not in chosen:
                continue
            if c.success_only and not entry.success:
                continue
            if parts is not None and f"{entry.run}/{entry.key}" not in parts:
                continue
            avail = list(entry.cameras)
            cams = [n for n in (c.cameras or avail) if n in avail]
            if not c.include_uncalibrated and entry.steps >= 2:
                kept = [n for n in cams if s.camera_calibrated(entry, n)[0]]
                for n in cams:
                    if n not in kept:
                        skipped["cameras"][n] = skipped["cameras"].get(n, 0) + 1
                if cams and not kept:
                    skipped["episodes"] += 1
                    skipped["samples"] += entry.steps - 1
                cams = kept
            cams = cams[: c.max_cameras]
            if entry.steps < 2 or not cams:
                continue
            eps.append((d, entry.index, entry.steps, cams))
            split_vals.append(split_value(c.seed, f"{entry.source}:{entry.source_id}"))
        for n in {n for ep in eps for n in ep[3]}:
            sizes.setdefault(n, (s.index.cameras[n].width, s.index.cameras[n].height))
        if parts is not None:
            part = [parts[f"{s.index[ep[1]].run}/{s.index[ep[1]].key}"] for ep in eps]
            keep = {
                "train": lambda k: part[k] == c.split,
                "val": lambda k: part[k] == "val" and c.split != "val",
                "all": lambda k: True,
            }[split]
        else:
            is_val = [v < c.val_fraction for v in split_vals]
            if c.val_fraction > 0 and len(eps) >= 2 and not any(is_val):
                is_val[int(np.argmin(split_vals))] = True
            if is_val and all(is_val):
                is_val[int(np.argmax(split_vals))] = False
            keep = {"train": lambda k: not is_val[k], "val": lambda k: is_val[k], "all": lambda k: True}[split]
        kept = [ep for k, ep in enumerate(eps) if keep(k)]
        out += kept
        ranges.append((offset, offset + sum(ep[2] - 1 for ep in kept)))
        offset = ranges[-1][1]
    return {"episodes": out, "ranges": ranges, "sizes": sizes, "skipped": skipped}


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """Two stores of several segments each. Front camera uncalibrated in episodes 4, 10 (and 16) of each;
    a calibration version in force over store a covers front of episode 10 (and wrist of 1, already
    calibrated); episode 3 (and 9, 15) failed; tasks alternate pick/place; store a has a named split over
    its 'pick' episodes only, store b one over all."""
    root = tmp_path_factory.mktemp("index")
    a = synthetic_store(root / "a.zarr", n=12, max_episodes_per_segment=5)
    b = synthetic_store(root / "b.zarr", n=18, seed0=100, max_episodes_per_segment=4)
    s = e2data.open_store(a)
    covered = []
    for i, cam in ((10, "front"), (1, "wrist")):
        ep = s.episode(i)
        view = ep.cameras[cam]
        covered.append(
            (ep, {cam: {"poses": np.asarray(view.pose), "K": np.asarray(view.K), "record": {"method": "test"}}})
        )
    calibrations.write_version(str(a), covered, {"method": "test"})
    write_split(str(a), val=0.4, test=0.2, seed=3, where="task = 'pick'")
    write_split(str(b), val=0.3, test=0.0, seed=1)
    return [str(a), str(b)]


CONFIGS = [
    dict(),
    dict(cameras=["front"]),
    dict(cameras=["wrist", "front"], max_cameras=1),
    dict(max_cameras=1),
    dict(include_uncalibrated=True, cameras=["front"]),
    dict(success_only=True, val_fraction=0.0),
    dict(where="task = 'pick' OR NOT success", val_fraction=0.5, seed=7),
    dict(split="train"),
    dict(split="val", cameras=["front", "wrist"]),
    dict(split="test", success_only=True, where="task = 'place'"),
    dict(val_fraction=0.0, cameras=["front"]),
    dict(val_fraction=0.9, cameras=["nope", "front"]),
]


@pytest.mark.parametrize("kw", CONFIGS, ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()) or "default")
def test_the_columnar_index_equals_the_per_episode_rules(stores, kw):
    opened = [e2data.open_store(p) for p in stores]
    assert opened[0].calibration_overlay is not None
    for order, split in itertools.product((stores, stores[::-1]), ("train", "val", "all")):
        config = DataConfig(stores=list(order), image_size=16, horizon=4, **kw)
        got, want = (
            build_index(opened if order is stores else opened[::-1], config, split),
            reference(opened if order is stores else opened[::-1], config, split),
        )
        episodes = [(e.store, e.episode, e.steps, e.cameras) for e in map(got.__getitem__, range(len(got)))]
        assert episodes == want["episodes"], (kw, split)
        assert got.store_ranges == want["ranges"] and got.camera_sizes == want["sizes"]
        assert list(got.uncalibrated["cameras"].items()) == list(want["skipped"]["cameras"].items())  # order too
        assert got.uncalibrated == want["skipped"]
        assert got.offsets[-1] == sum(e[2] - 1 for e in want["episodes"])


def test_the_stores_exercise_every_rule(stores):
    """The fixture is not vacuous: overlay-calibrated, uncalibrated and dropped episodes, both split kinds."""
    opened = [e2data.open_store(p) for p in stores]
    index = build_index(opened, DataConfig(stores=stores, cameras=["front"], val_fraction=0.3), "all")
    kept = set(index.pairs())
    assert (0, 10) in kept and (0, 4) not in kept and (1, 4) not in kept and (1, 10) not in kept
    assert index.uncalibrated == {"cameras": {"front": 4}, "episodes": 4, "samples": 4 * (6 + 2 * 4 - 1)}
    assert len(opened[0].index.segments) == 3 and len(opened[1].index.segments) == 5
    named = build_index(opened, DataConfig(stores=stores, split="train"), "all")
    assert len(named) < len(build_index(opened, DataConfig(stores=stores), "all"))  # store a's split: 'pick' only
    train = StoreDataset(DataConfig(stores=stores, val_fraction=0.3), "train")
    val = StoreDataset(DataConfig(stores=stores, val_fraction=0.3), "val")
    assert train.episodes() and val.episodes() and set(train.episodes()).isdisjoint(val.episodes())
    entry, t = train.locate(len(train) - 1)
    assert entry.store == 1 and t == entry.steps - 2 and train[len(train) - 1]["episode"] == entry.episode


def test_split_values_are_split_value():
    groups = [f"src:{i}" for i in range(200)] + ["", "ü:∂"]
    assert split_values(5, groups).tolist() == [split_value(5, g) for g in groups]
