"""The store index at DROID scale: open, len, `e2data info`, episode(i) and the loader's start-up on a store
of 100,000 tiny episodes, against the same operations on a 1,000-episode store built the same way (the
same-run baseline: a ratio near 100 means the operation is linear in the episodes, near 1 constant).

The store is synthesised fast but in the real layout: each segment is created by the writer's own code
(``StoreWriter._new_segment``: the arrays of the schema, the segment attributes), its rows are one real
episode's rows repeated, written with the writer's batched array write, and its records (the real record of
that episode with its start, stop, key, source id, identity and commit time changed) are committed with the
writer's own commit, once per segment instead of once per episode. 256 episodes per segment (the writer's
default), 2 steps and one 32x24 camera per episode: what is measured is the index, not the data.

    .venv/bin/python benchmarks/bench_index.py                     # 100,000 episodes (~1 min to build)
    .venv/bin/python benchmarks/bench_index.py --episodes 20000 --s3   # also on a local S3 server (moto)

Findings (profiled with cProfile; numbers in docs/scaling.md, "The index at DROID scale"):

* open_store is linear in the episodes: one batch of concurrent ``zarr.json`` reads, ``json.loads`` of the
  records (~500 bytes each) and one ``EpisodeEntry`` per record. Python's cyclic garbage collector made it
  superlinear: it re-walked the millions of freshly parsed objects every few thousand allocations (2/3 of an
  open at 100k) and, in every later episode read, whenever it ran a full collection (0.37 s per
  ``episode(i)`` at 100k). ``StoreIndex.read`` now pauses it and freezes what it built: open 6.6 -> 2.3-3.6 s
  and episode(i) 0.37 -> 0.016 s on the contended machine.
* ``e2data info`` reports the data size from the byte counts each record stores at commit (``bytes``) and
  never walks the files (``--disk-usage`` does).
* The loader's start-up is open plus one pass over the index (a split hash per episode): linear.
* Remaining cost (cProfile of open_store at 100k, load average ~5 on 2 cores): building and checking the
  100,000 ``EpisodeEntry`` objects from record dicts (``index._entry``) 5.6 s of 8.1 s under the profiler,
  ``json.loads`` of the 50 MB of record dicts 1.7 s. Same run, without the profiler: ``json.loads`` of those
  393 ``zarr.json`` files 1.6 s; of the same fields as columns (one list per field, 9 MB) 0.17 s. Next step:
  records stored as columns at commit, entries built from them, free-form metadata decoded lazily.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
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
        records = [dict(record, key=f"ep{i}", ordinal=i, source_id=f"ep{i}", start=k * steps, stop=(k + 1) * steps,
                        identity=f"{i:040x}", committed=t0 + i * 1e-3) for k, i in enumerate(range(done, done + n))]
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
    ap.add_argument("--s3", action="store_true", help="also copy both stores to a local S3 server (moto) and measure there")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_index_"))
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
    keys = list(results[args.episodes])
    cols = list(results)
    print(f"{'seconds':24s}" + "".join(f"{str(c) + ' eps':>18s}" for c in cols) + f"{'ratio':>9s}")
    for k in keys:
        print(f"{k:24s}" + "".join(f"{results[c][k]:18.4f}" for c in cols)
              + f"{results[args.episodes][k] / max(results[args.baseline][k], 1e-9):9.1f}")


if __name__ == "__main__":
    main()
