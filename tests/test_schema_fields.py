"""A new optional per-step array is its schema entry plus its Episode/Camera field, nothing else.

The test schema is v3 plus a segment array ``force`` (N, 3) float32 and a per-camera label image ``labels``
(N, Hpx, Wpx) uint8 marked ``image`` with nearest-neighbour resizing, both with a LeRobot feature. It is
injected by replacing the schema loader (``e2data.schemas.load``, the ``array_fields``/``arrays.specs``
caches cleared) for this test only; the episodes carry the fields on subclasses of ``Episode``/``Camera``
(what declaring the field in ``episode.py`` does). Nothing else is changed: the arrays go through a real
conversion (``pipeline.run_conversion``), the reader, ``curate --trim-idle --resize`` (the store source and
the transforms), ``merge`` by reference and ``--copy``, ``validate`` and ``export lerobot``.
"""

from __future__ import annotations

import copy
import dataclasses
import json

import cv2
import numpy as np
import pytest
from synthetic import synthetic_episode
from typer.testing import CliRunner

import e2data
from e2data import schemas
from e2data.cli import app
from e2data.converters.base import Converter, Item
from e2data.episode import Camera, Episode
from e2data.pipeline import run_conversion
from e2data.store import arrays
from e2data.validate import content_digest, validate_episode

pq = pytest.importorskip("pyarrow.parquet")

runner = CliRunner()
T, W, H = 48, 32, 24
IDLE = slice(20, 30)  # joints held still: steps 21..29 are idle (9 >= 7), trimmed by --trim-idle
LABEL_VALUES = (0, 5, 9)

FORCE = {
    "dtype": "float32",
    "shape": ["N", 3],
    "units": "N",
    "chunks": [1024, 3],
    "optional": True,
    "description": "force at the wrist",
    "fill_value": "NaN",
    "codecs": ["crc32c"],
    "lerobot": {"names": "force_{0}"},
}
LABELS = {
    "dtype": "uint8",
    "shape": ["N", "Hpx", "Wpx"],
    "chunks": [1, "Hpx", "Wpx"],
    "chunk_key_separator": ".",
    "codecs": [{"name": "zstd", "configuration": {"level": 1}}, "crc32c"],
    "optional": True,
    "description": "per-pixel label",
    "fill_value": 0,
    "image": {"resize": "nearest"},
    "lerobot": {},
}


@dataclasses.dataclass
class ForceEpisode(Episode):
    force: np.ndarray | None = None  # (T, 3) float32 N


@dataclasses.dataclass
class LabelCamera(Camera):
    labels: np.ndarray | None = None  # (T, H, W) uint8


def _clear_caches():
    schemas.array_fields.cache_clear()
    arrays.specs.cache_clear()


@pytest.fixture
def extended_schema(monkeypatch):
    real = schemas.load

    def load(name: str = schemas.CURRENT) -> dict:
        schema = copy.deepcopy(real(name))
        schema["segment"]["arrays"]["force"] = FORCE
        schema["camera"]["arrays"]["labels"] = LABELS
        return schema

    monkeypatch.setattr(schemas, "load", load)
    _clear_caches()
    yield
    monkeypatch.undo()
    _clear_caches()


