"""Throughput of `e2data convert rlds` against the bare tf.data read of the same dataset, in the same run.

Steps per CPU-second ("per core": process CPU time over all threads, so tf.data's parallel parsing is charged
in full), each measured after a warm-up on one episode:

* baseline: ``tfds.builder_from_directory(...).as_dataset`` iterated to numpy with the camera images left
  encoded (``SkipDecoding``), every step of every episode: the least any RLDS reader does;
* read through e2data's RLDS layer: the converter's own tf.data pipeline (only the spec's features);
* conversion: ``run_conversion`` with the spec-driven converter into a fresh store (read, conventions,
  checks, JPEG bytes kept, targets, zarr writes).

Without ``--input`` a dataset in bridge_dataset's exact feature layout is written first (tests/rlds_fixtures.py,
``--episodes`` x ``--steps``, 64x64 JPEG cameras like the real test copy; not timed).

    .venv/bin/python benchmarks/bench_rlds.py --episodes 40 --steps 60
    .venv/bin/python benchmarks/bench_rlds.py --input ~/tensorflow_datasets/bridge_dataset/1.0.0 --spec bridge --limit 50

Measured here (2 shared cores, heavily loaded; 30 episodes x 50 steps): bare tfds read 1,192 steps/s/core;
e2data's RLDS layer 3,125 (2.6x the bare read: all steps of an episode are parsed as one batch and only the
spec's features are read); conversion 353 (0.30x the bare read). Profiled with cProfile (12 x 50 steps): the
store writer is 71 % of the conversion (zarr appends, 10 of 23 s in ``Array.__setitem__``), the RLDS layer
28 %, most of it building the tf.data graph once (4.9 s); the converter's own translation is under 2 %.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

from timing import timed  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--input", help="an existing RLDS dataset directory (default: write a bridge-layout fixture)")
    ap.add_argument("--spec", default="bridge", help="the RLDS spec for --input (default: bridge)")
    ap.add_argument("--episodes", type=int, default=40, help="fixture episodes")
    ap.add_argument("--steps", type=int, default=60, help="steps per fixture episode")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N episodes")
    args = ap.parse_args()

    import tensorflow_datasets as tfds

    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    tmp = Path(tempfile.mkdtemp(prefix="bench_rlds_"))
    if args.input:
        data = args.input
    else:
        import rlds_fixtures

        examples = [rlds_fixtures.bridge_example(rlds_fixtures.truth(i, T=args.steps)) for i in range(args.episodes)]
        data = str(rlds_fixtures.write_rlds(tmp / "tfds", "bridge_dataset", "1.0.0", rlds_fixtures.bridge_features(),
                                            examples, num_shards=2))
    sel = slice(0, args.limit)
    conv = make_converter("rlds", input=data, spec=args.spec)
    items = conv.items()[sel]
    n_items = len(items)
    builder = tfds.builder_from_directory(conv.rlds.dataset_dir)
    obs = builder.info.features["steps"]["observation"]
    skip = {"steps": {"observation": {k: tfds.decode.SkipDecoding() for k in obs.keys() if type(obs[k]).__name__ == "Image"}}}

    def bare():
        ds = builder.as_dataset(split=f"{conv.rlds.split}[:{n_items}]", decoders=skip, shuffle_files=False)
        return sum(sum(1 for _ in ex["steps"]) for ex in tfds.as_numpy(ds))

    def layer():
        return sum(len(ex["steps"]["observation"][conv.spec.cameras[next(iter(conv.spec.cameras))].image.path.rsplit("/", 1)[-1]])
                   for _, ex in conv.rlds.examples([it.ordinal for it in items], select=conv._select,
                                                   skip_decoding=[c.image.path for c in conv.spec.cameras.values()]))

    # warm-up: graph tracing and thread pools, paid by neither measurement
    run_conversion(make_converter("rlds", input=data, spec=args.spec), str(tmp / "warm.zarr"), episodes=slice(0, 1))
    bare()
    steps_bare, w_bare, c_bare = timed(bare)
    steps_layer, w_layer, c_layer = timed(layer)
    report, w_conv, c_conv = timed(lambda: run_conversion(make_converter("rlds", input=data, spec=args.spec),
                                                          str(tmp / "store.zarr"), episodes=sel))
    assert report.written == n_items and steps_layer == steps_bare == report.steps, (report.failed[:3], steps_layer, steps_bare)
    rows = [("baseline: bare tfds read (images encoded)", steps_bare, w_bare, c_bare),
            ("read through e2data's RLDS layer", steps_layer, w_layer, c_layer),
            ("conversion (e2data convert rlds)", report.steps, w_conv, c_conv)]
    print(f"RLDS benchmark: {n_items} episodes, {steps_bare} steps, spec {args.spec} ({data})")
    print(f"{'':45s} {'steps/s/core':>13s} {'steps/s wall':>13s} {'cpu s':>8s}")
    for name, n, w, c in rows:
        print(f"{name:45s} {n / c:13.1f} {n / w:13.1f} {c:8.2f}")
    print(f"ratio conversion / bare read (steps per core-second): {(report.steps / c_conv) / (steps_bare / c_bare):.2f}x; "
          f"RLDS layer / bare read: {(steps_layer / c_layer) / (steps_bare / c_bare):.2f}x")


if __name__ == "__main__":
    main()
