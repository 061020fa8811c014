"""An end-effector detector for fixed cameras: a small heatmap network trained on calibrated stores.

Input: one RGB frame resized to ``size`` x ``size`` (any aspect: each axis is scaled on its own, and pixel
coordinates map back exactly, ``to_stored``). Output: a heatmap at ``size / 2`` plus one "not visible" logit,
one softmax over both. The detection is the heatmap's peak refined to sub-pixel by the soft-argmax of the
(2r+1)^2 cells around it (``REFINE_RADIUS``); its confidence is the probability mass in that window (0..1:
low where the gripper is out of view, occluded or ambiguous). Detections are in the stored image's pixels
(e2data's pixel-centre convention, ``geometry.K_scale``'s mapping).

Labels (``labels.py``): the stored end-effector point projected through the stored K and ``T_base_cam``;
frames where it is not visible are trained towards the "not visible" logit. Loss: cross-entropy against a
Gaussian of ``SIGMA`` heatmap cells around the label (or the "not visible" class) plus an L1 term on the
soft-argmax. Augmentation (``augment.py``): a random affine (scale, shift, rotation; the label moved with it,
and dropped to "not visible" where it leaves the image), colour, blur and noise.

The network (a few strided convolutions, two upsampling stages with skips) trains on the CPU at 64-128 px in
minutes. A checkpoint holds the weights and a JSON config only and is read with
``torch.load(weights_only=True)`` (``load``): a file holding any other object is refused before it runs.
torch is imported inside functions.
"""

from __future__ import annotations

import json
import os
import pickle
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import E2DataError

FORMAT = "e2data-ee-detector/1"
REFINE_RADIUS = 2  # heatmap cells
SIGMA = 1.0  # heatmap cells


@dataclass
class DetectorConfig:
    """What the network is and what it was trained on (the checkpoint's JSON part)."""

    size: int = 96
    width: int = 16  # channels of the first stage; later stages have 2x and 4x
    cameras: list[str] = field(default_factory=list)
    stores: list[str] = field(default_factory=list)
    steps: int = 0
    seed: int = 0
    validation: dict = field(default_factory=dict)  # held-out pixel error of the trained network
    flip: bool = False  # trained with left-right mirrored samples: detect also on the mirror image and average
    coord_weight: float | None = None  # the training's weight of the coordinate loss (None: older checkpoints)

    @classmethod
    def from_dict(cls, d: dict) -> DetectorConfig:
        known = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        return cls(**known)


