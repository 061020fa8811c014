"""Scale-out on a real S3 API and a real Dask cluster.

A moto standalone server (``tests/s3_server.py``, its own process on 127.0.0.1) is the object store; the
commands, the loader and the writer reach it through the standard AWS environment variables only. The
conversions use the real custom converter with the shipped UR5 spec on cheap lab-layout recordings
(``tests/lab_recordings.py``), so the seconds go to the store and the cluster, not to a simulator.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.errors import E2DataError
from e2data.parallel import pins_workers
from e2data.validate import validate_episode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_recordings import SPEC, write_lab_recordings  # noqa: E402
from s3_server import free_port, serving  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
BUCKET = "e2data-test"


@pytest.fixture(scope="module")
def s3():
    with serving(BUCKET) as server:
        yield server


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    return write_lab_recordings(tmp_path_factory.mktemp("lab"), episodes=6, steps=24)


def _convert(lab, out, *extra):
    return runner.invoke(app, ["convert", "custom", "--input", str(lab), "--spec", SPEC, "--out", out, *extra])


@pytest.fixture(scope="module")
def s3_store(s3, lab, tmp_path_factory):
    """The lab recordings converted into s3://BUCKET/s.zarr and, for comparison, into a local store."""
    url = f"s3://{BUCKET}/s.zarr"
    res = _convert(lab, url)
    assert res.exit_code == 0, res.output
    local = str(tmp_path_factory.mktemp("local") / "s.zarr")
    assert _convert(lab, local).exit_code == 0
    return url, local


