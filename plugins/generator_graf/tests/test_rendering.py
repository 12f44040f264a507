"""The fast field evaluation (``ConditionalNeRF.forward_rays``) equals GRAF's per-sample input rows."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from navpose_graf.config import preset
from navpose_graf.nerf import ConditionalNeRF
from navpose_graf.rendering import RenderOptions, render_rays


def _net(cfg_name: str, seed: int, **over) -> ConditionalNeRF:
    torch.manual_seed(seed)
    net = ConditionalNeRF(replace(preset(cfg_name), **over))
    with torch.no_grad():  # non-trivial biases (nn.Linear's are small)
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return net


def _rays(n: int, latent: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    o = torch.randn(n, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 1.25])
    d = torch.randn(n, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, -1.0])
    z = torch.randn(n, latent, generator=g)
    return o, d, z


@pytest.mark.parametrize("over", [{}, {"use_viewdirs": False}, {"multires": 0, "skips": (1, 2)},
                                  {"skips": ()}])
def test_forward_rays_equals_forward_on_concatenated_inputs(over):
    net = _net("car", 0, **over)
    cfg = net.config
    o, d, z = _rays(37, cfg.latent_dim, 1)
    opts = RenderOptions(near=0.7, far=1.8, n_samples=9, white_bkgd=True, chunk=16, bound_radius=0.5)
    fast = render_rays(net, o, d, z, opts, keep_raw=True)
    ref = render_rays(net, o, d, z, opts, keep_raw=True, reference=True)
    for a, b in zip((fast.rgb, fast.acc, fast.depth, fast.raw), (ref.rgb, ref.acc, ref.depth, ref.raw)):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("grad_checkpoint", [False, True])
def test_gradients_to_rays_codes_and_weights_match_the_reference(grad_checkpoint):
    """Differentiable in the rays (pose), the codes and the weights (posed training), stratified and noisy too."""
    net = _net("car", 2)
    cfg = net.config
    o0, d0, z0 = _rays(20, cfg.latent_dim, 3)
    grads = []
    for reference in (False, True):
        net.zero_grad()
        o, d, z = (x.clone().requires_grad_(True) for x in (o0, d0, z0))
        opts = RenderOptions(near=0.7, far=1.8, n_samples=8, white_bkgd=False, chunk=8, perturb=True, raw_noise_std=0.5,
                             grad_checkpoint=grad_checkpoint, bound_radius=0.5)
        out = render_rays(net, o, d, z, opts, generator=torch.Generator().manual_seed(5), reference=reference)
        (out.rgb.square().sum() + out.depth.sum()).backward()
        grads.append([o.grad, d.grad, z.grad] + [p.grad.clone() for p in net.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_shipped_car_render_equals_reference_within_1e_5(monkeypatch):
    import navpose_graf.generator as module

    gen = module.GrafGenerator("car", image_size=16)
    st = gen.prior().sample(2, gen.latent_dim, generator=torch.Generator().manual_seed(0))
    fast = gen.render(st)
    orig = module.render_rays
    monkeypatch.setattr(module, "render_rays", lambda *a, **k: orig(*a, **k, reference=True))
    torch.testing.assert_close(fast, gen.render(st), atol=1e-5, rtol=0)
