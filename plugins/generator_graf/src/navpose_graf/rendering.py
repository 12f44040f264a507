"""Volume rendering of a conditional radiance field along rays (nerf-pytorch ``render_rays``/``raw2outputs``).

Convention: depths ``t_k = near (1 - k/(N-1)) + far k/(N-1)`` along the unnormalised direction d (so t is the
camera-z depth); points ``o + t d``; ``dist_k = (t_{k+1} - t_k) |d|``, last ``1e10 |d|``;
``alpha = 1 - exp(-relu(sigma) dist)``; ``w = alpha * cumprod([1, 1 - alpha + 1e-10])[:-1]``;
``rgb = sum w sigmoid(rgb_logit)`` (+ ``1 - acc`` on a white background); outputs in [0, 1] before
the generator maps them to [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.utils.checkpoint as torch_checkpoint
from torch import Tensor

from navpose_graf.nerf import ConditionalNeRF, positional_encoding


@dataclass(frozen=True)
class RenderOptions:
    """Per-call rendering options.

    Convention: ``perturb`` = stratified depth jitter (training only); ``raw_noise_std`` = Gaussian noise
    on the density logit (training only, GRAF anneals it 1 -> 0); ``chunk`` = rays per network call.
    ``grad_checkpoint`` recomputes each chunk in the backward pass so memory stays bounded by one chunk.
    """

    near: float
    far: float
    n_samples: int
    white_bkgd: bool
    chunk: int = 1024
    perturb: bool = False
    raw_noise_std: float = 0.0
    grad_checkpoint: bool = False


@dataclass
class RayOutputs:
    """Per-ray results: rgb (R, 3) in [0, 1], acc (R,), disp (R,), depth (R,), raw (R, N, 4) if kept."""

    rgb: Tensor
    acc: Tensor
    disp: Tensor
    depth: Tensor
    raw: Tensor | None = None


def sample_depths(n_rays: int, opts: RenderOptions, dtype: torch.dtype, device: torch.device,
                  generator: torch.Generator | None = None) -> Tensor:
    """(R, N) sample depths, linear between near and far, stratified when ``opts.perturb``."""
    t = torch.linspace(0.0, 1.0, opts.n_samples, dtype=dtype, device=device)
    z = (opts.near * (1.0 - t) + opts.far * t).expand(n_rays, opts.n_samples)
    if opts.perturb:
        mids = 0.5 * (z[:, 1:] + z[:, :-1])
        upper = torch.cat([mids, z[:, -1:]], dim=-1)
        lower = torch.cat([z[:, :1], mids], dim=-1)
        u = torch.rand(z.shape, dtype=dtype, device=device, generator=generator)
        z = lower + (upper - lower) * u
    return z


def composite(raw: Tensor, z_vals: Tensor, rays_d: Tensor, white_bkgd: bool,
              noise: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """raw (R, N, 4), depths (R, N), directions (R, 3) -> rgb (R, 3), acc, disp, depth (R,)."""
    dists = z_vals[:, 1:] - z_vals[:, :-1]
    dists = torch.cat([dists, torch.full_like(dists[:, :1], 1e10)], dim=-1)
    dists = dists * rays_d.norm(dim=-1, keepdim=True)
    rgb = torch.sigmoid(raw[..., :3])
    sigma = raw[..., 3] if noise is None else raw[..., 3] + noise
    alpha = 1.0 - torch.exp(-torch.relu(sigma) * dists)
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], dim=-1), dim=-1)[:, :-1]
    weights = alpha * trans
    rgb_map = (weights.unsqueeze(-1) * rgb).sum(dim=-2)
    depth = (weights * z_vals).sum(dim=-1)
    acc = weights.sum(dim=-1)
    disp = 1.0 / torch.clamp(depth / (acc + 1e-10), min=1e-10)
    if white_bkgd:
        rgb_map = rgb_map + (1.0 - acc.unsqueeze(-1))
    return rgb_map, acc, disp, depth


def _render_chunk(net: ConditionalNeRF, rays_o: Tensor, rays_d: Tensor, z_shape: Tensor, z_app: Tensor,
                  z_vals: Tensor, noise: Tensor | None, white_bkgd: bool) -> tuple[Tensor, ...]:
    cfg = net.config
    n_rays, n_samples = z_vals.shape
    pts = rays_o.unsqueeze(1) + rays_d.unsqueeze(1) * z_vals.unsqueeze(-1)  # (R, N, 3)
    viewdirs = rays_d / rays_d.norm(dim=-1, keepdim=True)
    pts_in = torch.cat([positional_encoding(pts, cfg.multires),
                        z_shape.unsqueeze(1).expand(n_rays, n_samples, -1)], dim=-1)
    views_in = torch.cat([positional_encoding(viewdirs, cfg.multires_views).unsqueeze(1).expand(n_rays, n_samples, -1),
                          z_app.unsqueeze(1).expand(n_rays, n_samples, -1)], dim=-1)
    raw = net(pts_in.reshape(n_rays * n_samples, -1), views_in.reshape(n_rays * n_samples, -1)).view(n_rays, n_samples, 4)
    rgb, acc, disp, depth = composite(raw, z_vals, rays_d, white_bkgd, noise)
    return rgb, acc, disp, depth, raw


def render_rays(net: ConditionalNeRF, rays_o: Tensor, rays_d: Tensor, z: Tensor, opts: RenderOptions,
                keep_raw: bool = False, generator: torch.Generator | None = None) -> RayOutputs:
    """Render R rays (origins, unnormalised directions (R, 3)) with per-ray codes z (R, D), in chunks.

    Convention: ``z[:, :dim_shape]`` = z_shape, ``z[:, -dim_appearance:]`` = z_app (GRAF ``run_network``).
    """
    cfg = net.config
    z_shape = z[:, : cfg.dim_shape]
    z_app = z[:, z.shape[1] - cfg.dim_appearance:]
    n_rays = rays_o.shape[0]
    z_vals = sample_depths(n_rays, opts, rays_o.dtype, rays_o.device, generator)
    noise = None
    if opts.raw_noise_std > 0:
        noise = torch.randn(z_vals.shape, dtype=z_vals.dtype, device=z_vals.device, generator=generator) * opts.raw_noise_std
    outs: list[tuple[Tensor, ...]] = []
    use_ckpt = opts.grad_checkpoint and torch.is_grad_enabled()
    for start in range(0, n_rays, opts.chunk):
        sl = slice(start, start + opts.chunk)
        args = (rays_o[sl], rays_d[sl], z_shape[sl], z_app[sl], z_vals[sl], None if noise is None else noise[sl])
        if use_ckpt:
            res = torch_checkpoint.checkpoint(_render_chunk, net, *args, opts.white_bkgd, use_reentrant=False)
        else:
            res = _render_chunk(net, *args, opts.white_bkgd)
        if not keep_raw:
            res = res[:4]
        outs.append(res)
    cat = [torch.cat([o[i] for o in outs], dim=0) for i in range(len(outs[0]))]
    return RayOutputs(rgb=cat[0], acc=cat[1], disp=cat[2], depth=cat[3], raw=cat[4] if keep_raw else None)