def test_commands_on_s3(s3_store, lab, tmp_path):
    url, _ = s3_store
    res = runner.invoke(app, ["info", "--store", url, "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output)
    assert summary["episodes"] == 6 and summary["steps"] == 6 * 24 and summary["store"] == url
    res = runner.invoke(app, ["validate", "--store", url, "--decode-frames", "all"])
    assert res.exit_code == 0 and "6 episodes valid" in res.output, res.output
    rrd = tmp_path / "ep.rrd"
    res = runner.invoke(app, ["view", "episode", "2", "--store", url, "--save", str(rrd)])
    assert res.exit_code == 0 and rrd.stat().st_size > 10_000, res.output
    for note in ("computed and stored", "up to date (reused)"):  # stored in the store, then found there
        res = runner.invoke(app, ["stats", "--store", url, "--horizon", "8", "--json"])
        assert res.exit_code == 0, res.output
        entry = json.loads(res.stdout)
        assert entry["descriptor"]["count"] == 6 and note in entry["note"], entry["note"]
    res = _convert(lab, url)  # a rerun into the same object store skips every committed episode
    assert res.exit_code == 0 and "6 already in the store" in res.output, res.output


def test_one_line_errors_on_s3(s3, lab):
    res = runner.invoke(app, ["info", "--store", f"s3://{BUCKET}/missing.zarr"])
    assert res.exit_code == 1 and "no store at s3://" in res.output and "Traceback" not in res.output, res.output
    res = _convert(lab, "s3://no-such-bucket/s.zarr")
    assert res.exit_code == 1 and "bucket 'no-such-bucket' does not exist" in res.output, res.output
    s3.filesystem().pipe(f"{BUCKET}/foreign/data.bin", b"not a store")
    res = _convert(lab, f"s3://{BUCKET}/foreign")
    assert res.exit_code == 1 and "holds objects that are not an e2data store" in res.output, res.output


def test_one_rule_says_which_store_paths_are_urls(lab, tmp_path):
    """``store.remote.is_url`` is the one rule: ``<protocol>://`` is a URL (fsspec), anything else a local path;
    ``file://`` is a URL like any other, so a local store opened by its ``file://`` URL reads through fsspec's
    local file system and gives the same episodes and frame bytes as by its path."""
    from e2data.store.remote import RangedBytes, is_url

    for url in ("s3://bucket/s.zarr", "gs://bucket/s.zarr", "memory://s.zarr", "file:///data/s.zarr"):
        assert is_url(url), url
    for path in ("s.zarr", "out/s.zarr", "/data/s.zarr", Path("/data/s.zarr"), "~/s.zarr", "C:\\data\\s.zarr"):
        assert not is_url(path), path
    local = tmp_path / "s.zarr"
    assert _convert(lab, str(local)).exit_code == 0
    by_path, by_url = e2data.open_store(local), e2data.open_store(f"file://{local}")
    assert by_path.local_root == local and by_path.remote is None
    assert by_url.local_root is None and by_url.remote is not None
    assert len(by_url) == len(by_path) == 6
    ep_url, ep_path = by_url.episode(2), by_path.episode(2)
    assert ep_url.source_id == ep_path.source_id
    wanted = [(cam, t) for cam in ep_url.cameras.values() for t in (0, len(cam) - 1)]
    assert all(isinstance(cam.frame_request(t)[0], RangedBytes) for cam, t in wanted)
    assert by_url.encoded_frames(wanted) == [ep_path.cameras[cam.name].encoded(t) for cam, t in wanted]
    res = runner.invoke(app, ["info", "--store", f"file://{local}", "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["episodes"] == 6, res.output


def test_frames_are_ranged_reads_equal_to_zarr_and_local(s3_store):
    from e2data.store.remote import RangedBytes

    url, local = s3_store
    remote, here = e2data.open_store(url), e2data.open_store(local)
    assert remote.remote is not None and here.remote is None
    wanted = []
    for er, el in zip(remote, here):
        assert er.source_id == el.source_id
        np.testing.assert_array_equal(er.ee_pose, el.ee_pose)
        for name, cam in er.cameras.items():
            reader, offset, length = cam.frame_request(3)
            assert isinstance(reader, RangedBytes) and len(reader.ranges(offset, length)) == 1  # one ranged GET
            frames = cam._seg.array(f"cameras/{name}/frames")
            assert cam.encoded(3) == frames[offset : offset + length].tobytes() == el.cameras[name].encoded(3)
            wanted += [(cam, t) for t in (0, len(cam) - 1)]
    batch = remote.encoded_frames(wanted)  # one cat_ranges call for every camera of every episode
    assert batch == [cam.encoded(t) for cam, t in wanted]


def test_ranged_reads_across_chunks_and_unwritten_chunks(s3):
    import zarr

    from e2data.store.remote import RemoteRoot, read_ranges

    url = f"s3://{BUCKET}/bytes.zarr"
    arr = zarr.create_array(url, shape=(1000,), chunks=(64,), dtype="uint8", compressors=None, fill_value=0)
    data = np.random.default_rng(0).integers(0, 255, 1000, dtype=np.uint8)
    data[640:768] = 0
    arr[:640] = data[:640]
    arr[768:] = data[768:]  # chunks 10 and 11 stay unwritten (fill value)
    reader = RemoteRoot(url).byte_array(zarr.open_array(url, mode="r"))
    cases = [(0, 64), (60, 10), (100, 300), (630, 20), (700, 10), (990, 10)]
    assert [len(reader.ranges(o, n)) for o, n in cases] == [1, 2, 6, 2, 2, 1]
    assert read_ranges([(reader, o, n) for o, n in cases]) == [data[o : o + n].tobytes() for o, n in cases]


def test_loader_reads_frames_from_s3(s3_store):
    from e2data.learning.dataset import DataConfig, StoreDataset
    from e2data.learning.sampling import make_loader

    url, local = s3_store
    config = dict(cameras=["front", "wrist"], image_size=32, horizon=8, val_fraction=0.0)
    remote = StoreDataset(DataConfig(stores=[url], **config), split="all")
    here = StoreDataset(DataConfig(stores=[local], **config), split="all")
    assert len(remote) == len(here) == 6 * 23
    batch_r = next(iter(make_loader(remote, 8, seed=1, num_samples=8)))
    batch_l = next(iter(make_loader(here, 8, seed=1, num_samples=8)))
    for key in ("images", "target", "T_ref_cam"):
        np.testing.assert_array_equal(batch_r[key].numpy(), batch_l[key].numpy())
    assert [remote[i]["images"].tolist() for i in (0, 50)] == [here[i]["images"].tolist() for i in (0, 50)]
    forked = next(iter(make_loader(remote, 8, workers=2, seed=1, num_samples=8)))  # workers open their own clients
    np.testing.assert_array_equal(forked["images"].numpy(), batch_l["images"].numpy())


def test_calibration_versions_on_s3(s3, s3_store):
    """What `calibrate run --write` stores (a calibration version over the segments), `calibrate list` and `activate`,
    on S3. The COLMAP solve itself is tested in test_calibrate.py; here the store side gets known poses."""
    from e2data import geometry
    from e2data.store import calibrations

    url = f"s3://{BUCKET}/calibrated.zarr"
    s3.filesystem().copy(f"{BUCKET}/s.zarr", f"{BUCKET}/calibrated.zarr", recursive=True)
    ep = e2data.open_store(url).episode(1)
    shift = geometry.make_pose(np.eye(3), [0.0, 0.01, 0.0])  # the fixed camera 1 cm to the side
    poses = shift @ ep.cameras["front"].pose
    name = calibrations.write_version(
        url,
        [(ep, {"front": {"poses": poses, "K": ep.cameras["front"].K, "record": {"method": "test"}}})],
        {"method": "test"},
    )
    again = e2data.open_store(url)
    np.testing.assert_allclose(again.episode(1).cameras["front"].pose, poses)
    np.testing.assert_allclose(
        again.episode(0).cameras["front"].pose, e2data.open_store(s3_store[0]).episode(0).cameras["front"].pose
    )
    res = runner.invoke(app, ["validate", "--store", url])  # targets were recomputed from the new poses
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["calibrate", "list", "--store", url, "--json"])
    assert res.exit_code == 0 and [v["name"] for v in json.loads(res.stdout) if v["in_force"]] == [name], res.output
    assert runner.invoke(app, ["calibrate", "activate", "source", "--store", url]).exit_code == 0
    np.testing.assert_allclose(e2data.open_store(url).episode(1).cameras["front"].pose, ep.cameras["front"].pose)


# --------------------------------------------------------------------------- commits on the object store
KILL_AT_COMMIT = textwrap.dedent("""
    import os, signal, sys
    import zarr.storage
    from e2data.converters import make_converter
    from e2data.pipeline import run_conversion
    from e2data.store import writer

    kill_at = int(sys.argv[3])
    if kill_at:
        commits, original_write, original_set = [0], writer.StoreWriter.write, zarr.storage.FsspecStore.set

        def write(self, *a, **k):  # count the episodes this process writes
            commits[0] += 1
            return original_write(self, *a, **k)

        async def set(self, key, value, *a, **k):
            # the commit is the PUT of the segment group's zarr.json (segments/<segment>/zarr.json): die
            # right before it, with every array chunk of the episode already on the server
            parts = key.split("/")
            if commits[0] == kill_at and len(parts) == 3 and parts[0] == "segments" and parts[2] == "zarr.json":
                os.kill(os.getpid(), signal.SIGKILL)
            return await original_set(self, key, value, *a, **k)

        writer.StoreWriter.write, zarr.storage.FsspecStore.set = write, set
    run_conversion(make_converter("custom", input=sys.argv[1], spec="ur5_robotiq"), sys.argv[2])
""")


def _visible_episodes_are_whole(url: str, checked: set | None = None) -> int:
    """Open the store as a reader would and check every visible episode completely (those not in
    ``checked``: committed rows never change); returns the number of visible episodes."""
    store = e2data.open_store(url)
    checked = set() if checked is None else checked
    for ep in store:
        if ep.record["key"] not in checked:
            assert validate_episode(ep, decode_frames="all") == [], ep
            checked.add(ep.record["key"])
    return len(store)


def test_killed_writer_leaves_no_half_written_episode_on_s3(s3, lab):
    url = f"s3://{BUCKET}/kill.zarr"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", KILL_AT_COMMIT, str(lab), url, "3"], env=env)
    seen, checked = set(), set()
    while proc.poll() is None:  # a concurrent reader: every snapshot holds whole episodes only
        try:
            seen.add(_visible_episodes_are_whole(url, checked))
        except E2DataError:  # the store is not created yet
            pass
        time.sleep(0.2)
    assert proc.returncode == -signal.SIGKILL
    store = e2data.open_store(url)
    assert len(store) == 2 and seen <= {0, 1, 2}
    seg = store.segments[0]
    stop = seg.info.rows
    unseen = seg.array("cameras/front/frame_index")[stop : stop + 24]
    assert (unseen[:, 1] > 0).all()  # the third episode's rows were written, but nothing refers to them
    subprocess.run([sys.executable, "-c", KILL_AT_COMMIT, str(lab), url, "0"], env=env, check=True)
    assert _visible_episodes_are_whole(url) == 6
    assert sorted(ep.source_id for ep in e2data.open_store(url)) == [f"episode_{i:06d}" for i in range(6)]


def test_delete_undo_and_compact_on_s3(s3, lab):
    """Curation's store-level commands on an object store: delete is one atomic commit of tombstones, undo
    restores, compact rewrites the segment without the dead rows and removes the old objects."""
    url = f"s3://{BUCKET}/curate.zarr"
    assert _convert(lab, url).exit_code == 0
    before = [ep.source_id for ep in e2data.open_store(url)]
    res = runner.invoke(app, ["delete", "--store", url, "--episodes", "1,4", "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["remaining"] == 4, res.output
    assert len(e2data.open_store(url)) == 4
    res = runner.invoke(app, ["delete", "--store", url, "--undo"])
    assert res.exit_code == 0 and [ep.source_id for ep in e2data.open_store(url)] == before, res.output
    assert runner.invoke(app, ["delete", "--store", url, "--episodes", "1,4"]).exit_code == 0
    fs = s3.filesystem()
    old_segments = [p for p in fs.ls(f"{BUCKET}/curate.zarr/segments", detail=False) if not p.endswith("zarr.json")]
    res = runner.invoke(app, ["compact", "--store", url, "--min-age", "0", "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert report["dead_episodes"] == 2 and len(report["rewritten"]) == 1, report
    assert report["bytes_after"] < report["bytes_before"]
    store = e2data.open_store(url)
    assert [ep.source_id for ep in store] == [before[i] for i in (0, 2, 3, 5)]
    assert all(validate_episode(ep, decode_frames="all") == [] for ep in store)
    now = [
        p for p in fs.ls(f"{BUCKET}/curate.zarr/segments", detail=False, refresh=True) if not p.endswith("zarr.json")
    ]
    assert (
        len(old_segments) == 1 and len(now) == 1 and not set(now) & set(old_segments)
    )  # the old segment's objects are gone
    res = runner.invoke(app, ["delete", "--store", url, "--undo", "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["restored"] == 0  # compacted: nothing to restore


# --------------------------------------------------------------------------- a real Dask cluster
def _shard_counts(url: str) -> dict[str, int]:
    """Committed episodes per shard (segment names carry ``-s<i>of<n>-``)."""
    counts: dict[str, int] = {}
    for entry in e2data.open_store(url).index:
        shard = entry.segment.name.split("-")[-2]
        counts[shard] = counts.get(shard, 0) + 1
    return counts


def test_dask_cluster_with_a_killed_worker_converts_every_episode_once(s3, tmp_path_factory):
    from dask.distributed import Client

    # shards long enough that the kill lands mid-shard on an idle machine (24 episodes raced it: the commits
    # overlap the next episode's conversion)
    episodes, per_shard = 48, 24
    lab = write_lab_recordings(tmp_path_factory.mktemp("lab10"), episodes=episodes, steps=24)
    url, port = f"s3://{BUCKET}/dask.zarr", free_port()
    address = f"tcp://127.0.0.1:{port}"
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), "COLUMNS": "200"}
    quiet = dict(env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [
        subprocess.Popen(
            [bin_dir / "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], **quiet
        )
    ]
    client = None
    try:
        workers = {
            f"w{i}": subprocess.Popen(
                [
                    bin_dir / "dask",
                    "worker",
                    address,
                    "--name",
                    f"w{i}",
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                ],
                **quiet,
            )
            for i in range(2)
        }
        procs += workers.values()
        client = Client(address, timeout=60)
        client.wait_for_workers(2, timeout=120)
        command = [
            bin_dir / "e2data",
            "convert",
            "custom",
            "--input",
            str(lab),
            "--spec",
            SPEC,
            "--out",
            url,
            "--scheduler",
            address,
        ]
        convert = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(convert)
        killed = None
        while convert.poll() is None and killed is None:  # both shards under way, neither near its end
            try:
                counts = _shard_counts(url)
            except E2DataError:
                counts = {}
            if len(counts) == 2 and all(1 <= n <= per_shard - 2 for n in counts.values()):
                busy = [
                    w["name"] for addr, w in client.scheduler_info()["workers"].items() if client.processing()[addr]
                ]
                killed = busy[0]
                workers[killed].send_signal(signal.SIGKILL)
            time.sleep(0.1)
        output = convert.communicate(timeout=300)[0]
        assert killed is not None, f"the conversion ended before a worker could be killed: {output}"
        assert convert.returncode == 0, output  # the killed worker's shard was rescheduled on the other one
        rerun = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
        assert rerun.returncode == 0 and f"{episodes} already in the store" in rerun.stdout, rerun
    finally:
        if client is not None:
            client.close()
        for p in reversed(procs):
            if p.poll() is None:
                p.kill()
                p.wait()
    store = e2data.open_store(url)
    assert sorted(ep.source_id for ep in store) == [f"episode_{i:06d}" for i in range(episodes)]  # each exactly once
    assert len(store.segments) == 3  # two shards plus the rescheduled remainder of the killed one
    assert _visible_episodes_are_whole(url) == episodes


LOCAL_CLUSTER_RUN = textwrap.dedent("""
    import json, logging, sys, time

    logging.basicConfig()  # as tensorflow-datasets (absl) does: a root handler before distributed is imported
    import dask
    from e2data import profiling
    from e2data.parallel import run_distributed

    def run(out, config):
        profile, events = profiling.enable(), []  # before the cluster starts: its workers profile too
        with dask.config.set(config):
            report = run_distributed("custom", {"input": sys.argv[1], "spec": "ur5_robotiq"}, out, workers=2,
                                     progress=lambda advance, text, total=None: events.append([advance, text, total]))
        shards = [e for e in profile.events if e["name"] == "shard"]
        return {"written": report.written, "shards": shards, "events": events}

    if __name__ == "__main__":
        called = time.time()
        default = run(sys.argv[2], {})
        more = run(sys.argv[3], {"e2data.shards": 3, "e2data.pin-cores": False})
        print(json.dumps({"called": called, "default": default, "more": more}))
""")


def test_local_cluster_run_is_quiet_and_profiles_every_shard(lab, tmp_path):
    """``--workers N``: Dask's start/shutdown INFO lines and the nanny's kill warnings stay off the terminal even
    when the root logger already has a handler; with profiling on, every task returns its shard's event to the
    client; the progress events add up; ``e2data.shards`` and ``e2data.pin-cores`` change the tasks and the
    pinning."""
    script = tmp_path / "run.py"
    script.write_text(LOCAL_CLUSTER_RUN)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    res = subprocess.run(
        [sys.executable, str(script), str(lab), str(tmp_path / "s.zarr"), str(tmp_path / "more.zarr")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    for noise in ("INFO", "still alive", "Traceback"):  # Dask's INFO lines, the nanny's kill, a shutdown race
        assert noise not in res.stderr, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    available = sorted(os.sched_getaffinity(0))
    for run, shards in ((out["default"], 2), (out["more"], 3)):
        events = run["shards"]
        assert run["written"] == 6 and len(events) == shards and len({e["worker"] for e in events}) == 2, run
        assert sorted(e["shard"] for e in events) == list(range(shards)) and sum(e["episodes"] for e in events) == 6
        for e in events:
            assert out["called"] <= e["start"] <= e["first_episode"] <= e["end"] <= e["time"] and e["cpu"] > 0, e
        # the progress bar's feed: every shard's events reach the client, the total once every shard told its own
        progress = run["events"]
        assert sum(advance for advance, _, _ in progress) == 6 and progress[-1][2] == 6, progress
        assert all(total in (None, 6) for _, _, total in progress)
        assert any(text.startswith("custom") for _, text, _ in progress)
    cores = [e["cores"] for e in out["default"]["shards"]]
    if pins_workers(2):  # one worker per core: each worker, every thread of it, on a core of its own
        assert all(len(c) == 1 for c in cores) and sorted(c[0] for c in cores) == available, cores
    else:
        assert all(c == available for c in cores), cores
    assert all(e["cores"] == available for e in out["more"]["shards"])  # e2data.pin-cores false: not pinned


def test_local_cluster_pins_one_worker_per_core_only():
    """Pinning is for a local cluster that has a worker for every core: fewer workers (or one) may move to a free
    core, and more would share cores the kernel could not rebalance; ``e2data.pin-cores`` false turns it off."""
    import dask

    cores = len(os.sched_getaffinity(0))
    assert not pins_workers(1) and not pins_workers(cores + 1)
    assert pins_workers(cores) == (cores >= 2)
    if cores > 2:
        assert not pins_workers(cores - 1)
    with dask.config.set({"e2data.pin-cores": False}):
        assert not pins_workers(cores)


def test_bad_options_on_dask_workers_fail_in_one_line_before_the_store_exists(tmp_path):
    """``--workers N``: the converter is built on the workers (the client never imports the source's libraries);
    a bad option is still one line, with no worker traceback ("Compute Failed"), and no store is created."""
    out = tmp_path / "s.zarr"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "e2data.cli",
            "convert",
            "custom",
            "--input",
            str(tmp_path / "missing"),
            "--spec",
            "ur5_robotiq",
            "--out",
            str(out),
            "--workers",
            "2",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"},
        timeout=300,
    )
    assert res.returncode == 1, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and str(tmp_path / "missing") in lines[0], res.stderr
    assert not out.exists()
