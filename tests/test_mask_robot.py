"""Robot masks in training and evaluation (``train --mask-robot``), and ``train --init``.

Stores with masks are written here by the real store writer: synthetic episodes whose masks are known
rectangles that move with the step (PNG frames, lossless, so pixels compare exactly; JPEG where the decode
path matters), and a few steps of real Meta-world recorded with ``MetaworldSim(robot_mask=True)``. Training
runs real torch steps through the CLI; evaluation runs real MuJoCo on EGL.

The properties that tie the fill to the frame: at the stored size the filled pixels are exactly the mask's
(a mask flipped, transposed or taken from another step fails, the masks being asymmetric and moving); below
half of it the frame is filled at its decoded scale 1/r (``observation.mask_fit``) with the mask max-pooled
over r x r blocks (``reduce_pixels``: a property on random masks, exact both ways), and the sample is that
filled frame fitted (a fill at the stored size, or after the resize, is another image); with ``arm`` a gripper
pixel is filled exactly when its block also holds arm. A live Meta-world observation filled by the evaluator
equals the training sample of the same frame and mask, stored (exactly as PNG, within JPEG precision as JPEG),
and a checkpoint that records no fill scale keeps the fill at the stored size it was trained with.
"""

from __future__ import annotations

import json
import warnings

import cv2
import numpy as np
import pytest
import torch
from synthetic import synthetic_episode
from typer.testing import CliRunner

from e2data.cli import app
from e2data.episode import ARM, GRIPPER
from e2data.errors import E2DataError
from e2data.learning.checkpoint import load_checkpoint
from e2data.learning.dataset import DataConfig, StoreDataset
from e2data.learning.observation import (
    ROBOT_MASK_FILL,
    fill_robot,
    fit_pixels,
    image_fit,
    mask_fit,
    reduce_frame,
    reduce_pixels,
    robot_pixels,
)
from e2data.store.writer import RunInfo, StoreWriter

runner = CliRunner()
SIZE = 40  # stored frames, px
CAMS = ("front", "wrist")
FILL = np.array(ROBOT_MASK_FILL, np.uint8)
TINY = ["--hidden", "16", "--batch-size", "4", "--warmup", "1", "--threads", "1", "--val-fraction", "0"]


def known_mask(T: int, camera: int) -> np.ndarray:
    """(T,SIZE,SIZE) labels: an arm rectangle and a gripper rectangle beside it, off-centre, moving one pixel
    per step (and per camera), so no flip, transpose or other step maps them onto themselves."""
    m = np.zeros((T, SIZE, SIZE), np.uint8)
    for t in range(T):
        r, c = 3 + t + camera, 5 + 2 * t
        m[t, r : r + 9, c : c + 15] = ARM
        m[t, r + 9 : r + 14, c + 2 : c + 8] = GRIPPER
    return m


def masked_store(path, n=3, encoding="png", masked=CAMS, T=8):
    """``n`` synthetic episodes at SIZE px; the cameras in ``masked`` have ``known_mask``."""
    w = StoreWriter(str(path), RunInfo(source="synthetic", input="masks"), encoding=encoding)
    for i in range(n):
        ep = synthetic_episode(T=T, seed=i, cams=CAMS, size=(SIZE, SIZE), source_id=f"ep{i}")
        for k, name in enumerate(CAMS):
            if name in masked:
                ep.cameras[name].robot_mask = known_mask(T, k)
        w.write(ep, key=str(i), ordinal=i)
    return path


def _config(store, **kw):
    base = dict(stores=[str(store)], cameras=list(CAMS), image_size=SIZE, horizon=4, val_fraction=0.0)
    return DataConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def png_store(tmp_path_factory):
    return masked_store(tmp_path_factory.mktemp("masks") / "png.zarr")


