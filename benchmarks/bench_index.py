"""The store index at DROID scale: open, len, `e2data info`, episode(i) and the loader's start-up on a store
of 100,000 tiny episodes, against the same operations on a 1,000-episode store built the same way (the
same-run baseline: a ratio near 100 means the operation is linear in the episodes, near 1 constant).

The store is synthesised fast but in the real layout: each segment is created by the writer's own code
(``StoreWriter._new_segment``: the arrays of the schema, the segment attributes), its rows are one real
episode's rows repeated, written with the writer's batched array write, and its records (the real record of
that episode with its start, stop, key, source id, identity and commit time changed) are committed with the
writer's own commit, once per segment instead of once per episode. 256 episodes per segment (the writer's
default), 2 steps and one 32x24 camera per episode: what is measured is the index, not the data.

"e2data info (new process)" is the command as a user runs it: a fresh interpreter, imports included; the
other rows are timed inside one process, best of 3. With ``--s3`` both stores are also copied to a local S3
server (moto, ``tests/s3_server.py``) and measured there in the same run, and the S3 requests of one open and
one ``e2data info`` are counted by kind.

    python benchmarks/bench_index.py                       # 100,000 episodes (~1 min to build), local disk
    python benchmarks/bench_index.py --s3 [--write-docs]   # also on a local S3 server, same run
    python benchmarks/bench_index.py --episodes 2000 --baseline 200   # smoke run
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

from report import add_argument, emit, table  # noqa: E402  (benchmarks/report.py)

PER_SEGMENT = 256


def synthesise(path: str, episodes: int, steps: int = 2) -> None:
    """A store of ``episodes`` tiny episodes in the real layout (see the module docstring)."""
    from synthetic import synthetic_episode

    from e2data.store.append import write_all as _write_all
    from e2data.store.writer import RunInfo, StoreWriter, _signature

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
    add_argument(ap)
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

    def ratio(k: str) -> str:
        return f"{results[args.episodes][k] / max(results[args.baseline][k], 1e-9):.1f}"

    header = ["seconds"] + [
        f"{c:,} eps (local)" if isinstance(c, int) else f"{int(c.split()[0]):,} eps (S3)" for c in cols
    ]
    header += [f"{args.episodes:,} / {args.baseline:,}"]
    rows = [[k] + [f"{results[c][k]:.3f}" for c in cols] + [ratio(k)] for k in keys]
    body = table(header, rows) + (
        f"\n\nGoals: every operation under 1 s locally and under 5 s on S3 at {args.episodes:,} episodes.\n"
    )
    emit(args, "bench_index", f"The store index at DROID scale: {args.episodes:,} episodes", body)


if __name__ == "__main__":
    main()
