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