# --------------------------------------------------------------------------- the fill in the loader
@pytest.mark.parametrize("mode", ["arm", "robot"])
def test_the_fill_hits_exactly_the_masked_pixels_at_the_stored_size(png_store, mode):
    plain = StoreDataset(_config(png_store), "all")
    masked = StoreDataset(_config(png_store, mask_robot=mode), "all")
    filled = {"arm": (ARM,), "robot": (ARM, GRIPPER)}[mode]
    for i in (0, 5, len(plain) - 1):
        a, b = plain[i], masked[i]
        entry, t = plain.locate(i)
        for slot, name in enumerate(CAMS):
            labels = known_mask(8, CAMS.index(name))[t]
            hit = np.isin(labels, filled)
            frame, out = a["images"][slot].transpose(1, 2, 0), b["images"][slot].transpose(1, 2, 0)
            assert (out[hit] == FILL).all()  # every masked pixel is the fill
            assert np.array_equal(out[~hit], frame[~hit])  # every other pixel is the frame's
            assert not (frame[hit] == FILL).all()  # (the frame itself is not grey there)
            if mode == "arm":  # the gripper stays visible
                grip = labels == GRIPPER
                assert grip.any() and np.array_equal(out[grip], frame[grip])
            # the same fill with the mask flipped, transposed or of the next step is another image
            for wrong in (labels[::-1], labels[:, ::-1], labels.T, known_mask(8, CAMS.index(name))[min(t + 1, 7)]):
                assert not np.array_equal(fill_robot(frame.copy(), np.isin(wrong, filled)), out)


