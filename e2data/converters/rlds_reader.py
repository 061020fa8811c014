"""The one RLDS reading layer (tensorflow-datasets), shared by every RLDS source (DROID, ManiSkill's RLDS
form, the generic spec-driven ``convert rlds``).

* ``resolve_dataset_dir``: the prepared TFDS version directory (the one holding ``dataset_info.json``) from
  the directory itself, a dataset directory holding version directories (the newest is taken), or a TFDS
  ``data_dir`` holding exactly one dataset; local paths or any URL ``tf.io.gfile`` reads (``gs://``).
* ``RldsDataset``: ``tfds.builder_from_directory`` (not the ``rlds`` package); the split's files and shard
  lengths give the items. Item ``i`` is example ``i`` of the split in file order (the order of
  ``split='train[i:i+1]'``), grouped by the TFRecord file holding it, so ``--shard i/n`` deals out whole
  files and each process reads only its own part.
* ``RldsDataset.episodes``: reads the selected examples in order with ``tf.data``: only files that hold
  selected items are opened, reading stops after the last selected record of a file, unselected records are
  dropped before they are parsed, and parsing runs in parallel. A record that cannot be read or parsed is
  reported as that episode's error and reading goes on after it. A converter that names what its selection
  depends on (``select_key``; DROID does) gets its parse function traced once per process and dataset
  (``_PARSERS``): tracing tfds' ``deserialize_example`` is a large part of a shard's set-up, and a Dask worker's
  later shards reuse the trace. Image features named in ``skip_decoding`` arrive as their encoded bytes
  (``tfds.decode.SkipDecoding``).
* ``camera_frames``: JPEG pass-through. Encoded frames that are JPEG at the stored size are kept byte for
  byte; anything else (PNG, another size) is decoded to RGB for the writer to encode.

Nothing here knows a source's conventions: converters turn the numpy examples into Episodes.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from ..episode import Episode
from ..errors import E2DataError, EpisodeError
from .base import Item, as_text, stops_the_run


def import_tensorflow():
    """``(tensorflow, tensorflow_datasets)``, imported without the Keras that TensorFlow loads eagerly.

    TensorFlow's ``__init__`` imports ``keras.src.optimizers`` (to register Keras' optimizers for SavedModel) and
    passes over an ImportError; nothing in e2data uses Keras or SavedModel, and Keras is a large part of
    TensorFlow's import, which every conversion process and every Dask worker pays. So, while neither TensorFlow
    nor Keras is imported yet, that one module is made unimportable (``sys.modules[name] = None``) for the
    duration of ``import tensorflow`` and then released: Keras stays lazy, and ``tf.keras`` or ``import keras``
    (``keras.src.optimizers`` included) load it normally later. Unless already set, TensorFlow's C++ logging
    keeps errors only (``TF_CPP_MIN_LOG_LEVEL=2``) and oneDNN's banner stays off (``TF_ENABLE_ONEDNN_OPTS=0``:
    this module runs no TensorFlow maths, only tf.data parsing). tensorflow-datasets draws no progress bars."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")
    blocked = "keras.src.optimizers"
    block = "tensorflow" not in sys.modules and "keras" not in sys.modules
    if block:
        sys.modules[blocked] = None  # an import of it raises ImportError, which TensorFlow's __init__ passes over
    try:
        import tensorflow
    finally:
        if block and sys.modules.get(blocked, False) is None:
            del sys.modules[blocked]
    import tensorflow_datasets

    tensorflow_datasets.disable_progress_bar()
    return tensorflow, tensorflow_datasets


tf, tfds = import_tensorflow()

JPEG_MAGIC = b"\xff\xd8\xff"
_PARSERS: dict[tuple, Callable] = {}  # traced parse functions of this process (RldsDataset._parser)
PNG_MAGIC = b"\x89PNG"


# ----------------------------------------------------------------------------------------- finding the dataset
def _version_key(path: str):
    try:
        return (1, tuple(int(x) for x in path.rstrip("/").rsplit("/", 1)[-1].split(".")))
    except ValueError:
        return (0, ())


