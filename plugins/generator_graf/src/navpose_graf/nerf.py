"""GRAF's conditional NeRF MLP and its positional encoding (nerf-pytorch ``run_nerf_helpers_mod.py``).

Convention: encoding ``[x, sin(2^0 x), cos(2^0 x), ..., sin(2^(L-1) x), cos(2^(L-1) x)]`` (each 3-d);
network input per sample ``[embed(point), z_shape | embed(view dir), z_app]``; output ``raw`` per
sample = ``[rgb logits (3), density logit (1)]`` (sigmoid and relu are applied by the compositor).
State-dict keys are those of the original ``NeRF`` module, so original checkpoints load unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navpose_graf.config import GrafConfig


def positional_encoding(x: Tensor, n_freqs: int) -> Tensor:
    """(..., 3) -> (..., 3 + 6 n_freqs), frequencies ``2 ** linspace(0, L-1, L)``, input included."""
    if n_freqs == 0:
        return x
    freqs = 2.0 ** torch.linspace(0.0, n_freqs - 1, n_freqs, dtype=x.dtype, device=x.device)
    xf = x.unsqueeze(-2) * freqs.view(-1, 1)  # (..., L, 3)
    sc = torch.stack([torch.sin(xf), torch.cos(xf)], dim=-2)  # (..., L, 2, 3)
    return torch.cat([x, sc.flatten(-3)], dim=-1)


class ConditionalNeRF(nn.Module):
    """NeRF(D, W, skips) with z_shape in the point branch and z_app in the view branch.

    Convention: ``forward(pts_in, views_in)`` takes ``pts_in = [embed(p), z_shape]`` (N, input_ch + dim_shape)
    and ``views_in = [embed(d), z_app]`` (N, input_ch_views + dim_appearance); returns raw (N, 4).
    """

    def __init__(self, config: GrafConfig) -> None:
        super().__init__()
        self.config = config
        d, w = config.netdepth, config.netwidth
        self.skips = tuple(config.skips)
        in_pts = config.input_ch + config.dim_shape
        in_views = config.input_ch_views + config.dim_appearance
        layers = [nn.Linear(in_pts, w)]
        for i in range(d - 1):
            layers.append(nn.Linear(w + in_pts if i in self.skips else w, w))
        self.pts_linears = nn.ModuleList(layers)
        self.use_viewdirs = config.use_viewdirs
        if self.use_viewdirs:
            self.views_linears = nn.ModuleList([nn.Linear(in_views + w, w // 2)])
            self.feature_linear = nn.Linear(w, w)
            self.alpha_linear = nn.Linear(w, 1)
            self.rgb_linear = nn.Linear(w // 2, 3)
        else:
            self.output_linear = nn.Linear(w, 4)

    def forward(self, pts_in: Tensor, views_in: Tensor) -> Tensor:
        h = pts_in
        for i, layer in enumerate(self.pts_linears):
            h = F.relu(layer(h))
            if i in self.skips:
                h = torch.cat([pts_in, h], dim=-1)
        if not self.use_viewdirs:
            return self.output_linear(h)
        alpha = self.alpha_linear(h)
        feature = self.feature_linear(h)
        h = F.relu(self.views_linears[0](torch.cat([feature, views_in], dim=-1)))
        rgb = self.rgb_linear(h)
        return torch.cat([rgb, alpha], dim=-1)

    def forward_rays(self, rays_o: Tensor, rays_d: Tensor, t: Tensor, z_shape: Tensor,
                     z_app: Tensor) -> tuple[Tensor, Tensor]:
        """The field at the samples ``o + t d`` of R rays without building the per-sample input rows.

        Convention: rays_o, rays_d (R, 3) (d unnormalised; the view direction is d / |d|), depths t (R, N),
        codes z_shape (R, dim_shape), z_app (R, dim_appearance); returns rgb logits (R, N, 3) and density logits
        (R, N): the values of :meth:`forward` on ``[embed(o + t d), z_shape | embed(d/|d|), z_app]`` up to float
        rounding (the same weights, regrouped).

        Every weight column block that sees a per-ray input (z_shape, z_app, the view encoding, and the raw
        point x = o + t d itself, which is linear in t) is applied once per ray instead of once per sample; only
        the sin/cos part of the point encoding is multiplied per sample, for the first layer and the skip layers
        together in one product. Without view directions the colour and density come from ``output_linear``;
        with them ``alpha_linear`` and ``views_linears[0] o feature_linear`` (no nonlinearity between the two)
        are one product of h.
        """
        cfg = self.config
        n_rays, n_samples = t.shape
        n_freqs = cfg.multires
        w = cfg.netwidth
        e = cfg.input_ch
        # the layers that read pts_in = [embed(x), z_shape]: layer 0 and the layer after each skip
        readers = [0] + [i + 1 for i in self.skips if i + 1 < len(self.pts_linears)]
        w_pts = torch.cat([self.pts_linears[i].weight[:, : e + cfg.dim_shape] for i in readers], dim=0)  # (K, e+ds)
        bias = torch.cat([self.pts_linears[i].bias for i in readers], dim=0)
        w_x, w_z = w_pts[:, :3], w_pts[:, e:]
        # per ray: the z_shape columns and the biases; per sample: the point x = o + t d and its sin/cos
        # (accumulated in place into one (R N, K) product: no input rows are built and no partial sums copied)
        base = torch.addmm(bias, z_shape, w_z.t())  # (R, K)
        x = torch.addcmul(rays_o.unsqueeze(1), t.unsqueeze(-1), rays_d.unsqueeze(1)).view(n_rays * n_samples, 3)
        pre = x @ w_x.t()
        if n_freqs > 0:
            freqs = 2.0 ** torch.linspace(0.0, n_freqs - 1, n_freqs, dtype=t.dtype, device=t.device)
            xf = (x.unsqueeze(-2) * freqs.view(-1, 1)).flatten(-2)  # (R N, 3 L), order (freq, coord)
            # embed columns: 3 + 6 l + c (sin), 3 + 6 l + 3 + c (cos)
            w_sc = w_pts[:, 3:e].reshape(-1, n_freqs, 2, 3)
            pre.addmm_(torch.sin(xf), w_sc[:, :, 0].reshape(-1, 3 * n_freqs).t())
            pre.addmm_(torch.cos(xf), w_sc[:, :, 1].reshape(-1, 3 * n_freqs).t())
        # out of place: an in-place add into a view would make autograd copy the whole gradient (CopySlices)
        pre = (pre.view(n_rays, n_samples, -1) + base.unsqueeze(1)).view(n_rays * n_samples, -1)
        blocks = dict(zip(readers, pre.split(w, dim=1)))  # split, not slices: one gradient copy in backward
        h = F.relu(blocks[0])
        for i in range(1, len(self.pts_linears)):
            layer = self.pts_linears[i]
            if i in blocks:  # input [pts_in, h]: the pts_in part (with the bias) is in blocks[i]
                h = F.relu(torch.addmm(blocks[i], h, layer.weight[:, e + cfg.dim_shape:].t()))
            else:
                h = F.relu(F.linear(h, layer.weight, layer.bias))
        if not self.use_viewdirs:
            raw = self.output_linear(h).view(n_rays, n_samples, 4)
            return raw[..., :3], raw[..., 3]
        views = positional_encoding(rays_d / rays_d.norm(dim=-1, keepdim=True), cfg.multires_views)  # (R, ev)
        v = self.views_linears[0]
        v_feat, v_dir, v_app = v.weight[:, :w], v.weight[:, w: w + cfg.input_ch_views], v.weight[:, w + cfg.input_ch_views:]
        per_ray = torch.addmm(v.bias + v_feat @ self.feature_linear.bias, views, v_dir.t()).addmm_(z_app, v_app.t())
        head = torch.cat([self.alpha_linear.weight, v_feat @ self.feature_linear.weight], dim=0)  # (1 + W/2, W)
        alpha, feat = (h @ head.t()).view(n_rays, n_samples, -1).split([1, head.shape[0] - 1], dim=-1)
        sigma = (alpha + self.alpha_linear.bias).squeeze(-1)
        hv = F.relu(feat + per_ray.unsqueeze(1))
        rgb = self.rgb_linear(hv)
        return rgb, sigma


def infer_architecture(state_dict: dict[str, Tensor], multires: int = 10, multires_views: int = 4) -> dict[str, object]:
    """Architecture fields of an original GRAF NeRF state dict (which stores no config).

    Convention: the encodings' frequency counts cannot be read from the weights; they default to
    GRAF's (10, 4) and the z sizes follow from the input widths.
    """
    depth = len({k.split(".")[1] for k in state_dict if k.startswith("pts_linears.")})
    w0 = state_dict["pts_linears.0.weight"]
    width, in_pts = int(w0.shape[0]), int(w0.shape[1])
    skips = tuple(i for i in range(depth - 1) if int(state_dict[f"pts_linears.{i + 1}.weight"].shape[1]) == width + in_pts)
    dim_shape = in_pts - (3 + 6 * multires)
    use_viewdirs = "views_linears.0.weight" in state_dict
    dim_app = int(state_dict["views_linears.0.weight"].shape[1]) - width - (3 + 6 * multires_views) if use_viewdirs else 0
    return {"netdepth": depth, "netwidth": width, "skips": skips, "multires": multires, "multires_views": multires_views,
            "dim_shape": dim_shape, "dim_appearance": dim_app, "use_viewdirs": use_viewdirs}
