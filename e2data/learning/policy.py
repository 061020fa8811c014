"""A small camera-relative diffusion policy (the seed paper's phi_theta, scaled down to train on a CPU).

Inputs (all invariant to moving the base frame; see ``dataset`` for frames and units):
* images of up to N cameras -> a small CNN trained from scratch (optionally initialised from a local
  checkpoint), with the per-pixel normalised camera-plane coordinates ((u - cx)/fx, (v - cy)/fy) as two
  extra input channels and, pooled per token, as an additive positional embedding (this is how the
  intrinsics enter);
* the relative camera poses T_ref_cam (translation + rot6d) as a per-camera embedding;
* the end-effector *position* in the reference camera frame and the gripper openness (the EE rotation is
  left out: a redefinition of the EE frame by a rotation must not change the prediction);
* the instruction as a hashed bag of words and word bigrams (``HashedText``; nothing is downloaded).

A transformer fuses the tokens; the action head is a transformer decoder over the H noisy target steps
that cross-attends to them, with the denoising step as a FiLM-like embedding and, for the 'ours'
action space, the paper's "actions as positional embedding": the noisy future EE position in the
reference camera, projected to normalised image-plane coordinates. Diffusion uses diffusers'
``DDPMScheduler`` (100 steps, squaredcos_cap_v2, epsilon) in training and ``DDIMScheduler`` (20 steps)
at inference. Targets are standardised with per-(step, dimension) mean/std stored in the checkpoint.
"""

from __future__ import annotations

import math
import re
import zlib
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
from torch.nn.functional import adaptive_avg_pool2d

from ..targets import GRIPPER, ROTATION, TARGET_DIM, TRANSLATION


@dataclass
class PolicyConfig:
    image_size: int = 96
    max_cameras: int = 3
    horizon: int = 16
    action_space: str = "ours"
    hidden: int = 128
    channels: tuple[int, ...] = (32, 64, 128, 128)
    context_layers: int = 2
    head_layers: int = 3
    heads: int = 4
    text_buckets: int = 4096
    diffusion_train_steps: int = 100
    diffusion_inference_steps: int = 20
    diffusion_samples: int = 2  # noise draws per observation in training (the encoder runs once)
    loss_weights: tuple[float, float, float] = (3.0, 1.0, 1.0)  # position, rot6d, gripper (paper 30:10:10)
    action_pe: bool = True  # noisy future positions as positional embedding ('ours' only)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"], d["loss_weights"] = list(self.channels), list(self.loss_weights)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PolicyConfig:
        d = dict(d)
        d["channels"], d["loss_weights"] = tuple(d["channels"]), tuple(d["loss_weights"])
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


# --------------------------------------------------------------------------- pieces
def _tokens(text: str) -> list[str]:
    words = re.findall(r"[a-z0-9]+", text.lower())
    return words + [f"{a} {b}" for a, b in zip(words, words[1:])]


class HashedText(nn.Module):
    """Instruction -> (B,d): mean of learned embeddings of its words and bigrams hashed (crc32, stable
    across processes) into ``buckets`` rows. An empty instruction gives a learned 'no text' vector."""

    def __init__(self, buckets: int, dim: int):
        super().__init__()
        self.buckets = buckets
        self.bag = nn.EmbeddingBag(buckets + 1, dim, mode="mean")

    def forward(self, texts: list[str]) -> torch.Tensor:
        ids, offsets = [], []
        for t in texts:
            offsets.append(len(ids))
            toks = _tokens(t)
            ids.extend([zlib.crc32(w.encode()) % self.buckets for w in toks] or [self.buckets])
        dev = self.bag.weight.device
        return self.bag(
            torch.tensor(ids, dtype=torch.long, device=dev), torch.tensor(offsets, dtype=torch.long, device=dev)
        )