def find_dataset_dir(path: str, name: str | None = None) -> str | None:
    """The prepared TFDS version directory at or below ``path`` (see the module docstring), or None when there
    is none. ``name`` (a dataset name) picks that dataset inside a ``data_dir`` holding several."""
    path = str(path).rstrip("/")
    if tf.io.gfile.exists(f"{path}/dataset_info.json"):
        return path
    found = sorted(
        {
            f.rsplit("/", 1)[0]
            for f in tf.io.gfile.glob(f"{path}/*/dataset_info.json") + tf.io.gfile.glob(f"{path}/*/*/dataset_info.json")
        }
    )
    if name and any(f.rsplit("/", 2)[-2] == name for f in found):
        found = [f for f in found if f.rsplit("/", 2)[-2] == name]
    if not found:
        return None
    datasets = {f.rsplit("/", 1)[0] for f in found}  # the parent of each version directory
    if len(datasets) > 1:
        raise E2DataError(
            f"--input {path}: several TFDS datasets below it ({', '.join(found)}); "
            "pass one version directory, e.g. <data_dir>/<dataset>/<version>"
        )
    return max(found, key=_version_key)


def resolve_dataset_dir(path: str, name: str | None = None, example: str = "<data_dir>/<dataset>/<version>") -> str:
    """Like ``find_dataset_dir`` but a missing dataset is an E2DataError that shows ``example``."""
    found = find_dataset_dir(path, name)
    if found is None:
        raise E2DataError(
            f"--input {str(path).rstrip('/')}: not a prepared TFDS dataset (no dataset_info.json); "
            f"expected the RLDS directory, e.g. {example}"
        )
    return found


# ----------------------------------------------------------------------------------------- features and values
def flat_features(features, prefix: str = "") -> dict[str, Any]:
    """Feature path (``steps/observation/image``) -> leaf feature, through Dataset/Sequence nesting."""
    out: dict[str, Any] = {}
    for k, f in features.items():
        inner = getattr(f, "feature", f)  # Dataset/Sequence -> element features
        if isinstance(inner, tfds.features.FeaturesDict):
            out.update(flat_features(inner, f"{prefix}{k}/"))
        else:
            out[prefix + k] = f
    return out


def python_value(x):
    """A metadata value from tf.data: bytes -> str, numpy scalars -> Python, arrays kept."""
    if isinstance(x, np.ndarray) and x.shape == ():
        x = x.item()
    if isinstance(x, (bytes, np.bytes_)):
        return as_text(x)
    if isinstance(x, np.generic):
        return x.item()
    return x


def _nested(paths: Iterable[str], leaf) -> dict:
    """Feature paths -> the nested decoders mapping tfds expects ({"steps": {"observation": {k: leaf}}})."""
    out: dict = {}
    for p in paths:
        d = out
        *parents, last = p.split("/")
        for k in parents:
            d = d.setdefault(k, {})
        d[last] = leaf
    return out


