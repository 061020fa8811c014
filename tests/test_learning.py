"""The loader, the policy, training/resume and closed-loop evaluation, on the real Meta-world fixture store.

Torch runs on one CPU thread (the tests share a small machine); models are tiny but the code paths are
the ones `e2data train` / `e2data eval metaworld` use.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

from typer.testing import CliRunner  # noqa: E402

from e2data import action_spaces, geometry  # noqa: E402
from e2data.cli import app  # noqa: E402
from e2data.learning.dataset import DataConfig, StoreDataset  # noqa: E402
from e2data.learning.observation import decode_fitted, fit_image, image_fit  # noqa: E402
from e2data.learning.sampling import MixtureSampler, make_loader  # noqa: E402
from e2data.store.reader import open_store  # noqa: E402

torch.set_num_threads(1)
CAMS = ["corner", "corner2", "gripperPOV"]
TINY = [
    "--hidden",
    "32",
    "--image-size",
    "32",
    "--horizon",
    "8",
    "--batch-size",
    "8",
    "--lr",
    "1e-3",
    "--warmup",
    "5",
    "--threads",
    "1",
    "--val-every",
    "10",
    "--checkpoint-every",
    "10",
]


def _cfg(store, **kw):
    base = dict(stores=[str(store)], image_size=32, horizon=8, val_fraction=0.0, cameras=CAMS)
    base.update(kw)
    return DataConfig(**base)


# --------------------------------------------------------------------------- images and K
def test_fit_image_keeps_projection_non_square():
    """A point drawn at its projection in a 80x48 image lands where the adjusted K projects it after
    the aspect-keeping resize to 40x40 (24 px of image, 8 px padding above and below)."""
    H, W = 48, 80
    K = np.array([[60.0, 0, 41.3], [0, 60.0, 22.7], [0, 0, 1]])
    p = np.array([0.11, -0.05, 1.0])
    uv = (K @ p)[:2] / p[2]
    img = np.zeros((H, W, 3), np.uint8)
    yy, xx = np.mgrid[0:H, 0:W]
    blob = np.exp(-((xx - uv[0]) ** 2 + (yy - uv[1]) ** 2) / (2 * 2.0**2))
    img[..., 0] = np.round(255 * blob).astype(np.uint8)
    out, mask, K2 = fit_image(img, K, 40)
    assert mask.sum() == 40 * 24 and mask[8:32].all() and not mask[:8].any()
    w = out[..., 0].astype(float)
    yy, xx = np.mgrid[0:40, 0:40]
    centroid = np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum()
    uv2 = (K2 @ p)[:2] / p[2]
    assert np.abs(centroid - uv2).max() < 0.15, (centroid, uv2)


def test_reduced_jpeg_decode_keeps_the_projection():
    """The loader decodes JPEG frames at a reduced DCT scale when the input is small: a blob drawn at a point's
    projection in a 160x96 JPEG lands where the adjusted K projects it in the 32 px input (decoded at 1/4 =
    40x24, then area-resized to 32x19), and the picture matches the full decode + resize to ~1 grey level."""
    from e2data import images

    H, W = 96, 160
    K = np.array([[120.0, 0, 83.3], [0, 120.0, 45.1], [0, 0, 1]])
    p = np.array([0.13, -0.06, 1.0])
    uv = (K @ p)[:2] / p[2]
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 1] = np.round(255 * np.exp(-((xx - uv[0]) ** 2 + (yy - uv[1]) ** 2) / (2 * 5.0**2))).astype(np.uint8)
    data = images.encode(img, "jpeg", 95)
    fit = image_fit(W, H, 32, reduced_decode=True)
    assert fit.reduce == 4 and (fit.new_width, fit.new_height) == (32, 19)
    small = decode_fitted(data, fit)
    full, _, K2 = fit_image(images.decode(data), K, 32)
    region = full[fit.top : fit.top + 19]
    assert np.abs(small.astype(int) - region).mean() < 1.5
    w = small[..., 1].astype(float)
    yy, xx = np.mgrid[0:19, 0:32]
    centroid = np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum() + [0, fit.top]
    np.testing.assert_allclose(K2, fit.K_map @ K)
    assert np.abs(centroid - (K2 @ p)[:2] / p[2]).max() < 0.15
    assert np.array_equal(decode_fitted(data, image_fit(W, H, 32)), region)  # without reduction: the full path


# --------------------------------------------------------------------------- loader
def test_loader_returns_exactly_the_stored_targets(metaworld_store):
    ds = StoreDataset(_cfg(metaworld_store), "all")
    s = open_store(metaworld_store)
    entry, t = ds.locate(17)
    sample = ds[17]  # evaluation sample: cameras in configured order, reference = corner
    ep = s.episode(entry.episode)
    assert sample["ref_camera"] == "corner" and sample["t"] == t
    assert np.array_equal(sample["target"], ep.cameras["corner"].targets[t, :8])
    assert np.array_equal(sample["target_mask"], ep.targets_mask["corner"][t, :8])
    assert sample["language"] == ep.language[0]
    # training samples shuffle the cameras: the target is the stored one of whichever camera is the reference
    refs = set()
    for seed in range(30):
        sm = ds[(17, seed)]
        refs.add(sm["ref_camera"])
        assert np.array_equal(sm["target"], ep.cameras[sm["ref_camera"]].targets[t, :8])
        np.testing.assert_allclose(sm["T_base_ref"], ep.cameras[sm["ref_camera"]].pose[t])
    assert refs == set(CAMS)
    # relative geometry: camera i in the reference frame, EE in the reference frame, K of the resized image
    Tr = ep.cameras["corner"].pose[t]
    for i, c in enumerate(CAMS):
        np.testing.assert_allclose(sample["T_ref_cam"][i], geometry.inv(Tr) @ ep.cameras[c].pose[t], atol=1e-6)
        uv, _ = geometry.project(ep.cameras[c].K[t], ep.cameras[c].pose[t], ep.ee_pose[t, :3, 3])  # 64 px store
        T_c_ee = np.linalg.inv(sample["T_ref_cam"][i].astype(np.float64)) @ sample["T_ref_ee"]
        uv2, _ = geometry.project(sample["K"][i], np.eye(4), T_c_ee[:3, 3])  # 32 px sample
        np.testing.assert_allclose(uv2, (uv + 0.5) * 0.5 - 0.5, atol=1e-3)
    assert sample["images"].shape == (3, 3, 32, 32) and sample["images"].dtype == np.uint8
    assert sample["image_mask"].all() and sample["camera_mask"].all()


@pytest.mark.parametrize("space", ["ours", "ee", "be", "ce", "full"])
def test_decoded_targets_reproduce_future_ee_poses(metaworld_store, space):
    ds = StoreDataset(_cfg(metaworld_store, action_space=space, horizon=12), "all")
    ep = open_store(metaworld_store).episode(0)
    decode = action_spaces.ACTION_SPACES[space].decode
    for i, seed in [(3, 0), (20, 1), (len(ep) - 5, 2)]:
        sm = ds[(i, seed)]
        t = sm["t"]
        fut = decode(sm["T_base_ref"], sm["ee_pose"], sm["target"][:, :9].astype(np.float64))
        k = np.minimum(t + np.arange(1, 13), len(ep) - 1)
        np.testing.assert_allclose(fut[:, :3, 3], ep.ee_pose[k, :3, 3], atol=2e-6)
        assert geometry.rotation_angle(fut[:, :3, :3], ep.ee_pose[k, :3, :3]).max() < 1e-4
        np.testing.assert_allclose(sm["target"][:, 9], geometry.gripper_to_target(ep.gripper_cmd[k]), atol=1e-6)
        assert np.array_equal(sm["target_mask"], t + np.arange(1, 13) <= len(ep) - 1)
        if space == "ours":  # the model's relative view decodes too: the target is invariant to the base frame
            rel = decode(np.eye(4), sm["T_ref_ee"].astype(np.float64), sm["target"][:, :9].astype(np.float64))
            np.testing.assert_allclose((sm["T_base_ref"] @ rel)[:, :3, 3], ep.ee_pose[k, :3, 3], atol=2e-5)


def test_targets_beyond_the_stored_horizon_come_from_the_same_function(metaworld_store):
    """The stored targets are a cache of targets.chunk: a horizon longer than the stored one (32) is computed
    from the poses and agrees with the cache where both exist; chunk of every step equals the stored array."""
    from e2data import targets

    ep = open_store(metaworld_store).episode(0)
    ds = StoreDataset(_cfg(metaworld_store, horizon=40), "all")
    cached = StoreDataset(_cfg(metaworld_store, horizon=32), "all")
    for i in (0, 25, len(ep) - 3):
        long, short = ds[i], cached[i]
        assert long["target"].shape == (40, 10) and long["t"] == short["t"]
        np.testing.assert_allclose(long["target"][:32], short["target"], atol=1e-6)
        assert np.array_equal(long["target_mask"][:32], short["target_mask"])
    spec = targets.TargetSpec.from_attrs(ep.target_spec)
    g = targets.gripper_for_targets(ep.gripper, ep.gripper_cmd)
    y, mask = targets.chunk(ep.cameras["corner2"].pose, ep.ee_pose, g, spec)
    np.testing.assert_allclose(y, ep.cameras["corner2"].targets, atol=1e-6)
    assert np.array_equal(mask, ep.horizon_mask) and np.array_equal(mask, ep.targets_mask["corner2"])
    poses, openness = targets.decode(y[5], ep.cameras["corner2"].pose[5], ep.ee_pose[5])
    future = np.minimum(5 + np.arange(1, 33), len(ep) - 1)
    np.testing.assert_allclose(poses[:, :3, 3], ep.ee_pose[future, :3, 3], atol=2e-6)
    np.testing.assert_allclose(openness, ep.gripper_cmd[future], atol=1e-6)


def test_split_is_by_episode_and_deterministic(metaworld_store):
    tr = StoreDataset(_cfg(metaworld_store, val_fraction=0.3), "train")
    va = StoreDataset(_cfg(metaworld_store, val_fraction=0.3), "val")
    assert set(tr.episodes()).isdisjoint(va.episodes())
    assert sorted(tr.episodes() + va.episodes()) == [(0, 0), (0, 1)]
    assert StoreDataset(_cfg(metaworld_store, val_fraction=0.3), "val").episodes() == va.episodes()


def test_mixture_weights_and_resumable_stream(metaworld_store):
    ds = StoreDataset(_cfg(metaworld_store, stores=[str(metaworld_store)] * 2, weights=[3.0, 1.0]), "all")
    draws = list(MixtureSampler(ds, seed=5, num_samples=6000))
    lo, hi = ds.store_ranges[1]
    frac_second = np.mean([lo <= i < hi for i, _ in draws])
    assert abs(frac_second - 0.25) < 0.03
    assert draws == list(MixtureSampler(ds, seed=5, num_samples=6000))
    assert draws[4500:] == list(MixtureSampler(ds, seed=5, start=4500, num_samples=1500))
    assert draws != list(MixtureSampler(ds, seed=6, num_samples=6000))


class _CountingDataset(StoreDataset):
    def sample(self, *args, **kwargs):
        s = super().sample(*args, **kwargs)
        s["opens"] = self.open_count
        import os

        s["pid"] = os.getpid()
        return s


def test_workers_open_store_once_and_match_single_process(metaworld_store):
    ds = _CountingDataset(_cfg(metaworld_store), "all")
    single = list(make_loader(ds, 4, workers=0, seed=3, num_samples=16))
    multi = list(make_loader(ds, 4, workers=2, seed=3, num_samples=16))
    for a, b in zip(single, multi):
        assert torch.equal(a["images"], b["images"]) and torch.equal(a["target"], b["target"])
        assert a["ref_camera"] == b["ref_camera"]
    assert len({int(p) for b in multi for p in b["pid"]}) == 2
    assert all(int(o) == 1 for b in multi for o in b["opens"])


# --------------------------------------------------------------------------- training
def _metrics(run):
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def trained_run(metaworld_store, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "reach"
    r = CliRunner().invoke(
        app,
        [
            "train",
            "--store",
            str(metaworld_store),
            "--out",
            str(run),
            "--steps",
            "30",
            "--cameras",
            ",".join(CAMS),
            "--val-fraction",
            "0",
        ]
        + TINY,
    )
    assert r.exit_code == 0, r.output
    return run


def test_training_reduces_loss_and_resume_continues_exactly(trained_run, metaworld_store, tmp_path):
    from e2data.learning.checkpoint import load_checkpoint

    rows = _metrics(trained_run)
    assert [int(r["step"]) for r in rows][-1] == 30
    first, last = float(rows[0]["loss"]), float(rows[-1]["loss"])
    assert last < 0.8 * first, rows
    ck = load_checkpoint(trained_run)
    assert ck["step"] == 30 and ck["data"]["cameras"] == CAMS
    assert np.asarray(ck["normalisation"]["mean"]).shape == (8, 10)

    # the same run interrupted at 20 and resumed to 30 ends with identical weights
    part = tmp_path / "part"
    args = ["train", "--store", str(metaworld_store), "--cameras", ",".join(CAMS), "--val-fraction", "0"] + TINY
    assert CliRunner().invoke(app, args + ["--out", str(part), "--steps", "20"]).exit_code == 0
    r = CliRunner().invoke(
        app,
        [
            "train",
            "--store",
            str(metaworld_store),
            "--out",
            str(part),
            "--steps",
            "30",
            "--resume",
            "--threads",
            "1",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["step"] == 30 and summary["checkpoint"] == f"{part}/last.pt" and summary["loss"] > 0
    ck2 = load_checkpoint(part)
    assert ck2["step"] == 30
    for k, v in ck["model"].items():
        assert torch.allclose(v, ck2["model"][k], atol=1e-6), k
    assert [int(x["step"]) for x in _metrics(part)] == [int(x["step"]) for x in rows]

    again = CliRunner().invoke(app, args + ["--out", str(part), "--steps", "40"])
    assert again.exit_code == 1 and "--resume" in again.output


def test_cosine_schedule_warms_up_then_decays_to_zero(metaworld_store, tmp_path):
    args = ["train", "--store", str(metaworld_store), "--cameras", ",".join(CAMS), "--val-fraction", "0"] + TINY
    r = CliRunner().invoke(
        app,
        args
        + [
            "--out",
            str(tmp_path / "cos"),
            "--steps",
            "20",
            "--lr-schedule",
            "cosine",
            "--warmup",
            "4",
            "--val-every",
            "5",
        ],
    )
    assert r.exit_code == 0, r.output
    lrs = [float(row["lr"]) for row in _metrics(tmp_path / "cos")]
    assert lrs[0] > lrs[1] > lrs[2] > lrs[-1] == 0.0 and lrs[0] <= 1e-3, lrs
    bad = CliRunner().invoke(app, args + ["--out", str(tmp_path / "bad"), "--steps", "2", "--lr-schedule", "linear"])
    assert bad.exit_code == 1 and "--lr-schedule" in bad.output and "Traceback" not in bad.output
    early = CliRunner().invoke(
        app,
        [
            "train",
            "--store",
            str(tmp_path / "missing.zarr"),
            "--out",
            str(tmp_path / "early"),
            "--lr-schedule",
            "linear",
        ],
    )  # refused before the store is opened
    assert early.exit_code == 1 and "--lr-schedule 'linear'" in early.output and "missing.zarr" not in early.output


def test_train_bad_input_is_one_line(tmp_path, monkeypatch):
    r = CliRunner().invoke(app, ["train", "--store", str(tmp_path / "missing.zarr"), "--out", str(tmp_path / "r")])
    assert r.exit_code == 1 and "no store at" in r.output and "Traceback" not in r.output
    monkeypatch.setenv("E2DATA_STORE", str(tmp_path / "from-env.zarr"))  # --store defaults like every command
    r = CliRunner().invoke(app, ["train", "--out", str(tmp_path / "r")])
    assert r.exit_code == 1 and "from-env.zarr" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["train", "--store", str(tmp_path), "--action-space", "xyz"])
    assert r.exit_code == 1 and "--action-space" in r.output


def test_train_takes_a_named_split_and_the_stores_own_statistics(metaworld_store, tmp_path):
    """--split trains on a part of the store's named split and validates on its val part; the target
    normalisation is the store's stored statistics (e2data stats) exactly when they describe the run's
    training episodes, else computed, and the summary says which."""
    import shutil

    from e2data.curation.splits import part_of
    from e2data.learning.checkpoint import load_checkpoint

    store = tmp_path / "store.zarr"
    shutil.copytree(metaworld_store, store)
    eps = list(open_store(store))
    seed = next(
        k
        for k in range(100)
        if sorted(part_of({"source": e.source, "source_id": e.source_id}, {"val": 0.5, "seed": k}) for e in eps)
        == ["train", "val"]
    )
    train_ep = next(
        e.index
        for e in eps
        if part_of({"source": e.source, "source_id": e.source_id}, {"val": 0.5, "seed": seed}) == "train"
    )
    assert (
        CliRunner()
        .invoke(app, ["split", "--store", str(store), "--val", "0.5", "--test", "0", "--seed", str(seed)])
        .exit_code
        == 0
    )
    common = ["train", "--store", str(store), "--cameras", ",".join(CAMS), "--steps", "2", "--json"] + TINY
    args = common + ["--split", "train"]

    r = CliRunner().invoke(app, args + ["--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["normalisation"].startswith("computed from")
    ck = load_checkpoint(tmp_path / "a")
    assert (
        ck["data"]["split"] == "train" and ck["samples"]["train_episodes"] == 1 and ck["samples"]["val_episodes"] == 1
    )
    ds = StoreDataset(DataConfig(**ck["data"]), "train")
    assert ds.episodes() == [(0, train_ep)]

    s = CliRunner().invoke(
        app,
        [
            "stats",
            "--store",
            str(store),
            "--horizon",
            "8",
            "--split",
            "train",
            "--cameras",
            ",".join(CAMS),
            "--image-frames",
            "0",
            "--json",
        ],
    )
    assert s.exit_code == 0, s.output
    entry = json.loads(s.stdout)
    r = CliRunner().invoke(app, args + ["--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["normalisation"].startswith(f"stored statistics {entry['id']}")
    mean = np.array(entry["fields"]["targets/step"]["mean"]).reshape(8, 10)
    np.testing.assert_allclose(
        np.asarray(load_checkpoint(tmp_path / "b")["normalisation"]["mean"]), mean, rtol=1e-6, atol=1e-7
    )
    # the same stats do not describe a run on every episode: that run computes its own
    r = CliRunner().invoke(app, common + ["--val-fraction", "0", "--out", str(tmp_path / "c")])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["normalisation"].startswith("computed from")
    assert json.loads(r.stdout)["val_skipped"] == "--val-fraction 0" and "no validation" not in r.stderr
    r = CliRunner().invoke(
        app, ["train", "--store", str(metaworld_store), "--split", "train", "--out", str(tmp_path / "d")]
    )
    assert r.exit_code == 1 and "has no split yet" in r.output


def test_a_val_part_without_samples_is_said_and_recorded(metaworld_store, tmp_path):
    """Validation is asked for (--val-fraction 0.5) but the one selected episode goes to training: the run
    says so in one line on stderr, trains, and records why it has no validation (summary, config.json,
    checkpoint, an empty val_loss column). A run that validates records nothing."""
    from e2data.learning.checkpoint import load_checkpoint

    args = ["train", "--store", str(metaworld_store), "--cameras", ",".join(CAMS), "--steps", "2", "--json"] + TINY
    r = CliRunner().invoke(app, args + ["--val-fraction", "0.5", "--where", "index = 0", "--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    notes = [line for line in r.stderr.splitlines() if "no validation" in line]
    assert notes == [
        f"no validation: no val samples in {metaworld_store} (episodes need >= 2 steps and the cameras {CAMS})"
    ]
    summary = json.loads(r.stdout)
    assert summary["val_loss"] is None and summary["val_skipped"].startswith("no val samples in")
    assert json.loads((tmp_path / "a" / "config.json").read_text())["val_skipped"] == summary["val_skipped"]
    assert load_checkpoint(tmp_path / "a")["val_skipped"] == summary["val_skipped"]
    assert [row["val_loss"] for row in _metrics(tmp_path / "a")] == [""]

    r = CliRunner().invoke(app, args + ["--val-fraction", "0.5", "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["val_skipped"] is None and summary["val_loss"] > 0 and "no validation" not in r.stderr


# --------------------------------------------------------------------------- evaluation
def test_eval_runs_a_rollout_end_to_end(trained_run, tmp_path):
    out = tmp_path / "ev"
    r = CliRunner().invoke(
        app,
        [
            "eval",
            "metaworld",
            "--checkpoint",
            str(trained_run),
            "--task",
            "reach-v3",
            "--count",
            "1",
            "--max-steps",
            "10",
            "--execute",
            "4",
            "--videos",
            "1",
            "--out",
            str(out),
            "--threads",
            "1",
            "--base-shift",
            "0.1,0,0",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    res = json.loads((out / "results.json").read_text())
    assert json.loads(r.stdout) == {**res, "results": str(out / "results.json")}
    assert res["episodes"] == 1 and res["per_episode"][0]["steps"] <= 10
    import imageio.v2 as imageio

    frames = imageio.mimread(res["per_episode"][0]["video"])
    assert len(frames) == res["per_episode"][0]["steps"] and frames[0].shape[1] == 3 * frames[0].shape[0]


def test_policy_is_equivariant_with_ours_and_not_with_be(trained_run, metaworld_store, tmp_path):
    """Same observation, changed base and EE definitions: 'ours' executes identical poses; 'be' does not."""
    from e2data.learning.policy import PolicyConfig
    from e2data.learning.rollout import Embodiment, PolicyRunner
    from e2data.learning.train import TrainConfig, train
    from e2data.sim.metaworld import MetaworldSim

    be_run = tmp_path / "be"
    train(
        DataConfig(
            stores=[str(metaworld_store)], cameras=CAMS, image_size=32, horizon=8, action_space="be", val_fraction=0
        ),
        PolicyConfig(hidden=32),
        TrainConfig(out=str(be_run), steps=2, batch_size=4, threads=1),
    )
    g = Embodiment(base_shift=(0.3, -0.2, 0.1), base_rotate=(0, 0, 40), ee_rotate=(0, 0, 90))
    with MetaworldSim("reach-v3", cameras=CAMS, size=64, seed=0) as sim:
        obs = sim.observe(sim.reset(0))
    for run, same in [(trained_run, True), (be_run, False)]:
        pr = PolicyRunner(run)
        a, ga, _ = pr.act(obs, "reach the goal position", Embodiment(), torch.Generator().manual_seed(0))
        b, gb, _ = pr.act(obs, "reach the goal position", g, torch.Generator().manual_seed(0))
        err = np.abs(a[:, :3, 3] - b[:, :3, 3]).max()
        assert (err < 1e-5) == same, (run, err)
        if same:
            assert geometry.rotation_angle(a[:, :3, :3], b[:, :3, :3]).max() < 1e-4 and np.allclose(ga, gb)


class _Replay:
    """Plays back the stored targets of one episode as if a policy had predicted them (through the same
    decoding, embodiment mapping and action conversion as a trained policy). Asked every ``execute`` steps."""

    def __init__(self, ds, execute: int):
        from e2data.learning.rollout import decode_chunk, policy_view

        self.ds, self.entry, self.execute, self.step = ds, ds.index[0], execute, 0
        self.ep = ds.episode_view(self.entry.store, self.entry.episode)
        self._view, self._decode = policy_view, decode_chunk

    def act(self, obs, language, embodiment, generator):
        y, _ = self.ds.target(self.ep, min(self.step, len(self.ep) - 2), self.entry.cameras[0])
        self.step += self.execute
        v = self._view(obs, self.entry.cameras, embodiment, self.ds.config.image_size, self.ds.config.max_cameras)
        fut, grip = self._decode(y, v, self.ds.config.action_space, embodiment)
        return fut, grip, y


def test_replayed_targets_succeed_in_closed_loop_and_only_ours_survives_a_new_base(metaworld_store):
    """The expert's stored camera-frame targets, decoded with D_r and executed as Meta-world actions, solve
    the episode, identically when the base and EE frames are redefined; base-frame targets ('be') do not."""
    from e2data.learning.rollout import Embodiment, run_episode
    from e2data.sim.metaworld import MetaworldSim

    g = Embodiment(base_shift=(0.3, -0.2, 0.1), base_rotate=(0, 0, 40), ee_rotate=(0, 0, 90))
    res = {}
    with MetaworldSim("reach-v3", cameras=["corner"], size=64, seed=0) as sim:
        for space, emb in [("ours", Embodiment()), ("ours", g), ("be", Embodiment()), ("be", g)]:
            ds = StoreDataset(_cfg(metaworld_store, cameras=["corner"], action_space=space, horizon=16), "all")
            r, _ = run_episode(sim, _Replay(ds, execute=8), 0, "", max_steps=70, execute=8, embodiment=emb)
            res[(space, emb.identity)] = (r.success, r.first_success_step, sim.ee_pose())
    assert res[("ours", True)][0] and res[("ours", True)][:2] == res[("ours", False)][:2]
    np.testing.assert_allclose(res[("ours", True)][2], res[("ours", False)][2], atol=1e-6)
    assert res[("be", True)][0] and not res[("be", False)][0]


class _Payload:
    """Unpickling this opens ``path`` for writing, creating it (what a hostile checkpoint could do instead)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_crafted_checkpoint_is_refused_before_its_payload_runs(metaworld_store, tmp_path):
    """eval --checkpoint, train --encoder-checkpoint and train --resume read checkpoints with
    torch.load(weights_only=True): a pickle payload never runs and the user gets one line."""
    from e2data.errors import E2DataError
    from e2data.learning.checkpoint import CHECKPOINT, FORMAT
    from e2data.learning.rollout import PolicyRunner

    probe = tmp_path / "probe-ran"  # the payload is live: an unsafe load runs it
    torch.save({"x": _Payload(probe)}, tmp_path / "probe.pt")
    torch.load(tmp_path / "probe.pt", weights_only=False)
    assert probe.exists()

    marker = tmp_path / "payload-ran"
    evil = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "model": {}, "x": _Payload(marker)}, evil)
    run = tmp_path / "run"
    run.mkdir()
    torch.save({"format": FORMAT, "step": 1, "x": _Payload(marker)}, run / CHECKPOINT)
    store = ["--store", str(metaworld_store), "--cameras", ",".join(CAMS), "--val-fraction", "0"]
    attempts = [
        ["eval", "metaworld", "--checkpoint", str(evil), "--task", "reach-v3", "--count", "1"],
        ["train", *store, "--out", str(tmp_path / "ft"), "--encoder-checkpoint", str(evil), "--steps", "1"] + TINY,
        ["train", *store, "--out", str(run), "--resume", "--steps", "5"],
    ]
    for args in attempts:
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 1, (args, r.output)
        assert "refused" in r.output and "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1, (
            r.output
        )
        assert not marker.exists(), args
    with pytest.raises(E2DataError, match="refused"):
        PolicyRunner(evil)
    assert not marker.exists() and not (tmp_path / "ft" / CHECKPOINT).exists()


