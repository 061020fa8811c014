"""The store index at DROID scale: open, len, `e2data info`, episode(i) and the loader's start-up on a store
of 100,000 tiny episodes, against the same operations on a 1,000-episode store built the same way (the
same-run baseline: a ratio near 100 means the operation is linear in the episodes, near 1 constant).

The store is synthesised fast but in the real layout: each segment is created by the writer's own code
(``StoreWriter._new_segment``: the arrays of the schema, the segment attributes), its rows are one real
episode's rows repeated, written with the writer's batched array write, and its records (the real record of
that episode with its start, stop, key, source id, identity and commit time changed) are committed with the
writer's own commit, once per segment instead of once per episode. 256 episodes per segment (the writer's
default), 2 steps and one 32x24 camera per episode: what is measured is the index, not the data.

    .venv/bin/python benchmarks/bench_index.py            # 100,000 episodes (~1 min to build), local disk
    .venv/bin/python benchmarks/bench_index.py --s3       # also copied to a local S3 server (moto), same run

"e2data info (new process)" is the command as a user runs it: a fresh interpreter, imports included (the
other rows are timed inside one process, best of 3).

Findings (profiled with cProfile; numbers in docs/scaling.md, "The index at DROID scale"):

* open_store is linear in the episodes: one batch of concurrent ``zarr.json`` reads, their parse, and one
  ``EpisodeEntry`` per record. Python's cyclic garbage collector made it superlinear (it re-walked the
  millions of freshly parsed objects every few thousand allocations, and again in every later episode read
  when it ran a full collection: 0.37 s per ``episode(i)`` at 100k); ``StoreIndex.read`` pauses it and
  freezes what it built.
* Schema v2 stored a segment's records as a list of JSON objects (~500 bytes each). cProfile of open_store
  at 100k (load average ~5 on 2 cores): checking and building the entries from record dicts 5.6 s of 8.1 s
  under the profiler, ``json.loads`` of the 50 MB of record dicts 1.7 s; the same fields as columns parse in
  0.17 s instead of 1.6 s (same run, no profiler). Schema v3 stores them as one columnar table per segment
  (``store/records.py``: a list per field, values that repeat stored once, metadata as JSON text decoded on
  use), and the index checks each column in one C-level pass (``set(map(type, column))``), checks rows with
  numpy and builds the entries with ``map`` over the columns. The global order is one sort with a C key
  (``attrgetter``) and sessions ordered as runs; duplicates are looked for with one set of the identities.
  At 100k: 13 MB of metadata; read + parse ~0.3-0.5 s, entries ~0.2-0.5 s, order ~0.2 s (load average 7-8).
* ``e2data info`` reports the data size from the byte counts each record stores at commit (``bytes``), never
  walks the files (``--disk-usage`` does), and counts cameras per (segment, camera, calibration) instead of
  per episode (a ``Counter()`` made per episode as a ``setdefault`` default was 1/4 of it).
* A new process paid for scipy (imported by the target code, through ``e2data.store``'s import of the
  writer and through ``store.calibrations``) before reading anything: ``e2data.store`` now imports the
  writer on first use, and the reader and the calibration overlay import ``targets`` only where needed.
* ``python -X importtime -m e2data.cli info`` and cProfile of the command (load average 5-7 on 2 cores):
  of ~1.6 s CPU, zarr's import was ~0.4 s and numpy's ~0.15 s, though opening a store reads nothing but
  ``zarr.json`` documents; Typer built the parameters of all 27 commands and imported their 23 modules
  (~0.1 s); OpenCV came with the reader (~0.05 s). Opening now reads the documents as raw JSON
  (``layout.LocalDocuments``: plain file reads; ``remote.RemoteRoot``: concurrent GETs on fsspec's loop),
  checks rows with builtins instead of numpy, and opens the zarr root, zarr, numpy and OpenCV when arrays or
  frames are read; a command run as a new process registers only its own module (``cli.main``). What is
  left of the command's fixed cost is Python, Typer (which builds a pydantic ``TypeAdapter`` per parameter:
  ~0.3 s CPU for a one-command app under that load) and rich; of the open, ``json.loads`` of the 13 MB of
  record tables is the largest part, then the 100,000 entries.
* On S3, opening sends one GET of the root ``zarr.json``, one of ``references``, two (``segments``,
  ``tombstones``) at once, one LIST of ``segments/`` and one batch of concurrent GETs of the segments'
  ``zarr.json`` (391): 395 GETs and 1 LIST (``count_s3_requests`` below), the least the layout allows
  without an index object that independent writers would have to rewrite. The wall time there is the CPU
  that botocore spends per request in the client and moto per request in the server, both on the same two
  cores.
* The loader's start-up is open plus its own pass over the index. That pass was a Python loop per episode
  (cameras, the calibration in force per camera, a SHA-1 split hash, an object per episode): 0.65 s of CPU
  beyond open at 100k. ``learning/episodes.py`` decides per (segment, camera record) group, with overlays
  per episode only where a version covers the camera, the filters as arrays and the hashes in one C-level
  pass: 0.25 s of CPU (~0.1 s of it the SHA-1s); the start-up 1.10-1.13 -> 0.69-0.75 s of CPU locally,
  2.28-2.48 -> 1.83-1.99 s on S3 (old and new code alternating on the same stores, load average 9-12).
* A new process on S3 also pays ~1 s more imports (s3fs/aiobotocore/botocore).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

PER_SEGMENT = 256


def synthesise(path: str, episodes: int, steps: int = 2) -> None:
    """A store of ``episodes`` tiny episodes in the real layout (see the module docstring)."""
    from synthetic import synthetic_episode

    from e2data.store.writer import RunInfo, StoreWriter, _signature, _write_all

    template = synthetic_episode(T=steps, seed=0, cams=("front",), source_id="template")
    template.normalise()
    w = StoreWriter(path, RunInfo(source="synthetic", input="bench-index"), max_episodes_per_segment=PER_SEGMENT)
    probe = tempfile.mkdtemp(prefix="bench_index_probe_")  # one real write gives the rows and the record
    pw = StoreWriter(probe + "/p.zarr", RunInfo(source="synthetic", input="bench-index"))
    record = pw.write(copy.deepcopy(template), key="template", ordinal=0)
    probe_arrays = pw._seg.arrays
    rows = {p: a[: a.shape[0] if p.endswith("/frames") else steps] for p, a in probe_arrays.items()}
    frame_len = int(rows["cameras/front/frame_index"][:, 1].sum())
    rows["cameras/front/frames"] = rows["cameras/front/frames"][:frame_len]
    shutil.rmtree(probe)
    sig = _signature(template, w.spec, w.encoding)
    t0 = time.time()
    done = 0
    while done < episodes:
        n = min(PER_SEGMENT, episodes - done)
        seg = w._new_segment(template, sig)
        writes = []
        for p, a in seg.arrays.items():
            block = rows[p]
            tiled = np.concatenate([block] * n)
            if p.endswith("/frame_index"):  # offsets of the repeated frames
                tiled = tiled.copy()
                tiled[:, 0] = np.arange(n * steps) // steps * frame_len + np.tile(block[:, 0], n)
            writes.append((seg.appenders[p], 0, tiled))
        _write_all(writes)
        records = [
            dict(
                record,
                key=f"ep{i}",
                ordinal=i,
                source_id=f"ep{i}",
                start=k * steps,
                stop=(k + 1) * steps,
                identity=f"{i:040x}",
                committed=t0 + i * 1e-3,
            )
            for k, i in enumerate(range(done, done + n))
        ]
        for r in records[:-1]:  # the writer's commit, once per segment: all records but the last are
            seg.table.append(r)  # already in the table, the last commits them
        seg.commit(records[-1])
        done += n


def timed(fn, repeat: int = 3):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def measure(path: str) -> dict[str, float]:
    from typer.testing import CliRunner

    import e2data
    from e2data.cli import app
    from e2data.learning.dataset import DataConfig, StoreDataset

    out = {}
    s, out["open_store"] = timed(lambda: e2data.open_store(path))
    _, out["len"] = timed(lambda: len(s))
    runner = CliRunner()

    def info():
        res = runner.invoke(app, ["info", "--store", path, "--json"])
        assert res.exit_code == 0, res.output
        return json.loads(res.stdout)

    summary, out["e2data info"] = timed(info)
    assert summary["episodes"] == len(s) and summary["data_bytes"] > 0

    def info_process():  # what a user waits for: a new process, imports included
        res = subprocess.run(
            [sys.executable, "-m", "e2data.cli", "info", "--store", path, "--json"],
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])},
        )
        assert res.returncode == 0, res.stderr

    _, out["e2data info (new process)"] = timed(info_process, repeat=2)
    if "://" in path:  # object-store requests of one open and one `e2data info`, by kind (s3fs calls)
        from bench_scale import count_s3_requests

        counts = count_s3_requests()
        e2data.open_store(path)
        print(f"{path}: S3 requests of open_store: {dict(counts)}")
        counts.clear()
        info()
        print(f"{path}: S3 requests of e2data info: {dict(counts)}")
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(s), 20)

    def episodes():
        st = e2data.open_store(path)
        t = time.perf_counter()
        for i in picks:
            ep = st.episode(int(i))
            ep.ee_pose, ep.cameras["front"].encoded(0)
        return (time.perf_counter() - t) / len(picks)

    out["episode(i) + read"], _ = timed(episodes, repeat=1)
    _, out["loader start-up"] = timed(lambda: StoreDataset(DataConfig(stores=[path], image_size=32)), repeat=1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100_000)
    ap.add_argument("--baseline", type=int, default=1_000)
    ap.add_argument(
        "--s3", action="store_true", help="also copy both stores to a local S3 server (moto) and measure there"
    )
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_index_"))
    try:
        stores = {}
        for n in (args.baseline, args.episodes):
            p = str(tmp / f"s{n}.zarr")
            _, t = timed(lambda: synthesise(p, n), repeat=1)
            print(f"synthesised {n} episodes in {t:.1f} s ({p})")
            stores[n] = p
        results = {n: measure(p) for n, p in stores.items()}
        if args.s3:
            from s3_server import S3Server

            server = S3Server()
            try:
                os.environ.update(server.env)
                fs = server.filesystem()
                fs.mkdir("bench-index")
                for n, p in list(stores.items()):
                    url = f"s3://bench-index/s{n}.zarr"
                    fs.put(p, url.removeprefix("s3://"), recursive=True)
                    results[f"{n} (S3)"] = measure(url)
            finally:
                server.stop()
    finally:
        shutil.rmtree(tmp)  # two stores of ~0.7 GB and 7 MB
    keys = list(results[args.episodes])
    cols = list(results)
    print(f"{'seconds':24s}" + "".join(f"{str(c) + ' eps':>18s}" for c in cols) + f"{'ratio':>9s}")
    for k in keys:
        print(
            f"{k:24s}"
            + "".join(f"{results[c][k]:18.4f}" for c in cols)
            + f"{results[args.episodes][k] / max(results[args.baseline][k], 1e-9):9.1f}"
        )


if __name__ == "__main__":
    main()
