"""Throughput of `e2data convert rlds` / `convert maniskill` (RLDS form) against the same dataset read without
the store, in the same run.

Steps per CPU-second ("per core": process CPU time over all threads, so tf.data's parallel parsing is charged
in full), each measured after a warm-up on one episode:

* the baseline, bare read: ``tfds.builder_from_directory(...).as_dataset`` iterated to numpy with the camera
  images left encoded (``SkipDecoding``), every step of every episode: the least any RLDS reader does;
* read through e2data's RLDS layer (``--source bridge``): the converter's own tf.data pipeline (only the
  spec's features);
* converter alone: the converter's ``episodes`` into normalised Episodes, without the store writer;
* conversion: ``run_conversion`` with the converter into a fresh store (read, conventions, checks, JPEG bytes
  kept, targets, the store writer). Conversion / converter alone is what the store writer costs (goal:
  >= 0.7x); the two alternate for ``--rounds`` rounds and the median is the figure.

Without ``--input`` a dataset is written first (not timed): ``--source bridge`` in bridge_dataset's exact
feature layout (tests/rlds_fixtures.py, 64x64 JPEG cameras like the real test copy), ``--source maniskill``
in ``maniskill_dataset_converted_externally_to_rlds``'s (tests/maniskill_fixtures.py: two 256x256 cameras
with depth, JPEG frames so that they pass through; the published data holds PNG, which is decoded and
encoded; the fixture's depth images are flat, so their zstd costs less than real depth would).

    python benchmarks/bench_rlds.py --episodes 40 --steps 60 [--write-docs]
    python benchmarks/bench_rlds.py --source maniskill --episodes 12 --steps 60 --rounds 5
    python benchmarks/bench_rlds.py --input ~/tensorflow_datasets/bridge_dataset/1.0.0 --spec bridge --limit 50
    python benchmarks/bench_rlds.py --episodes 2 --steps 10 --rounds 1   # smoke run
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

from bench_droid import ratio_tables  # noqa: E402
from report import add_argument, emit  # noqa: E402  (benchmarks/report.py)
from timing import load, print_rounds, timed  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--source",
        choices=("bridge", "maniskill"),
        default="bridge",
        help="the converter (and fixture): the spec-driven RLDS one with bridge's layout, or ManiSkill's RLDS form",
    )
    ap.add_argument("--input", help="an existing RLDS dataset directory (default: write a fixture)")
    ap.add_argument("--spec", default="bridge", help="the RLDS spec for --input with --source bridge (default: bridge)")
    ap.add_argument("--episodes", type=int, default=40, help="fixture episodes")
    ap.add_argument("--steps", type=int, default=60, help="steps per fixture episode")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N episodes")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of converter alone + conversion, alternating")
    add_argument(ap)
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench_rlds_"))
    try:
        measure(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def measure(args, tmp: Path) -> None:
    import tensorflow_datasets as tfds

    from e2data import profiling
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion

    if args.input:
        data = args.input
    elif args.source == "maniskill":
        import maniskill_fixtures

        data = str(
            maniskill_fixtures.write_rlds(tmp / "tfds", episodes=args.episodes, T=args.steps, encoding="jpeg")[0]
        )
    else:
        import rlds_fixtures

        examples = [rlds_fixtures.bridge_example(rlds_fixtures.truth(i, T=args.steps)) for i in range(args.episodes)]
        data = str(
            rlds_fixtures.write_rlds(
                tmp / "tfds", "bridge_dataset", "1.0.0", rlds_fixtures.bridge_features(), examples, num_shards=2
            )
        )
    opts = {"input": data} if args.source == "maniskill" else {"input": data, "spec": args.spec}
    name = "maniskill" if args.source == "maniskill" else "rlds"
    sel = slice(0, args.limit)
    conv = make_converter(name, **opts)
    items = conv.items()[sel]
    n_items = len(items)
    builder = tfds.builder_from_directory(conv.rlds.dataset_dir)
    obs = builder.info.features["steps"]["observation"]
    skip = {
        "steps": {
            "observation": {k: tfds.decode.SkipDecoding() for k in obs.keys() if type(obs[k]).__name__ == "Image"}
        }
    }

    def bare():
        ds = builder.as_dataset(split=f"{conv.rlds.split}[:{n_items}]", decoders=skip, shuffle_files=False)
        return sum(sum(1 for _ in ex["steps"]) for ex in tfds.as_numpy(ds))

    def layer():
        return sum(
            len(
                ex["steps"]["observation"][
                    conv.spec.cameras[next(iter(conv.spec.cameras))].image.path.rsplit("/", 1)[-1]
                ]
            )
            for _, ex in conv.rlds.examples(
                [it.ordinal for it in items],
                select=conv._select,
                skip_decoding=[c.image.path for c in conv.spec.cameras.values()],
            )
        )

    def translate():  # the converter alone: read, conventions, Episode checks; no store
        return sum(len(ep.normalise()) for _, ep in make_converter(name, **opts).episodes(items))

    # warm-up: graph tracing and thread pools, paid by no measurement
    run_conversion(make_converter(name, **opts), str(tmp / "warm.zarr"), episodes=slice(0, 1))
    bare()
    steps_bare, w_bare, c_bare = timed(bare)
    rows = [("baseline: bare tfds read (images encoded)", steps_bare, w_bare, c_bare)]
    if args.source == "bridge":
        steps_layer, w_layer, c_layer = timed(layer)
        rows.append(("read through e2data's RLDS layer", steps_layer, w_layer, c_layer))
    rounds = []  # (converter alone (steps, wall, cpu), conversion (report, wall, cpu), load, writer phases)
    for r in range(args.rounds):
        alone = timed(translate)
        profile = profiling.enable(children=False)  # the writer's phases of this conversion
        converted = timed(
            lambda: run_conversion(make_converter(name, **opts), str(tmp / f"store{r}.zarr"), episodes=sel)
        )
        report = converted[0]
        assert report.written == n_items and alone[0] == steps_bare == report.steps, (
            report.failed[:3],
            alone[0],
            steps_bare,
        )
        rounds.append((alone, converted, load(), dict(profile.phases)))
        shutil.rmtree(tmp / f"store{r}.zarr")
    (steps_tr, w_tr, c_tr), (report, w_conv, c_conv), _, _ = rounds[-1]
    rows.append(("converter alone (read + translate, no store)", steps_tr, w_tr, c_tr))
    rows.append(
        (
            f"conversion (e2data convert {args.source if args.source == 'maniskill' else 'rlds'})",
            report.steps,
            w_conv,
            c_conv,
        )
    )
    print(f"RLDS benchmark ({args.source}): {n_items} episodes, {steps_bare} steps ({data}); {load()}")
    print(f"{'(last round)':45s} {'steps/s/core':>13s} {'steps/s wall':>13s} {'cpu s':>8s}")
    for label, n, w, c in rows:
        print(f"{label:45s} {n / c:13.1f} {n / w:13.1f} {c:8.2f}")
    print_rounds(rounds, n_items)
    versus = f"The conversion is {(report.steps / c_conv) / (steps_bare / c_bare):.2f}x the bare read" + (
        f", e2data's RLDS layer {(steps_layer / c_layer) / (steps_bare / c_bare):.2f}x"
        if args.source == "bridge"
        else ""
    )
    what = "two 256 px cameras with depth" if args.source == "maniskill" else "64 px cameras"
    body = ratio_tables(rounds, rows) + (
        f"\n\n{n_items} episodes, {steps_bare} steps, {what}. {versus}. Goal: >= 0.7x the converter alone.\n"
    )
    title = {
        "bridge": "`convert rlds` (BridgeData V2's layout) against the converter alone and the bare tfds read",
        "maniskill": "`convert maniskill` (the RLDS form) against the converter alone and the bare tfds read",
    }[args.source]
    emit(args, f"bench_rlds-{args.source}", title, body)


if __name__ == "__main__":
    main()