def test_encoder_checkpoint_initialises_and_freezes_the_image_encoder(trained_run, metaworld_store, tmp_path):
    from e2data.learning.checkpoint import load_checkpoint

    run = tmp_path / "ft"
    r = CliRunner().invoke(
        app,
        [
            "train",
            "--store",
            str(metaworld_store),
            "--out",
            str(run),
            "--steps",
            "2",
            "--cameras",
            ",".join(CAMS),
            "--val-fraction",
            "0",
            "--encoder-checkpoint",
            str(trained_run / "last.pt"),
            "--freeze-encoder",
        ]
        + TINY,
    )
    assert r.exit_code == 0, r.output
    a, b = load_checkpoint(trained_run)["model"], load_checkpoint(run)["model"]
    enc = [k for k in a if k.startswith("encoder.")]
    assert enc and all(torch.equal(a[k], b[k]) for k in enc)
    assert not all(torch.equal(a[k], b[k]) for k in a if k.startswith("head."))
    bad = CliRunner().invoke(
        app,
        [
            "train",
            "--store",
            str(metaworld_store),
            "--out",
            str(tmp_path / "x"),
            "--encoder-checkpoint",
            str(tmp_path / "nope.pt"),
        ]
        + TINY,
    )
    assert bad.exit_code == 1 and "--encoder-checkpoint" in bad.output and "Traceback" not in bad.output