# ----------------------------------------------------------------------------------------- the dataset
class RldsDataset:
    """One split of a prepared RLDS (TFDS) dataset: its features, files and items, and the reader."""

    def __init__(
        self, path: str, split: str = "train", name: str | None = None, example: str = "<data_dir>/<dataset>/<version>"
    ):
        self.dataset_dir = resolve_dataset_dir(path, name, example)
        try:
            self.builder = tfds.builder_from_directory(self.dataset_dir)
        except Exception as exc:
            raise E2DataError(f"--input {self.dataset_dir}: cannot open as a TFDS dataset ({exc})") from None
        info = self.builder.info
        if split not in info.splits:
            raise E2DataError(f"--tfds-split {split!r}: the dataset has splits {', '.join(info.splits)}")
        self.features = info.features
        self.leaves = flat_features(self.features)
        self.name, self.version, self.split = info.name, str(info.version), split
        si = info.splits[split]
        self.filepaths = [str(p) for p in si.filepaths]
        self.shard_lengths = [int(n) for n in si.shard_lengths]
        self.num_examples = int(sum(self.shard_lengths))

    def identity(self) -> str:
        """The dataset's identity, not its path: shards run on machines that mount it elsewhere agree."""
        return (
            f"tfds:{self.name}/{self.version}/{self.split} ({self.num_examples} episodes, {len(self.filepaths)} files)"
        )

    def items(self) -> list[Item]:
        """``<split>/<index>`` for every example; group = the TFRecord file holding it."""
        files = np.repeat(np.arange(len(self.shard_lengths)), self.shard_lengths)
        return [Item(key=f"{self.split}/{i:06d}", ordinal=i, group=int(files[i])) for i in range(self.num_examples)]

    def step_shape(self, path: str) -> tuple:
        """Shape of one step of a feature (``steps/observation/image`` -> (H, W, 3))."""
        return tuple(self.leaves[path].shape)

    # ------------------------------------------------------------------ reading
    def _parser(self, select: Callable | None, skip_decoding: tuple, select_key: tuple | None) -> Callable:
        """The parse function of one record; with a ``select_key`` (what ``select`` depends on, from the
        converter) traced once per process and dataset and reused by later shards (``_PARSERS``)."""
        features = self.features
        decoders = _nested(skip_decoding, tfds.decode.SkipDecoding())

        @tf.autograph.experimental.do_not_convert  # plain graph code: skip autograph's source rewrite
        def parse(ordinal, serialized):
            ex = features.deserialize_example(serialized, decoders=decoders)
            steps = ex["steps"]
            # All steps stacked in one batch of exactly their number (a huge fixed batch size would make
            # tf.data reserve memory for it); the steps dataset of an RLDS example knows its length.
            n = tf.maximum(steps.cardinality(), 1)
            ex = {**ex, "steps": steps.batch(n).get_single_element()}
            return ordinal, (ex if select is None else select(ex))

        if select_key is None:
            return parse
        key = (self.dataset_dir, self.split, repr(features), skip_decoding, select_key)
        if key not in _PARSERS:
            _PARSERS[key] = tf.function(
                parse, autograph=False, input_signature=(tf.TensorSpec([], tf.int64), tf.TensorSpec([], tf.string))
            )
        return _PARSERS[key]

    def _dataset(
        self,
        ordinals: list[int],
        select: Callable | None,
        skip_decoding: Iterable[str],
        select_key: tuple | None = None,
    ) -> tf.data.Dataset:
        """(ordinal, example) for the sorted ``ordinals``, in that order; unselected records are never parsed."""
        starts = np.concatenate([[0], np.cumsum(self.shard_lengths)[:-1]]).astype(np.int64)
        keep = np.zeros(self.num_examples, dtype=bool)
        keep[ordinals] = True
        paths, first, count = [], [], []
        for f, (s, n) in enumerate(zip(starts, self.shard_lengths)):
            sel = np.flatnonzero(keep[s : s + n])
            if len(sel):
                paths.append(self.filepaths[f])
                first.append(int(s))
                count.append(int(sel[-1]) + 1)  # stop reading after the last selected record
        keep_t = tf.constant(keep)
        parse = self._parser(select, tuple(skip_decoding), select_key)

        def records(path, start, n):
            return tf.data.Dataset.zip(
                (tf.data.Dataset.range(start, start + n), tf.data.TFRecordDataset(path, buffer_size=8 << 20).take(n))
            )

        ds = tf.data.Dataset.from_tensor_slices(
            (tf.constant(paths, tf.string), tf.constant(first, tf.int64), tf.constant(count, tf.int64))
        ).flat_map(records)
        ds = ds.filter(lambda o, _: tf.gather(keep_t, o))
        # E2DATA_THREADS (e2data.parallel sets 1 in a Dask worker): at most that many parsing threads, and at 1 none
        # beside the caller (no parallel map, no prefetch: records are parsed when asked for); unset: autotuned.
        threads = int(os.environ.get("E2DATA_THREADS") or 0)
        parallel = (threads if threads > 1 else None) if threads else tf.data.AUTOTUNE
        ds = ds.map(parse, **({"num_parallel_calls": parallel, "deterministic": True} if parallel else {}))
        options = tf.data.Options()
        options.experimental_optimization.apply_default_optimizations = False  # grappler cannot rewrite batch(n)
        if threads:
            options.threading.private_threadpool_size = threads
            options.threading.max_intra_op_parallelism = 1
            options.autotune.enabled = False
        return (ds if threads == 1 else ds.prefetch(2)).with_options(options)

    def examples(
        self,
        ordinals: Iterable[int],
        select: Callable | None = None,
        skip_decoding: Iterable[str] = (),
        select_key: tuple | None = None,
    ) -> Iterator[tuple[int, dict | EpisodeError]]:
        """(ordinal, numpy example) in ordinal order, or (ordinal, EpisodeError) for an unreadable record.

        ``select(example)`` (graph code, optional) keeps only the tensors a converter needs; the example's
        ``steps`` are stacked (every step feature has a leading T axis)."""
        pending = sorted(set(int(o) for o in ordinals))
        skip = tuple(skip_decoding)
        while pending:
            done = 0
            dataset = self._dataset(pending, select, skip, select_key)  # errors building it: bugs or bad input
            try:
                for ordinal, ex in dataset.as_numpy_iterator():
                    ordinal = int(ordinal)
                    done = pending.index(ordinal, done) + 1
                    yield ordinal, ex
                pending = []
            except tf.errors.OpError as exc:
                # The record after the last good one could not be read or parsed: report it, go on after it.
                bad = pending[done]
                msg = getattr(exc, "message", str(exc)).strip().splitlines()[0]
                yield bad, EpisodeError(f"{self.split}[{bad}]", "tfrecord", f"a readable {self.name} record ({msg})")
                pending = pending[done + 1 :]

    def episodes(
        self,
        items: Iterable[Item],
        convert: Callable[[Item, dict], Episode],
        select: Callable | None = None,
        skip_decoding: Iterable[str] = (),
        select_key: tuple | None = None,
    ) -> Iterator[tuple[Item, Episode | Exception]]:
        """``Converter.episodes`` for RLDS sources: each selected example through ``convert(item, example)``,
        following the error rule of ``e2data.converters.base``."""
        by_ordinal = {it.ordinal: it for it in items}
        for ordinal, ex in self.examples(by_ordinal, select, skip_decoding, select_key):
            item = by_ordinal[ordinal]
            if isinstance(ex, Exception):
                yield item, ex
                continue
            try:
                yield item, convert(item, ex)
            except Exception as exc:
                if stops_the_run(exc):
                    raise
                yield item, exc


# ----------------------------------------------------------------------------------------- frames
def camera_frames(frames: Iterable[bytes], width: int, height: int, eid: str, field: str) -> tuple[dict, str]:
    """Encoded frames of one camera -> (Camera keyword arguments, provenance).

    JPEG frames at the stored ``width`` x ``height`` are kept byte for byte (the first frame is decoded to
    check its size); other encodings (PNG) are decoded to RGB, which the writer encodes."""
    from ..images import decode

    frames = [bytes(b) for b in frames]
    if frames and all(b[:3] == JPEG_MAGIC for b in frames):
        h0, w0 = decode(frames[0]).shape[:2]
        if (h0, w0) != (height, width):
            raise EpisodeError(eid, field, f"{width}x{height} frames (the feature shape), got {w0}x{h0}")
        return {"jpeg": frames, "width": width, "height": height}, "source JPEG bytes kept"
    try:
        rgb = np.stack([decode(b) for b in frames])
    except Exception as exc:
        raise EpisodeError(eid, field, f"decodable image frames ({exc})") from None
    kind = "PNG" if frames and frames[0][:4] == PNG_MAGIC else "frames"
    return {"rgb": rgb}, f"source {kind} decoded"
