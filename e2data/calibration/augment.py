"""Appearance and framing augmentation of detector training batches (torch, on the batch).

``augment(x, uv, visible, gen)``: ``x`` (B,3,S,S) float in [0, 1], ``uv`` (B,2) labels in input px
(pixel-centre convention), ``visible`` (B,) bool. Per sample:

* framing: a random affine (scale 0.8-1.25, shift +-10 % of S, rotation +-12 degrees, and for half of the
  samples a left-right mirror) applied to the image and to its label; a label that leaves the image becomes
  not visible. The mirror makes the network's answer on an image and on its mirror image agree, so a
  detector can average the two (``Detector.detect``'s test-time flip);
* colour: brightness x0.6-1.4, contrast x0.6-1.4, saturation x0.4-1.6, per-channel gain x0.85-1.15;
* blur: half of the samples, a Gaussian of sigma 0.3-1.5 px;
* noise: Gaussian, sigma 0-0.04.

Returns the augmented (x, uv, visible). Deterministic for a given ``gen`` (a ``torch.Generator``).
"""

from __future__ import annotations


def _uniform(gen, n, lo, hi):
    import torch

    return lo + (hi - lo) * torch.rand(n, generator=gen)


def affine(x, uv, visible, gen, mirror: float = 0.5):
    """The framing part (see the module docstring); ``mirror``: the share of samples mirrored left-right."""
    import math

    import torch
    from torch.nn import functional as F

    B, _, S, _ = x.shape
    s = torch.exp(_uniform(gen, B, math.log(0.8), math.log(1.25)))
    a = torch.deg2rad(_uniform(gen, B, -12.0, 12.0))
    t = _uniform(gen, (B, 2), -0.2, 0.2)  # normalised units (2 = the image): +-10 % of S
    # output (normalised) -> input (normalised): p_in = A p_out + t, A = R(a) / s
    m = torch.where(torch.rand(B, generator=gen) < mirror, -1.0, 1.0)  # -1: x -> -x (u -> S-1-u)
    A = torch.stack([torch.cos(a), -torch.sin(a), torch.sin(a), torch.cos(a)], 1).reshape(B, 2, 2) / s[:, None, None]
    A = A * torch.stack([m, torch.ones(B)], 1)[:, None, :]  # R(a) / s @ diag(m, 1)
    theta = torch.cat([A, t[:, :, None]], 2)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    x = F.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    p_in = (uv + 0.5) / S * 2.0 - 1.0  # pixel centres -> normalised (align_corners=False)
    p_out = torch.linalg.solve(A, (p_in - t)[:, :, None])[:, :, 0]
    uv = (p_out + 1.0) / 2.0 * S - 0.5
    inside = (uv >= -0.5).all(1) & (uv < S - 0.5).all(1)
    return x, uv, visible & inside


def colour(x, gen):
    B = x.shape[0]
    x = x * _uniform(gen, B, 0.6, 1.4)[:, None, None, None]
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = mean + (x - mean) * _uniform(gen, B, 0.6, 1.4)[:, None, None, None]
    grey = x.mean(dim=1, keepdim=True)
    x = grey + (x - grey) * _uniform(gen, B, 0.4, 1.6)[:, None, None, None]
    x = x * _uniform(gen, (B, 3), 0.85, 1.15)[:, :, None, None]
    return x.clamp(0.0, 1.0)


def blur(x, gen, p: float = 0.5):
    import torch
    from torch.nn import functional as F

    B, C, S, _ = x.shape
    sigma = _uniform(gen, B, 0.3, 1.5)
    apply = torch.rand(B, generator=gen) < p
    r = 3
    k = torch.arange(-r, r + 1, dtype=x.dtype)
    w = torch.exp(-(k[None] ** 2) / (2 * sigma[:, None] ** 2))
    w = w / w.sum(1, keepdim=True)
    w = torch.where(apply[:, None], w, (k[None] == 0).to(x.dtype))
    w = w.repeat_interleave(C, 0)  # (B*C, 2r+1)
    y = x.reshape(1, B * C, S, S)
    y = F.conv2d(F.pad(y, (r, r, 0, 0), mode="reflect"), w[:, None, None, :], groups=B * C)
    y = F.conv2d(F.pad(y, (0, 0, r, r), mode="reflect"), w[:, None, :, None], groups=B * C)
    return y.reshape(B, C, S, S)


def noise(x, gen):
    import torch

    sigma = _uniform(gen, x.shape[0], 0.0, 0.04)[:, None, None, None]
    return (x + sigma * torch.randn(x.shape, generator=gen)).clamp(0.0, 1.0)


def augment(x, uv, visible, gen):
    x, uv, visible = affine(x, uv, visible, gen)
    return noise(blur(colour(x, gen), gen), gen), uv, visible