class ImageEncoder(nn.Module):
    """(B,5,S,S) [RGB in [-1,1], camera-plane x, y] -> (B,C,S/16,S/16) with stride-2 conv blocks."""

    def __init__(self, channels=(32, 64, 128, 128), in_channels: int = 5):
        super().__init__()
        layers, c_in = [], in_channels
        for i, c in enumerate(channels):
            k = 5 if i == 0 else 3
            layers += [
                nn.Conv2d(c_in, c, k, stride=2, padding=k // 2),
                nn.GroupNorm(min(8, c), c),
                nn.SiLU(),
                nn.Conv2d(c, c, 3, padding=1),
                nn.GroupNorm(min(8, c), c),
                nn.SiLU(),
            ]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.out_channels = c_in
        self.stride = 2 ** len(channels)

    def forward(self, x):
        return self.net(x)


def camera_plane_coords(K: torch.Tensor, size: int) -> torch.Tensor:
    """(B,3,3) intrinsics -> (B,2,S,S) normalised camera-plane coordinates of pixel centres."""
    u = torch.arange(size, device=K.device, dtype=K.dtype)
    x = (u[None, None, :] - K[:, 0, 2, None, None]) / K[:, 0, 0, None, None]
    y = (u[None, :, None] - K[:, 1, 2, None, None]) / K[:, 1, 1, None, None]
    return torch.stack([x.expand(-1, size, size), y.expand(-1, size, size)], dim=1)


def pose_features(T: torch.Tensor) -> torch.Tensor:
    """(...,4,4) -> (...,9) [t, first two rows of R] (the geometry module's rot6d convention)."""
    return torch.cat([T[..., :3, 3], T[..., :2, :3].flatten(-2)], dim=-1)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    a = t.float()[:, None] * freqs[None]
    return torch.cat([a.sin(), a.cos()], dim=-1)


def mlp(i, h, o):
    return nn.Sequential(nn.Linear(i, h), nn.SiLU(), nn.Linear(h, o))


# --------------------------------------------------------------------------- the policy
class Policy(nn.Module):
    def __init__(self, config: PolicyConfig, mean: np.ndarray | None = None, std: np.ndarray | None = None):
        super().__init__()
        c = self.config = config
        d, H = c.hidden, c.horizon
        self.encoder = ImageEncoder(c.channels)
        self.proj = nn.Conv2d(self.encoder.out_channels, d, 1)
        self.pix_pe = mlp(2, d, d)
        self.cam_pe = mlp(9, d, d)
        self.text = HashedText(c.text_buckets, d)
        self.state = mlp(4, d, d)
        self.type_emb = nn.Parameter(torch.zeros(3, d))  # image, text, state tokens
        enc_layer = nn.TransformerEncoderLayer(d, c.heads, 4 * d, dropout=0.0, batch_first=True, norm_first=True)
        self.context = nn.TransformerEncoder(enc_layer, c.context_layers, enable_nested_tensor=False)
        self.act_in = nn.Linear(TARGET_DIM, d)
        self.act_pos = nn.Parameter(torch.randn(H, d) * 0.02)
        self.act_pe = mlp(3, d, d)
        self.time = mlp(d, d, 2 * d)
        dec_layer = nn.TransformerDecoderLayer(d, c.heads, 4 * d, dropout=0.0, batch_first=True, norm_first=True)
        self.head = nn.TransformerDecoder(dec_layer, c.head_layers)
        self.out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, TARGET_DIM))
        self.register_buffer(
            "mean", torch.zeros(H, TARGET_DIM) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
        )
        self.register_buffer(
            "std", torch.ones(H, TARGET_DIM) if std is None else torch.as_tensor(std, dtype=torch.float32)
        )
        from diffusers import DDIMScheduler, DDPMScheduler

        sched = dict(
            num_train_timesteps=c.diffusion_train_steps,
            beta_schedule="squaredcos_cap_v2",
            prediction_type="epsilon",
            clip_sample=False,
        )
        self.train_scheduler = DDPMScheduler(**sched)
        self.infer_scheduler = DDIMScheduler(**sched)
        w = torch.empty(TARGET_DIM)
        w[TRANSLATION], w[ROTATION], w[GRIPPER] = c.loss_weights
        self.register_buffer("loss_w", w / w.mean())

    # ------------------------------------------------------------------ conditioning
    def encode(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """-> context tokens (B,L,d) and their padding mask (B,L) (True = ignore)."""
        imgs = batch["images"]
        B, N, _, S, _ = imgs.shape
        dev = self.mean.device
        x = imgs.to(dev).reshape(B * N, 3, S, S).float() / 127.5 - 1.0
        m = batch["image_mask"].to(dev).reshape(B * N, 1, S, S).float()
        K = batch["K"].to(dev).reshape(B * N, 3, 3).float()
        xy = camera_plane_coords(K, S)
        x = torch.cat([x * m, xy * m], dim=1)
        f = self.proj(self.encoder(x))  # (BN,d,s,s)
        s = f.shape[-1]
        xy_tok = adaptive_avg_pool2d(xy, s)
        m_tok = adaptive_avg_pool2d(m, s)
        tok = f.flatten(2).transpose(1, 2) + self.pix_pe(xy_tok.flatten(2).transpose(1, 2))  # (BN,s*s,d)
        cam = self.cam_pe(pose_features(batch["T_ref_cam"].to(dev).float()))  # (B,N,d)
        tok = tok.reshape(B, N, s * s, -1) + cam[:, :, None] + self.type_emb[0]
        pad = (m_tok.reshape(B, N, s * s) < 0.25) | ~batch["camera_mask"].to(dev)[:, :, None]
        text = self.text(list(batch["language"]))[:, None] + self.type_emb[1]
        ee = batch["T_ref_ee"].to(dev).float()[:, :3, 3]
        state = (
            self.state(torch.cat([ee, batch["gripper"].to(dev).float()[:, None]], dim=-1))[:, None] + self.type_emb[2]
        )
        tokens = torch.cat([tok.reshape(B, N * s * s, -1), text, state], dim=1)
        pad = torch.cat([pad.reshape(B, -1), torch.zeros(B, 2, dtype=torch.bool, device=dev)], dim=1)
        return self.context(tokens, src_key_padding_mask=pad), pad

    def _action_pe(self, y_norm: torch.Tensor, batch: dict, reps: int) -> torch.Tensor:
        """Noisy future EE position in the reference camera -> (x/z, y/z, log z) embedding (paper's
        "actions as positional embedding"; only for the camera-relative 'ours' space)."""
        y = y_norm * self.std + self.mean
        ee = batch["T_ref_ee"].to(y.device).float()[:, :3, 3].repeat_interleave(reps, 0)
        p = ee[:, None] + y[..., TRANSLATION]
        z = p[..., 2:3].clamp(min=0.05)
        return self.act_pe(torch.cat([p[..., :2] / z, torch.log(z)], dim=-1))

    def denoise(self, y_norm, t, ctx, pad, batch, reps: int = 1):
        """epsilon prediction for normalised noisy targets (B*reps,H,10) at diffusion steps t (B*reps,)."""
        h = self.act_in(y_norm) + self.act_pos
        if self.config.action_pe and self.config.action_space == "ours":
            h = h + self._action_pe(y_norm, batch, reps)
        scale, shift = self.time(timestep_embedding(t, self.config.hidden)).chunk(2, dim=-1)
        h = h * (1 + scale[:, None]) + shift[:, None]
        if reps > 1:
            ctx, pad = ctx.repeat_interleave(reps, 0), pad.repeat_interleave(reps, 0)
        return self.out(self.head(h, ctx, memory_key_padding_mask=pad))

    # ------------------------------------------------------------------ training / inference
    def normalise(self, y):
        return (y - self.mean) / self.std

    def loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """Weighted MSE of the epsilon prediction over valid target steps."""
        dev = self.mean.device
        R = max(1, int(self.config.diffusion_samples))
        y0 = self.normalise(batch["target"].to(dev).float()).repeat_interleave(R, 0)
        mask = batch["target_mask"].to(dev).float().repeat_interleave(R, 0)
        B = y0.shape[0]
        noise = torch.randn(y0.shape, generator=generator, device="cpu").to(dev)
        t = torch.randint(
            0, self.train_scheduler.config.num_train_timesteps, (B,), generator=generator, device="cpu"
        ).to(dev)
        noisy = self.train_scheduler.add_noise(y0, noise, t)
        ctx, pad = self.encode(batch)
        eps = self.denoise(noisy, t, ctx, pad, batch, reps=R)
        err = ((eps.float() - noise) ** 2 * self.loss_w).mean(-1)
        return (err * mask).sum() / mask.sum().clamp(min=1.0)

    @torch.no_grad()
    def predict(self, batch: dict, generator: torch.Generator | None = None, steps: int | None = None) -> torch.Tensor:
        """Sample target chunks (B,H,10) in the action space's units with DDIM."""
        dev = self.mean.device
        ctx, pad = self.encode(batch)
        B = ctx.shape[0]
        sched = self.infer_scheduler
        sched.set_timesteps(steps or self.config.diffusion_inference_steps)
        y = torch.randn((B, self.config.horizon, TARGET_DIM), generator=generator, device="cpu").to(dev)
        for t in sched.timesteps:
            eps = self.denoise(y, t.expand(B).to(dev), ctx, pad, batch)
            y = sched.step(eps.float(), t, y).prev_sample
        return y * self.std + self.mean
