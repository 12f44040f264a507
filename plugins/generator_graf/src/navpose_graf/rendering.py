"""Volume rendering of a conditional radiance field along rays (nerf-pytorch ``render_rays``/``raw2outputs``).

Convention: depths ``t_k = near (1 - k/(N-1)) + far k/(N-1)`` along the unnormalised direction d (so t is the
camera-z depth); points ``o + t d``; ``dist_k = (t_{k+1} - t_k) |d|``, last ``1e10 |d|``;
``alpha = 1 - exp(-relu(sigma) dist)``; ``w = alpha * cumprod([1, 1 - alpha + 1e-10])[:-1]``;
``rgb = sum w sigmoid(rgb_logit)`` (+ ``1 - acc`` on a white background); outputs in [0, 1] before
the generator maps them to [-1, 1].

With a bounding sphere (``bound_radius`` r > 0, centred at the world origin) each ray's depth range is its chord
through the sphere intersected with [near, far]: ``t_k = t_in (1 - k/(N-1)) + t_out k/(N-1)``; the last interval is
the regular spacing (nothing lies behind the sphere's exit), and a ray that misses the sphere is not evaluated: it
is the background (rgb 1 on white, else 0; acc, depth and disp 0).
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
    bound_radius: float = 0.0


@dataclass
class RayOutputs:
    """Per-ray results: rgb (R, 3) in [0, 1], acc (R,), disp (R,), depth (R,), raw (R, N, 4) if kept."""

    rgb: Tensor
    acc: Tensor
    disp: Tensor
    depth: Tensor
    raw: Tensor | None = None


def sphere_interval(rays_o: Tensor, rays_d: Tensor, radius: float, near: float, far: float) -> tuple[Tensor, Tensor]:
    """Per-ray depth interval (t_in, t_out) (R,) of the chord through the origin-centred sphere of ``radius``,
    clipped to [near, far]; ``t_out <= t_in`` where the ray misses it.

    Convention: points ``o + t d`` with the unnormalised direction d (t in the same units as near/far).
    """
    a = (rays_d * rays_d).sum(-1)
    b = (rays_o * rays_d).sum(-1)
    c = (rays_o * rays_o).sum(-1) - radius * radius
    disc = b * b - a * c
    root = torch.sqrt(disc.clamp_min(0.0))
    t_in = ((-b - root) / a).clamp(min=near, max=far)
    t_out = ((-b + root) / a).clamp(min=near, max=far)
    t_out = torch.where(disc > 0, t_out, t_in)
    return t_in, t_out


def sample_depths(n_rays: int, opts: RenderOptions, dtype: torch.dtype, device: torch.device,
                  generator: torch.Generator | None = None, near: Tensor | None = None,
                  far: Tensor | None = None) -> Tensor:
    """(R, N) sample depths, linear between near and far (per ray (R,) when given, else the options'),
    stratified when ``opts.perturb``."""
    t = torch.linspace(0.0, 1.0, opts.n_samples, dtype=dtype, device=device)
    if near is None or far is None:
        z = (opts.near * (1.0 - t) + opts.far * t).expand(n_rays, opts.n_samples)
    else:
        z = near.unsqueeze(-1) * (1.0 - t) + far.unsqueeze(-1) * t
    if opts.perturb:
        mids = 0.5 * (z[:, 1:] + z[:, :-1])
        upper = torch.cat([mids, z[:, -1:]], dim=-1)
        lower = torch.cat([z[:, :1], mids], dim=-1)
        u = torch.rand(z.shape, dtype=dtype, device=device, generator=generator)
        z = lower + (upper - lower) * u
    return z


def composite(raw: Tensor, z_vals: Tensor, rays_d: Tensor, white_bkgd: bool,
              noise: Tensor | None = None, bounded: bool = False) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """raw (R, N, 4), depths (R, N), directions (R, 3) -> rgb (R, 3), acc, disp, depth (R,).

    Convention: the last interval is 1e10 (NeRF), or with ``bounded`` the mean spacing of the ray's samples.
    """
    return composite_split(raw[..., :3], raw[..., 3], z_vals, rays_d, white_bkgd, noise, bounded)


def composite_split(rgb_logit: Tensor, sigma: Tensor, z_vals: Tensor, rays_d: Tensor, white_bkgd: bool,
                    noise: Tensor | None = None, bounded: bool = False) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`composite` with the colour logits (R, N, 3) and density logits (R, N) as separate tensors."""
    dists = z_vals[:, 1:] - z_vals[:, :-1]
    if bounded:
        last = (z_vals[:, -1:] - z_vals[:, :1]) / max(1, z_vals.shape[1] - 1)
    else:
        last = torch.full_like(dists[:, :1], 1e10)
    dists = torch.cat([dists, last], dim=-1)
    dists = dists * rays_d.norm(dim=-1, keepdim=True)
    rgb = torch.sigmoid(rgb_logit)
    if noise is not None:
        sigma = sigma + noise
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
                  z_vals: Tensor, noise: Tensor | None, white_bkgd: bool, bounded: bool = False,
                  keep_raw: bool = True) -> tuple[Tensor, ...]:
    rgb_logit, sigma = net.forward_rays(rays_o, rays_d, z_vals, z_shape, z_app)
    rgb, acc, disp, depth = composite_split(rgb_logit, sigma, z_vals, rays_d, white_bkgd, noise, bounded)
    if not keep_raw:
        return rgb, acc, disp, depth
    return rgb, acc, disp, depth, torch.cat([rgb_logit, sigma.unsqueeze(-1)], dim=-1)


