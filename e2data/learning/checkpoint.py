"""Policy checkpoints: save atomically, load without running anything from the file.

A checkpoint (``last.pt`` of a run directory) is a dict of tensors (model, optimiser state) and plain data
(strings, numbers, booleans, None, lists and dicts of them: the data/policy/training configuration, the
target normalisation as lists). It is read with ``torch.load(weights_only=True)``, whose unpickler
accepts only those types: a file that holds any other object (a pickle payload that would create files or
run a program) is refused with one line before any of it runs. ``save`` checks that the non-tensor part is
JSON-able, so every checkpoint e2data writes stays loadable that way.

``init_from`` reads the checkpoint a ``train --init`` run starts from and refuses one whose network or inputs
differ from the new run's (``train`` documents what it takes from it); ``mask_record`` is what a checkpoint
records of its images' robot fill and ``mask_of`` reads it back.

A masked checkpoint written before the fill's scale was recorded (its ``robot_mask`` without ``scale``) was
trained with the fill at the stored size: ``load_checkpoint`` gives it ``mask_scale`` 'stored' (in ``data``
and in ``robot_mask``), so evaluating or resuming it keeps the rule it was trained with
(``observation.MASK_SCALES``).
"""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import torch

from ..errors import E2DataError
from .dataset import DataConfig
from .observation import ROBOT_MASK_MODES
from .policy import Policy, PolicyConfig

CHECKPOINT = "last.pt"
FORMAT = "e2data-policy/1"
STATE_KEYS = ("model", "optimizer", "lr_scheduler")  # torch state dicts; everything else is plain data


def read_torch_file(path: str | os.PathLike, what: str):
    """``torch.load(path, weights_only=True)`` on the CPU; bad or unsafe files -> E2DataError (one line)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise E2DataError(
            f"{what} {path}: holds objects other than tensors and plain data; refused without "
            "loading them (unpickling them could run code)"
        ) from None
    except Exception as exc:  # torch raises RuntimeError, EOFError, ValueError... on files that are not its own
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise E2DataError(f"{what} {path}: not a readable torch file ({first})") from None


def save_checkpoint(path: Path, checkpoint: dict) -> None:
    """Write ``checkpoint`` atomically (a temporary file, then rename)."""
    plain = {k: v for k, v in checkpoint.items() if k not in STATE_KEYS}
    json.dumps(plain, allow_nan=False)  # plain data only: loadable with weights_only=True, readable as JSON
    tmp = path.with_suffix(".tmp")
    torch.save(checkpoint, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """A run directory (its ``last.pt``) or a checkpoint file -> the checkpoint dict."""
    p = Path(path)
    if p.is_dir():
        p = p / CHECKPOINT
    if not p.is_file():
        raise E2DataError(f"no checkpoint at {p} (train first: e2data train --out {Path(path)})")
    ck = read_torch_file(p, "checkpoint")
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise E2DataError(
            f"{p}: not an e2data policy checkpoint (format {ck.get('format') if isinstance(ck, dict) else None!r})"
        )
    record = ck.get("robot_mask")
    if record and record.get("mode", "none") != "none" and "scale" not in record:  # the rule before it was recorded
        ck["robot_mask"] = {**record, "scale": "stored"}
        ck["data"] = {**ck["data"], "mask_scale": "stored"}
    return ck


def mask_record(data: DataConfig) -> dict:
    """What a checkpoint records of its images' robot fill (``robot_mask``): {"mode": none|arm|robot, "labels":
    the filled robot_mask labels, "fill": RGB or None, "scale": where the fill is applied (``observation.mask_fit``)
    or None}; the loader's settings themselves are in its ``data``."""
    masked = data.mask_robot != "none"
    return {
        "mode": data.mask_robot,
        "labels": list(ROBOT_MASK_MODES[data.mask_robot]),
        "fill": list(data.mask_fill) if masked else None,
        "scale": data.mask_scale if masked else None,
    }


def mask_of(ck: dict) -> dict:
    """The robot fill a checkpoint's images were trained with (``mask_record``); checkpoints written before
    masks existed: mode 'none'."""
    return ck.get("robot_mask") or {"mode": "none", "labels": [], "fill": None, "scale": None}


def policy_from_checkpoint(ck: dict, device: str | torch.device = "cpu") -> Policy:
    norm = ck["normalisation"]
    policy = Policy(PolicyConfig.from_dict(ck["policy"]), np.asarray(norm["mean"]), np.asarray(norm["std"]))
    policy.load_state_dict(ck["model"])
    return policy.to(device).eval()


def load_encoder_weights(policy: Policy, path: str) -> int:
    """Initialise the image encoder from a local file: a policy checkpoint of ``e2data train`` or a plain
    state dict of ``ImageEncoder`` (keys with or without the ``encoder.`` prefix). Returns tensors loaded."""
    obj = read_torch_file(path, "--encoder-checkpoint")
    state = obj.get("model", obj) if isinstance(obj, dict) else None
    if not isinstance(state, dict):
        raise E2DataError(f"--encoder-checkpoint {path}: expected a state dict or an e2data checkpoint")
    encoder = {
        k.removeprefix("encoder."): v for k, v in state.items() if k.startswith("encoder.") or k.startswith("net.")
    }
    try:
        policy.encoder.load_state_dict(encoder, strict=True)
    except RuntimeError as exc:
        raise E2DataError(
            f"--encoder-checkpoint {path}: does not match the image encoder ({str(exc).splitlines()[0]})"
        ) from None
    return len(encoder)


# the data settings that shape the network or the meaning of its inputs and outputs: an --init run keeps them
_INIT_FIELDS = (
    ("image_size", "--image-size", "the images' size"),
    ("max_cameras", "--cameras/--max-cameras", "cameras per sample"),
    ("horizon", "--horizon", "the chunk's length"),
    ("action_space", "--action-space", "what the outputs mean"),
    ("mask_robot", "--mask-robot", "what the images show"),
    ("mask_fill", "DataConfig.mask_fill", "the colour of the masked pixels"),
)


def init_from(path: str, data: DataConfig) -> dict:
    """The checkpoint of ``train --init PATH`` (a run directory or a checkpoint file, loaded weights-only)
    after checking that a run on ``data`` can start from it: one line naming the first setting that differs
    from the checkpoint's (``_INIT_FIELDS``: image size, cameras per sample, horizon, action space, robot
    mask mode), else the checkpoint."""
    ck = load_checkpoint(path)
    before = DataConfig(**ck["data"])
    for name, flag, what in _INIT_FIELDS:
        mine, theirs = getattr(data, name), getattr(before, name)
        if mine != theirs:
            raise E2DataError(
                f"--init {path}: {flag} gives {name} {mine!r}, the run was trained with {theirs!r} ({what}); "
                f"its network needs {theirs!r}"
            )
    return ck


def init_record(path: str | None, init: dict | None) -> dict | None:
    """What the checkpoint records of the run it started from (``--init``): its path and step."""
    return None if init is None else {"from": str(path), "step": int(init["step"])}