def _labels(seed: int) -> np.ndarray:
    """(T, H, W) blocks of LABEL_VALUES that move with the step (so a step's labels say which step it is)."""
    yy, xx = np.mgrid[0:H, 0:W]
    codes = np.stack([(xx // 4 + yy // 3 + t + seed) % 3 for t in range(T)])
    return np.asarray(LABEL_VALUES, np.uint8)[codes]


def _episode(seed: int) -> ForceEpisode:
    ep = synthetic_episode(T=T, seed=seed, size=(W, H))
    ep.joints[IDLE] = ep.joints[IDLE.start - 1]
    cams = {
        name: LabelCamera(
            **{f.name: getattr(c, f.name) for f in dataclasses.fields(Camera)},
            labels=_labels(seed) if name == "front" else None,
        )
        for name, c in ep.cameras.items()
    }
    fields = {f.name: getattr(ep, f.name) for f in dataclasses.fields(Episode)}
    fields["cameras"] = cams
    force = np.stack([np.arange(T), np.full(T, seed), np.linspace(-1, 1, T)], axis=1).astype(np.float32)
    return ForceEpisode(**fields, force=force)  # force[:, 0] = the step


class ExtraConverter(Converter):
    name = "extra-fields"

    def items(self):
        return [Item(key=str(i), ordinal=i, payload=i) for i in range(2)]

    def convert(self, item):
        return _episode(item.payload)


def _cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output


def test_a_new_field_is_its_schema_entry_and_its_episode_field(extended_schema, tmp_path):
    src = tmp_path / "src.zarr"
    report = run_conversion(ExtraConverter(input="extra"), str(src))
    assert report.written == 2 and not report.failed, report.failed

    # read: the reader's attributes of the arrays' names, as written; absent where not recorded
    store = e2data.open_store(src)
    for i, ep in enumerate(store):
        want = _episode(i)
        assert ep.recorded("force") == (3,) and ep.recorded("cameras/front/labels") == (H, W)
        assert ep.force.dtype == np.float32 and np.array_equal(ep.force, want.force)
        assert ep.cameras["front"].labels.dtype == np.uint8
        assert np.array_equal(ep.cameras["front"].labels, want.cameras["front"].labels)
        assert ep.cameras["wrist"].labels is None and ep.recorded("cameras/wrist/labels") is None
        assert validate_episode(ep, checksums=True) == []
        assert content_digest(ep) == ep.entry.digest
    seg = next(iter(store.index.segments))
    assert (src / "segments" / seg / "cameras" / "front" / "labels" / "c.0.0.0").is_file()  # its chunk keys

    # curate: trimmed with the steps, labels resized nearest (only values that were there) and cut with the steps
    cur = tmp_path / "cur.zarr"
    _cli("curate", "--store", src, "--out", cur, "--trim-idle", "--resize", 16)
    curated = e2data.open_store(cur)
    assert len(curated) == 2
    for i, ep in enumerate(curated):
        steps = np.rint(ep.timestamps / 0.1).astype(int)
        assert len(ep) == T - 9 and not set(range(21, 30)) & set(steps.tolist())
        assert np.array_equal(ep.force[:, 0], steps) and np.all(ep.force[:, 1] == i)
        labels = ep.cameras["front"].labels
        assert labels.shape == (len(ep), 12, 16) and set(np.unique(labels).tolist()) <= set(LABEL_VALUES)
        nearest = [cv2.resize(_labels(i)[s], (16, 12), interpolation=cv2.INTER_NEAREST) for s in steps]
        assert np.array_equal(labels, np.stack(nearest))
        assert ep.cameras["wrist"].labels is None
        assert validate_episode(ep) == []

    # merge: by reference and byte copy, the arrays as stored
    _cli("merge", "--out", tmp_path / "ref.zarr", src, cur)
    _cli("merge", "--copy", "--out", tmp_path / "copy.zarr", src)
    merged = {name: e2data.open_store(tmp_path / name) for name in ("ref.zarr", "copy.zarr")}
    assert len(merged["ref.zarr"]) == 4 and len(merged["copy.zarr"]) == 2
    for m in merged.values():
        for i in range(2):
            a, b = store.episode(i), m.episode(i)
            assert np.array_equal(a.force, b.force)
            assert np.array_equal(a.cameras["front"].labels, b.cameras["front"].labels)
            assert b.cameras["wrist"].labels is None
    assert merged["ref.zarr"].episode(3).cameras["front"].labels.shape[1:] == (12, 16)

    # export lerobot: a feature of its own for each, values as stored
    out = tmp_path / "lerobot"
    _cli("export", "lerobot", "--store", tmp_path / "copy.zarr", "--out", out, "--video", "none")
    features = json.loads((out / "meta" / "info.json").read_text())["features"]
    assert features["observation.force"] == {
        "dtype": "float32",
        "shape": [3],
        "names": ["force_0", "force_1", "force_2"],
        "description": "force at the wrist (N)",
    }
    labels_ft = features["observation.cameras.front.labels"]
    assert (labels_ft["dtype"], labels_ft["shape"], labels_ft["names"]) == ("uint8", [H, W], ["height", "width"])
    assert "observation.cameras.wrist.labels" not in features
    (data,) = sorted(out.glob("data/*/*.parquet"))
    table = pq.read_table(data)
    ep_index = table["episode_index"].to_numpy()
    force = np.stack(table["observation.force"].to_numpy(zero_copy_only=False))
    labels = np.array(table["observation.cameras.front.labels"].to_pylist(), dtype=np.uint8)
    for i in range(2):
        assert np.array_equal(force[ep_index == i], store.episode(i).force)
        assert np.array_equal(labels[ep_index == i], store.episode(i).cameras["front"].labels)


def test_the_test_schema_is_gone_after_the_test():
    """The injected arrays exist only inside the test above: v3 itself has neither."""
    assert "force" not in arrays.specs("segment") and "labels" not in arrays.specs("camera")