def build(cfg: DetectorConfig):
    """The torch module of ``cfg`` (input (B,3,S,S) in [0, 1]; output (B, (S/2)^2 + 1) logits, the last one
    "not visible")."""
    import torch
    from torch import nn

    if cfg.size % 16:
        raise E2DataError(f"--size {cfg.size}: expected a multiple of 16")
    w = cfg.width
    c1, c2, c3, c4 = w, 2 * w, 4 * w, 4 * w

    def conv(a, b, stride=1, k=3):
        return nn.Sequential(
            nn.Conv2d(a, b, k, stride, k // 2, bias=False), nn.GroupNorm(min(8, b // 2), b), nn.ReLU(inplace=True)
        )

    def merge(a, b):  # skip + upsampled features: a 1x1 mix to b channels, then one 3x3
        return nn.Sequential(conv(a, b, k=1), conv(b, b))

    class HeatmapNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.s1 = conv(3, c1, 2)  # S/2
            self.s2 = nn.Sequential(conv(c1, c2, 2), conv(c2, c2))  # S/4
            self.s3 = nn.Sequential(conv(c2, c3, 2), conv(c3, c3))  # S/8
            self.s4 = nn.Sequential(conv(c3, c4, 2), conv(c4, c4))  # S/16
            self.u3, self.u2, self.u1 = merge(c4 + c3, c3), merge(c3 + c2, c2), merge(c2 + c1, c1)
            self.head = nn.Conv2d(c1, 1, 1)
            self.absent = nn.Linear(c4, 1)

        def forward(self, x):
            up = nn.functional.interpolate
            f1 = self.s1((x - 0.5) / 0.25)
            f2 = self.s2(f1)
            f3 = self.s3(f2)
            f4 = self.s4(f3)
            y = self.u3(torch.cat([up(f4, size=f3.shape[-2:], mode="nearest"), f3], 1))
            y = self.u2(torch.cat([up(y, size=f2.shape[-2:], mode="nearest"), f2], 1))
            y = self.u1(torch.cat([up(y, size=f1.shape[-2:], mode="nearest"), f1], 1))
            return torch.cat([self.head(y).flatten(1), self.absent(f4.mean(dim=(2, 3)))], 1)

    return HeatmapNet()


def decode(logits, size: int):
    """(B, n) logits -> (uv (B,2) in network-input px, confidence (B,)) as torch tensors (see the module
    docstring); a heatmap cell c covers input px [2c, 2c+2), its centre at 2c + 0.5."""
    import torch

    h = size // 2
    prob = torch.softmax(logits, dim=1)
    heat = prob[:, :-1].reshape(-1, h, h)
    peak = heat.flatten(1).argmax(dim=1)
    py, px = peak // h, peak % h
    r = REFINE_RADIUS
    offs = torch.arange(-r, r + 1, device=logits.device)
    ys = (py[:, None] + offs[None]).clamp(0, h - 1)
    xs = (px[:, None] + offs[None]).clamp(0, h - 1)
    win = heat[torch.arange(len(heat))[:, None, None], ys[:, :, None], xs[:, None, :]]  # (B, 2r+1, 2r+1)
    mass = win.sum(dim=(1, 2)).clamp_min(1e-12)
    cy = (win.sum(dim=2) * ys.to(win.dtype)).sum(dim=1) / mass
    cx = (win.sum(dim=1) * xs.to(win.dtype)).sum(dim=1) / mass
    return torch.stack([2 * cx + 0.5, 2 * cy + 0.5], dim=1), mass


def to_input(uv: np.ndarray, width: int, height: int, size: int) -> np.ndarray:
    """Stored-image px -> network-input px (pixel-centre exact, as ``geometry.K_scale``)."""
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([(uv[..., 0] + 0.5) * size / width - 0.5, (uv[..., 1] + 0.5) * size / height - 0.5], -1)


def to_stored(uv: np.ndarray, width: int, height: int, size: int) -> np.ndarray:
    """Network-input px -> stored-image px (the inverse of ``to_input``)."""
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([(uv[..., 0] + 0.5) * width / size - 0.5, (uv[..., 1] + 0.5) * height / size - 0.5], -1)


def resize(frames: np.ndarray, size: int) -> np.ndarray:
    """(T,H,W,3) uint8 -> (T,size,size,3) uint8 (area interpolation when shrinking)."""
    import cv2

    frames = np.asarray(frames)
    if frames.shape[1:3] == (size, size):
        return frames
    interp = cv2.INTER_AREA if frames.shape[1] >= size and frames.shape[2] >= size else cv2.INTER_LINEAR
    return np.stack([cv2.resize(f, (size, size), interpolation=interp) for f in frames])


class Detector:
    """A trained detector: ``detect(frames)`` -> (uv (T,2) stored px, confidence (T,))."""

    def __init__(self, cfg: DetectorConfig, model):
        self.cfg, self.model = cfg, model.eval()

    def detect(self, frames: np.ndarray, batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """``frames`` (T,H,W,3) uint8 RGB of one camera at its stored resolution."""
        import torch

        frames = np.asarray(frames)
        T, H, W = frames.shape[:3]
        S = self.cfg.size
        uv, conf = np.zeros((T, 2)), np.zeros(T)
        with torch.no_grad():
            for a in range(0, T, batch):
                x = torch.from_numpy(resize(frames[a : a + batch], S)).permute(0, 3, 1, 2).float() / 255.0
                u, c = self.predict(x)
                uv[a : a + batch] = to_stored(u.double().numpy(), W, H, S)
                conf[a : a + batch] = c.double().numpy()
        return uv, conf

    def predict(self, x):
        """(B,3,S,S) float in [0, 1] -> (uv (B,2) network-input px, confidence (B,)), torch. With ``cfg.flip``
        the mean of the detection in the image and, mapped back (u -> S-1-u), in its mirror image, where both
        are confident, and the lower of the two confidences: a network trained on mirrored samples errs on
        the two in opposite directions wherever its error comes from the image's handedness."""
        import torch

        S = self.cfg.size
        uv, conf = decode(self.model(x), S)
        if not self.cfg.flip:
            return uv, conf
        uv_m, conf_m = decode(self.model(torch.flip(x, dims=[3])), S)
        uv_m = torch.stack([(S - 1) - uv_m[:, 0], uv_m[:, 1]], 1)
        both = (conf >= 0.5) & (conf_m >= 0.5)
        mean = torch.where(both[:, None], (uv + uv_m) / 2, torch.where((conf >= conf_m)[:, None], uv, uv_m))
        return mean, torch.minimum(conf, conf_m)

    def systematic(self, width: int) -> tuple[float | None, float | None]:
        """The error to assume shared by this detector's detections in an image ``width`` px wide: (its
        held-out median error, network-input px scaled to that width; its held-out track scale error,
        relative, ``detector_train.track_scale``), each None when unmeasured (checkpoints of older versions
        lack the scale)."""
        v = self.cfg.validation or {}
        m, k = v.get("median_input_px"), v.get("track_scale")
        return (None if m is None else float(m) * width / self.cfg.size), (None if k is None else abs(float(k)))

    def track(self, cam, min_confidence: float, batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """Detections in every frame of a stored camera (``reader.CameraView``): (uv (T,2) px, NaN where the
        confidence is below ``min_confidence``; confidence (T,))."""
        T = len(cam)
        uv, conf = np.zeros((T, 2)), np.zeros(T)
        for a in range(0, T, batch):
            frames = np.stack([cam.frame(t) for t in range(a, min(T, a + batch))])
            uv[a : a + len(frames)], conf[a : a + len(frames)] = self.detect(frames, batch)
        uv[conf < min_confidence] = np.nan
        return uv, conf


def save(path: str, cfg: DetectorConfig, model) -> None:
    """Write the weights and the JSON config (plain data only, so ``load`` reads it weights-only), atomically."""
    import torch

    config = asdict(cfg)
    json.dumps(config, allow_nan=False)
    tmp = f"{path}.tmp"
    torch.save({"format": FORMAT, "config": config, "model": model.state_dict()}, tmp)
    os.replace(tmp, path)


def load(path: str) -> Detector:
    """Read a checkpoint written by ``save`` with ``torch.load(weights_only=True)`` (tensors and plain data
    only; anything else is refused with one line, unrun) and rebuild the network."""
    import torch

    if not os.path.isfile(path):
        raise E2DataError(f"--detector {path}: no such file (train one: e2data calibrate detector train)")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise E2DataError(
            f"--detector {path}: holds objects other than tensors and plain data; refused without loading "
            "them (unpickling them could run code)"
        ) from None
    except Exception as exc:  # torch raises RuntimeError, EOFError, ValueError... on files that are not its own
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise E2DataError(f"--detector {path}: not a readable torch file ({first})") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT or not isinstance(ck.get("config"), dict):
        found = ck.get("format") if isinstance(ck, dict) else type(ck).__name__
        raise E2DataError(f"--detector {path}: not an e2data end-effector detector (format {found!r})")
    cfg = DetectorConfig.from_dict(ck["config"])
    model = build(cfg)
    try:
        model.load_state_dict(ck["model"], strict=True)
    except (RuntimeError, TypeError, KeyError) as exc:
        raise E2DataError(f"--detector {path}: weights do not match its config ({str(exc).splitlines()[0]})") from None
    return Detector(cfg, model)