@pytest.mark.parametrize("shape", [(24, 40), (40, 24), (64, 64)])
@pytest.mark.parametrize("r", [2, 4, 8])
def test_the_pooled_mask_covers_exactly_the_blocks_of_the_masked_pixels(shape, r):
    """Random sparse masks, non-square frames: a reduced pixel is filled if and only if one of the r x r stored
    pixels under it is (a pooling off by one pixel, transposed or averaged misses a masked pixel or fills an
    empty block)."""
    rng = np.random.default_rng(r * shape[0] + shape[1])
    pixels = rng.random((3, *shape)) < 0.03
    pooled = reduce_pixels(pixels, r)
    assert pooled.shape == (3, shape[0] // r, shape[1] // r)
    t, y, x = np.nonzero(pixels)
    assert pooled[t, y // r, x // r].all()  # every masked stored pixel lies under a filled reduced pixel
    for k, i, j in zip(*np.nonzero(pooled)):  # and every filled one covers a masked stored pixel
        assert pixels[k, i * r : (i + 1) * r, j * r : (j + 1) * r].any()
    assert pooled.sum() < pooled.size  # (not everything filled)


def _stored(view, name, t):
    return cv2.imdecode(np.frombuffer(view.cameras[name].encoded(t), np.uint8), cv2.IMREAD_COLOR_RGB)


@pytest.mark.parametrize("encoding", ["png", "jpeg"])
def test_the_fill_is_applied_at_the_decoded_scale(tmp_path, encoding):
    """At half the stored size the sample is the frame decoded at 1/2 (JPEG: the DCT decode; PNG: the 2x2
    area mean) filled with the pooled mask, then fitted; the fill at the stored size (``mask_scale='stored'``,
    and ``reduced_decode`` off) gives the area resize of the frame filled at full size; both are other images
    than a fill after the resize."""
    store = masked_store(tmp_path / "s.zarr", n=1, encoding=encoding)
    size = SIZE // 2
    ds = StoreDataset(_config(store, image_size=size, mask_robot="robot"), "all")
    stored_rule = StoreDataset(_config(store, image_size=size, mask_robot="robot", mask_scale="stored"), "all")
    full = StoreDataset(_config(store, image_size=size, mask_robot="robot", reduced_decode=False), "all")
    view = ds.stores[0].episode(0)
    fit = image_fit(SIZE, SIZE, size)
    assert mask_fit(SIZE, SIZE, size).reduce == 2 and mask_fit(SIZE, SIZE, size, scale="stored").reduce == 1
    for t in (0, 3):
        sample, old, whole = ds[t], stored_rule[t], full[t]
        for slot, name in enumerate(CAMS):
            stored = _stored(view, name, t)
            pixels = robot_pixels(view.cameras[name].robot_mask[t], "robot")
            if encoding == "jpeg":
                half = cv2.imdecode(np.frombuffer(view.cameras[name].encoded(t), np.uint8), cv2.IMREAD_REDUCED_COLOR_2)
                half = half[..., ::-1].copy()
            else:
                half = reduce_frame(stored, 2)
            expected = fit_pixels(fill_robot(half, reduce_pixels(pixels, 2)), fit)
            got = sample["images"][slot].transpose(1, 2, 0)
            assert np.array_equal(got, expected)
            at_stored = fit_pixels(fill_robot(stored.copy(), pixels), fit)
            assert np.array_equal(old["images"][slot].transpose(1, 2, 0), at_stored)
            assert np.array_equal(whole["images"][slot].transpose(1, 2, 0), at_stored)
            assert not np.array_equal(got, at_stored)
            small = cv2.resize(pixels.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST) > 0
            after = fill_robot(fit_pixels(stored, fit).copy(), small)
            assert not np.array_equal(got, after) and not np.array_equal(at_stored, after)


@pytest.mark.parametrize("encoding", ["jpeg", "h264"])
def test_at_half_size_the_masked_sample_is_the_unmasked_one_filled(tmp_path, encoding):
    """Into exactly half the stored size the unmasked loader decodes at 1/2 too (JPEG: the DCT decode; video:
    scaled in its colour conversion), so the masked sample is the unmasked one with the pooled pixels filled,
    pixel for pixel: the masks cost no other change to the image."""
    store = masked_store(tmp_path / "v.zarr", n=1, encoding=encoding)
    size = SIZE // 2
    plain = StoreDataset(_config(store, image_size=size), "all")
    masked = StoreDataset(_config(store, image_size=size, mask_robot="robot"), "all")
    view = plain.stores[0].episode(0)
    for t in (1, 4):
        a, b = plain[t]["images"].transpose(0, 2, 3, 1), masked[t]["images"].transpose(0, 2, 3, 1)
        for slot, name in enumerate(CAMS):
            pooled = reduce_pixels(robot_pixels(view.cameras[name].robot_mask[t], "robot"), 2)
            assert (b[slot][pooled] == FILL).all() and np.array_equal(b[slot][~pooled], a[slot][~pooled])
            assert not (a[slot][pooled] == FILL).all()


def test_arm_fills_a_gripper_pixel_only_where_its_block_holds_arm(png_store):
    """``--mask-robot arm`` at half size: a reduced pixel over gripper and arm is filled, one over gripper
    (and scene) only is the frame's (the 2x2 mean), whichever way the moving rectangles fall on the blocks."""
    size = SIZE // 2
    ds = StoreDataset(_config(png_store, image_size=size, mask_robot="arm"), "all")
    view = ds.stores[0].episode(0)
    shared_seen = only_seen = 0
    for t in range(6):
        sample = ds[t]
        for slot, name in enumerate(CAMS):
            labels = view.cameras[name].robot_mask[t]
            arm, grip = reduce_pixels(labels == ARM, 2), reduce_pixels(labels == GRIPPER, 2)
            out, frame = sample["images"][slot].transpose(1, 2, 0), reduce_frame(_stored(view, name, t), 2)
            assert (out[arm] == FILL).all() and np.array_equal(out[~arm], frame[~arm])
            shared_seen += int((grip & arm).sum())
            only_seen += int((grip & ~arm).sum())
    assert shared_seen and only_seen  # both cases met (the rectangles' rows fall on and across block edges)


def test_masks_off_reads_no_mask_and_keeps_the_reduced_decode(tmp_path):
    store = masked_store(tmp_path / "j.zarr", n=1, encoding="jpeg")
    plain = StoreDataset(_config(store, image_size=SIZE // 2), "all")
    plain[2]
    loaded = plain._loaded(0, 0)
    assert loaded._bits == {}  # no mask read
    assert [f.reduce for f in loaded.cameras(CAMS)[1]] == [2, 2]  # JPEG decoded at half scale, as without masks
    masked = StoreDataset(_config(store, image_size=SIZE // 2, mask_robot="arm"), "all")
    masked[2]
    loaded = masked._loaded(0, 0)
    assert [f.reduce for f in loaded.cameras(CAMS)[1]] == [2, 2]  # masked: the same reduced decode
    assert set(loaded._bits) == set(CAMS)  # the pooled masks, cached per camera: T x 20 rows x 3 bytes
    assert all(bits.shape == (8, SIZE // 2, 3) for bits in loaded._bits.values())


def test_a_camera_without_masks_is_refused_unless_left_out(tmp_path):
    store = masked_store(tmp_path / "half.zarr", n=2, masked=("front",))
    with pytest.raises(E2DataError) as e:
        StoreDataset(_config(store, mask_robot="arm"), "all")
    msg = str(e.value)
    assert "\n" not in msg and "episode 0" in msg and "'wrist'" in msg and "--mask-robot arm" in msg
    ds = StoreDataset(_config(store, mask_robot="arm", cameras=["front"]), "all")  # the camera left out
    assert len(ds) > 0
    with pytest.raises(E2DataError, match="--mask-robot 'gripper': expected one of none, arm, robot"):
        _config(store, mask_robot="gripper")


# --------------------------------------------------------------------------- checkpoints and --init
def _train(store, out, *extra, steps=2):
    args = ["train", "--store", str(store), "--out", str(out), "--steps", str(steps), "--cameras", ",".join(CAMS)]
    args += ["--image-size", "32", "--horizon", "4", *TINY, *extra]
    return runner.invoke(app, args)


@pytest.fixture(scope="module")
def masked_run(png_store, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "masked"
    r = _train(png_store, run, "--mask-robot", "arm")
    assert r.exit_code == 0, r.output
    return run


def test_the_checkpoint_records_the_mode_and_the_fill(masked_run):
    ck = load_checkpoint(masked_run)
    assert ck["robot_mask"] == {"mode": "arm", "labels": [ARM], "fill": list(ROBOT_MASK_FILL), "scale": "decoded"}
    assert ck["data"]["mask_scale"] == "decoded"
    assert ck["data"]["mask_robot"] == "arm" and tuple(ck["data"]["mask_fill"]) == ROBOT_MASK_FILL
    assert json.loads((masked_run / "config.json").read_text())["robot_mask"]["mode"] == "arm"


def test_init_loads_the_weights_and_normalisation_with_a_fresh_optimiser(masked_run, tmp_path):
    other = masked_store(tmp_path / "other.zarr", n=2)
    out = tmp_path / "tuned"
    r = _train(other, out, "--mask-robot", "arm", "--init", str(masked_run), "--lr", "0", steps=1)
    assert r.exit_code == 0, r.output
    pre, tuned = load_checkpoint(masked_run), load_checkpoint(out)
    assert pre["model"].keys() == tuned["model"].keys()
    for k, v in pre["model"].items():  # lr 0 for one step: the weights are the loaded ones, unchanged
        assert torch.equal(v, tuned["model"][k]), k
    assert tuned["normalisation"]["mean"] == pre["normalisation"]["mean"]
    assert tuned["normalisation"]["std"] == pre["normalisation"]["std"]
    assert "--init run" in tuned["normalisation"]["source"]
    assert tuned["step"] == 1 and tuned["init"] == {"from": str(masked_run), "step": pre["step"]}
    steps = {int(s["step"]) for s in tuned["optimizer"]["state"].values()}
    assert steps == {1}  # a fresh optimiser: one step taken, not the pretrained run's
    assert tuned["policy"] == pre["policy"] and tuned["data"]["stores"] == [str(other)]
    # the same run without --init starts from other weights
    fresh = tmp_path / "fresh"
    assert _train(other, fresh, "--mask-robot", "arm", "--lr", "0", steps=1).exit_code == 0
    assert not torch.equal(
        load_checkpoint(fresh)["model"]["encoder.net.0.weight"], pre["model"]["encoder.net.0.weight"]
    )


@pytest.mark.parametrize(
    "change, says",
    [
        (["--image-size", "48"], "--image-size gives image_size 48, the run was trained with 32"),
        (["--horizon", "2"], "--horizon gives horizon 2, the run was trained with 4"),
        (["--action-space", "be"], "--action-space gives action_space 'be'"),
        (["--mask-robot", "none"], "--mask-robot gives mask_robot 'none', the run was trained with 'arm'"),
    ],
)
def test_init_refuses_another_network_in_one_line(masked_run, png_store, tmp_path, change, says):
    extra = ["--mask-robot", "arm", *change] if "--mask-robot" not in change else change
    r = _train(png_store, tmp_path / "x", "--init", str(masked_run), *extra)
    assert r.exit_code == 1 and says in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "x" / "last.pt").exists()


def test_a_masked_run_refuses_a_store_without_masks(masked_run, tmp_path):
    bare = masked_store(tmp_path / "bare.zarr", n=2, masked=())
    r = _train(bare, tmp_path / "x", "--mask-robot", "arm", "--init", str(masked_run))
    assert r.exit_code == 1 and "has no robot_mask for camera 'front'" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
    r = _train(bare, tmp_path / "y", "--init", str(masked_run))  # --mask-robot none: the mode differs
    assert r.exit_code == 1 and "trained with 'arm'" in r.output, r.output
    r = _train(bare, tmp_path / "z", "--init", str(masked_run), "--resume")
    assert r.exit_code == 1 and "--resume and --init" in r.output, r.output


# --------------------------------------------------------------------------- live masks in evaluation
MW_CAMS = ("corner", "gripperPOV")
MW_SIZE = 32


def _record_metaworld(path, episodes=2, steps=6, jpeg=None):
    """Meta-world reach-v3 recorded with live masks, written as PNG (the frames and masks exactly as rendered)
    and, to ``jpeg``, as JPEG; returns the store and the observations of episode 0."""
    pytest.importorskip("metaworld")
    from e2data.episode import Camera, Episode
    from e2data.sim.metaworld import MetaworldSim

    writers = [
        StoreWriter(str(p), RunInfo(source="metaworld", input="masks"), encoding=e)
        for p, e in ((path, "png"), (jpeg, "jpeg"))
        if p is not None
    ]
    seen = []
    with MetaworldSim("reach-v3", cameras=MW_CAMS, size=MW_SIZE, robot_mask=True) as sim:
        for idx in range(episodes):
            obs_vec, policy, obs = sim.reset(idx), sim.expert(), []
            for _ in range(steps):
                obs.append(sim.observe(obs_vec))
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    obs_vec, _ = sim.step(np.clip(policy.get_action(obs_vec), -1, 1))
            cams = {
                c: Camera(
                    K=sim.K[c],
                    T_base_cam=np.stack([o.T_base_cam[c] for o in obs]),
                    rgb=np.stack([o.rgb[c] for o in obs]),
                    robot_mask=np.stack([o.robot_mask[c] for o in obs]),
                    wrist=c == "gripperPOV",
                    calibration={"pose": "simulator", **({"upright": "turned"} if c in sim.turned else {})},
                )
                for c in MW_CAMS
            }
            ep = Episode(
                source="metaworld",
                source_id=f"reach-v3/{idx}",
                ee_pose=np.stack([o.ee_pose for o in obs]),
                gripper=np.array([o.gripper for o in obs]),
                timestamps=np.arange(steps) * sim.dt,
                cameras=cams,
                language=["reach"],
            )
            for w in writers:
                w.write(ep, key=str(idx), ordinal=idx)
            seen.append(obs)
    return path, seen[0]


@pytest.fixture(scope="module")
def metaworld_masked(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mw-masks")
    store, obs = _record_metaworld(folder / "store.zarr", jpeg=folder / "jpeg.zarr")
    run = folder / "run"
    args = ["train", "--store", str(store), "--out", str(run), "--steps", "2", "--cameras", ",".join(MW_CAMS)]
    r = runner.invoke(app, args + ["--image-size", "16", "--horizon", "4", "--mask-robot", "robot", *TINY])
    assert r.exit_code == 0, r.output
    return store, obs, run


def test_eval_fills_the_live_mask_exactly_as_the_loader_fills_the_stored_one(metaworld_masked):
    from e2data.learning.rollout import Embodiment, PolicyRunner, policy_view

    store, obs, run = metaworld_masked
    policy = PolicyRunner(run)
    assert policy.needs_masks and policy.cameras == list(MW_CAMS)
    ds = StoreDataset(DataConfig(**load_checkpoint(run)["data"]), "all")
    for t in (0, 4):
        entry, step = ds.locate(t)
        assert (entry.episode, step) == (0, t)
        live = policy_view(obs[t], policy.cameras, Embodiment(), 16, 2, mask_mode="robot", fill=ROBOT_MASK_FILL)
        assert np.array_equal(live["images"], ds[t]["images"])  # the same frame, mask, fill and resize
        unmasked = policy_view(obs[t], policy.cameras, Embodiment(), 16, 2)
        assert not np.array_equal(live["images"], unmasked["images"])
        assert any(obs[t].robot_mask[c].any() for c in MW_CAMS)


def test_eval_matches_the_jpeg_trained_sample_within_jpeg_precision(metaworld_masked):
    """The same frames stored as JPEG: the loader decodes them at 1/2 by the DCT scaling, eval area-reduces the
    rendered frame; the filled pixels are the same (both FILL, the same pooled mask) and the others differ by
    the JPEG coding alone: quality 95 (about 1 grey level on average) and the DCT scaling against the block
    mean (bounded at 1.5 on average by test_learning's reduced-decode test), far less than the fill changes."""
    from e2data.learning.rollout import Embodiment, policy_view

    store, obs, run = metaworld_masked
    data = {**load_checkpoint(run)["data"], "stores": [str(store.parent / "jpeg.zarr")]}
    ds = StoreDataset(DataConfig(**data), "all")
    for t in (0, 4):
        live = policy_view(obs[t], list(MW_CAMS), Embodiment(), 16, 2, mask_mode="robot", fill=ROBOT_MASK_FILL)
        sample = ds[t]["images"]
        filled = np.stack([reduce_pixels(robot_pixels(obs[t].robot_mask[c], "robot"), 2) for c in MW_CAMS])
        assert filled.any()
        grey = np.broadcast_to(FILL[:, None, None], (2, 3, 16, 16)).transpose(0, 2, 3, 1)
        assert np.array_equal(sample.transpose(0, 2, 3, 1)[filled], grey[filled])
        assert np.array_equal(live["images"].transpose(0, 2, 3, 1)[filled], grey[filled])
        err = np.abs(live["images"].astype(int) - sample).mean()
        unmasked = policy_view(obs[t], list(MW_CAMS), Embodiment(), 16, 2)
        assert err < 1.0 + 1.5 and np.abs(unmasked["images"].astype(int) - sample).mean() > 3 * err, err


def test_a_checkpoint_without_a_fill_scale_keeps_the_fill_at_the_stored_size(metaworld_masked, tmp_path):
    """A masked checkpoint written before the scale was recorded loads as ``mask_scale='stored'``: its evaluation
    fills the rendered frame at full size, as its loader did, which is another image than today's rule."""
    from e2data.learning.rollout import Embodiment, PolicyRunner, policy_view

    store, obs, run = metaworld_masked
    ck = torch.load(run / "last.pt", weights_only=True)
    del ck["robot_mask"]["scale"], ck["data"]["mask_scale"]
    torch.save(ck, tmp_path / "old.pt")
    old = load_checkpoint(tmp_path / "old.pt")
    assert old["robot_mask"]["scale"] == "stored" and old["data"]["mask_scale"] == "stored"
    policy = PolicyRunner(old)
    assert policy.data.mask_scale == "stored"
    ds = StoreDataset(policy.data, "all")
    view = {"mask_mode": "robot", "fill": ROBOT_MASK_FILL}
    for t in (0, 4):
        live = policy_view(obs[t], policy.cameras, Embodiment(), 16, 2, mask_scale=policy.data.mask_scale, **view)
        assert np.array_equal(live["images"], ds[t]["images"])
        for i, c in enumerate(MW_CAMS):  # the fill at the rendered size, then the area resize
            at_full = fit_pixels(
                fill_robot(obs[t].rgb[c].copy(), robot_pixels(obs[t].robot_mask[c], "robot")),
                image_fit(MW_SIZE, MW_SIZE, 16),
            )
            assert np.array_equal(live["images"][i].transpose(1, 2, 0), at_full)
        assert not np.array_equal(
            live["images"], policy_view(obs[t], policy.cameras, Embodiment(), 16, 2, **view)["images"]
        )


def test_eval_renders_masks_for_a_masked_checkpoint_and_refuses_without(metaworld_masked, tmp_path):
    from e2data.learning.rollout import PolicyRunner, evaluate_metaworld
    from e2data.sim.metaworld import MetaworldSim

    _, _, run = metaworld_masked
    r = runner.invoke(
        app,
        ["eval", "metaworld", "--checkpoint", str(run), "--task", "reach-v3", "--count", "1", "--max-steps", "3"]
        + ["--execute", "2", "--videos", "0", "--out", str(tmp_path / "ev"), "--threads", "1", "--json"],
    )
    assert r.exit_code == 0, r.output  # the simulator rendered masks: act() refuses observations without
    assert json.loads((tmp_path / "ev" / "results.json").read_text())["episodes"] == 1
    policy = PolicyRunner(run)
    with MetaworldSim("reach-v3", cameras=MW_CAMS, size=MW_SIZE) as sim:  # no masks rendered
        obs = sim.observe(sim.reset(0))
        with pytest.raises(E2DataError, match="trained with --mask-robot robot: this evaluation renders no robot mask"):
            policy.act(obs, "reach")
    assert evaluate_metaworld(run, "reach-v3", 1, max_steps=2, execute=2, size=MW_SIZE).episodes[0].steps == 2


def test_eval_robosuite_renders_masks_for_a_masked_checkpoint(metaworld_masked):
    """The robosuite evaluator builds its simulator with live masks for a masked checkpoint (any two cameras
    fill the policy's two slots: the network does not know camera names)."""
    pytest.importorskip("robosuite")
    from e2data.learning.rollout import PolicyRunner
    from e2data.learning.rollout_robosuite import evaluate_robosuite
    from e2data.sim.robosuite_sim import RobosuiteSim

    _, _, run = metaworld_masked
    cams = ["agentview", "robot0_eye_in_hand"]
    result = evaluate_robosuite(run, "Panda", "Lift", 1, max_steps=2, execute=2, size=MW_SIZE, cameras=cams)
    assert result.episodes[0].steps == 2
    with RobosuiteSim("Lift", "Panda", cameras=cams, size=MW_SIZE, robot_mask=True) as sim:
        sim.reset(0)
        obs = sim.observe()
        assert set(obs.robot_mask) == set(cams) and obs.robot_mask["agentview"].any()
        assert obs.robot_mask["agentview"].shape == obs.rgb["agentview"].shape[:2]
        PolicyRunner(run, cameras=cams).act(obs, "lift")  # masks there: accepted
        obs.robot_mask = None
        with pytest.raises(E2DataError, match="renders no robot mask of camera 'agentview'"):
            PolicyRunner(run, cameras=cams).act(obs, "lift")