def _render_chunk_reference(net: ConditionalNeRF, rays_o: Tensor, rays_d: Tensor, z_shape: Tensor, z_app: Tensor,
                            z_vals: Tensor, noise: Tensor | None, white_bkgd: bool,
                            bounded: bool = False, keep_raw: bool = True) -> tuple[Tensor, ...]:
    """The chunk as GRAF computes it: per-sample input rows ``[embed(p), z_shape | embed(d), z_app]`` through
    :meth:`ConditionalNeRF.forward` (the reference the fast path is tested against)."""
    cfg = net.config
    n_rays, n_samples = z_vals.shape
    pts = rays_o.unsqueeze(1) + rays_d.unsqueeze(1) * z_vals.unsqueeze(-1)  # (R, N, 3)
    viewdirs = rays_d / rays_d.norm(dim=-1, keepdim=True)
    pts_in = torch.cat([positional_encoding(pts, cfg.multires),
                        z_shape.unsqueeze(1).expand(n_rays, n_samples, -1)], dim=-1)
    views_in = torch.cat([positional_encoding(viewdirs, cfg.multires_views).unsqueeze(1).expand(n_rays, n_samples, -1),
                          z_app.unsqueeze(1).expand(n_rays, n_samples, -1)], dim=-1)
    raw = net(pts_in.reshape(n_rays * n_samples, -1), views_in.reshape(n_rays * n_samples, -1)).view(n_rays, n_samples, 4)
    rgb, acc, disp, depth = composite(raw, z_vals, rays_d, white_bkgd, noise, bounded)
    return (rgb, acc, disp, depth, raw) if keep_raw else (rgb, acc, disp, depth)


def render_rays(net: ConditionalNeRF, rays_o: Tensor, rays_d: Tensor, z: Tensor, opts: RenderOptions,
                keep_raw: bool = False, generator: torch.Generator | None = None,
                reference: bool = False) -> RayOutputs:
    """Render R rays (origins, unnormalised directions (R, 3)) with per-ray codes z (R, D), in chunks.

    Convention: ``z[:, :dim_shape]`` = z_shape, ``z[:, -dim_appearance:]`` = z_app (GRAF ``run_network``).
    ``reference=True`` evaluates GRAF's per-sample input rows through ``ConditionalNeRF.forward`` (slower; the
    default :meth:`ConditionalNeRF.forward_rays` gives the same values up to float rounding).
    """
    cfg = net.config
    n_rays = rays_o.shape[0]
    bounded = opts.bound_radius > 0
    hit_idx: Tensor | None = None
    if bounded:
        t_in, t_out = sphere_interval(rays_o, rays_d, opts.bound_radius, opts.near, opts.far)
        hit = t_out > t_in
        if not bool(hit.all()):
            hit_idx = hit.nonzero().squeeze(1)
            rays_o, rays_d, z, t_in, t_out = (x.index_select(0, hit_idx) for x in (rays_o, rays_d, z, t_in, t_out))
        z_vals = sample_depths(rays_o.shape[0], opts, rays_o.dtype, rays_o.device, generator, t_in, t_out)
    else:
        z_vals = sample_depths(n_rays, opts, rays_o.dtype, rays_o.device, generator)
    z_shape = z[:, : cfg.dim_shape]
    z_app = z[:, z.shape[1] - cfg.dim_appearance:]
    noise = None
    if opts.raw_noise_std > 0:
        noise = torch.randn(z_vals.shape, dtype=z_vals.dtype, device=z_vals.device, generator=generator) * opts.raw_noise_std
    outs: list[tuple[Tensor, ...]] = []
    n_live = rays_o.shape[0]
    # one chunk keeps one chunk's graph anyway: recomputing it in backward would only cost a second forward
    use_ckpt = opts.grad_checkpoint and torch.is_grad_enabled() and n_live > opts.chunk
    chunk_fn = _render_chunk_reference if reference else _render_chunk
    for start in range(0, n_live, opts.chunk):
        sl = slice(start, start + opts.chunk)
        args = (rays_o[sl], rays_d[sl], z_shape[sl], z_app[sl], z_vals[sl], None if noise is None else noise[sl])
        if use_ckpt:
            res = torch_checkpoint.checkpoint(chunk_fn, net, *args, opts.white_bkgd, bounded, keep_raw,
                                              use_reentrant=False)
        else:
            res = chunk_fn(net, *args, opts.white_bkgd, bounded, keep_raw)
        outs.append(res)
    n_out = 5 if keep_raw else 4
    if len(outs) == 1:
        cat = list(outs[0])
    elif outs:
        cat = [torch.cat([o[i] for o in outs], dim=0) for i in range(n_out)]
    else:  # every ray missed the bounding sphere
        dt, dev = rays_o.dtype, rays_o.device
        cat = [torch.zeros(0, 3, dtype=dt, device=dev)] + [torch.zeros(0, dtype=dt, device=dev)] * 3
        if keep_raw:
            cat.append(torch.zeros(0, opts.n_samples, 4, dtype=dt, device=dev))
    if hit_idx is not None:
        cat = [_scatter_rays(x, hit_idx, n_rays, fill) for x, fill in
               zip(cat, [1.0 if opts.white_bkgd else 0.0, 0.0, 0.0, 0.0, 0.0])]
    return RayOutputs(rgb=cat[0], acc=cat[1], disp=cat[2], depth=cat[3], raw=cat[4] if keep_raw else None)


def _scatter_rays(values: Tensor, index: Tensor, n_rays: int, fill: float) -> Tensor:
    """(H, ...) values of the rays ``index`` placed into (n_rays, ...) filled with ``fill`` (differentiable)."""
    full = torch.full((n_rays, *values.shape[1:]), fill, dtype=values.dtype, device=values.device)
    return full.index_copy(0, index, values)