@pytest.mark.parametrize("upright", [True, False])
def test_eval_renders_the_views_the_policy_was_trained_on(upright, tmp_path):
    """A policy trained on a --no-upright Meta-world store is evaluated on raw (upside-down) corner views, one
    trained on the default store on upright ones: the evaluation's first frame of episode 0 (seed 0, the
    training variations) matches the stored frame and not its 180-degree rotation."""
    import imageio.v2 as imageio
    from conftest import make_metaworld_store

    from e2data.learning.checkpoint import load_checkpoint

    store, run, out = tmp_path / "s.zarr", tmp_path / "run", tmp_path / "ev"
    assert (
        make_metaworld_store(store, episodes=1, cameras=("corner", "gripperPOV"), max_steps=8, upright=upright).written
        == 1
    )
    r = CliRunner().invoke(
        app,
        [
            "train",
            "--store",
            str(store),
            "--out",
            str(run),
            "--steps",
            "2",
            "--cameras",
            "corner,gripperPOV",
            "--val-fraction",
            "0",
        ]
        + TINY,
    )
    assert r.exit_code == 0, r.output
    assert load_checkpoint(run)["turned_cameras"] == (["corner"] if upright else [])
    r = CliRunner().invoke(
        app,
        [
            "eval",
            "metaworld",
            "--checkpoint",
            str(run),
            "--task",
            "reach-v3",
            "--seed",
            "0",
            "--count",
            "1",
            "--max-steps",
            "1",
            "--videos",
            "1",
            "--out",
            str(out),
            "--threads",
            "1",
        ],
    )
    assert r.exit_code == 0, r.output
    video = imageio.mimread(json.loads((out / "results.json").read_text())["per_episode"][0]["video"])[0]
    stored = open_store(store).episode(0).cameras["corner"].frame(0).astype(np.float64)
    n = stored.shape[0]
    scale = video.shape[0] // n
    tile = video[: n * scale, : n * scale].reshape(n, scale, n, scale, 3).mean(axis=(1, 3))
    same, turned = np.abs(tile - stored).mean(), np.abs(tile - stored[::-1, ::-1]).mean()
    assert same < 0.5 * turned, (same, turned)


def test_training_refuses_a_camera_turned_in_some_stores_and_raw_in_others(tmp_path):
    """A mixture of a default (upright) and a --no-upright Meta-world store shows one camera two ways: one line
    naming the camera, before any training step."""
    from conftest import make_metaworld_store

    for name, upright in (("up", True), ("raw", False)):
        assert (
            make_metaworld_store(
                tmp_path / f"{name}.zarr", episodes=1, cameras=("corner",), max_steps=4, upright=upright
            ).written
            == 1
        )
    r = CliRunner().invoke(
        app,
        [
            "train",
            "--store",
            str(tmp_path / "up.zarr"),
            "--store",
            str(tmp_path / "raw.zarr"),
            "--out",
            str(tmp_path / "run"),
            "--steps",
            "2",
            "--val-fraction",
            "0",
        ]
        + TINY,
    )
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "camera corner" in r.output and "--no-upright" in r.output and "curate --upright" in r.output
    assert not (tmp_path / "run" / "last.pt").exists()
