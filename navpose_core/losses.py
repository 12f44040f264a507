"""Image losses for gradient-descent navigation and loss landscapes: ``(rendering, target[, mask]) -> (B,)``.

Every loss returns one value per sample (so a batch of independent fits can be optimised with
``loss.sum()`` and the per-sample values selected from), is differentiable in ``rendering`` (and
``target``), and accepts an optional mask that restricts it to the object's pixels.

* :class:`SSIML1Loss` (``"ssim_l1"``, the default): weight-free, runs everywhere (kornia SSIM + L1).
* :class:`PyramidSSIML1Loss` (``"ssim_l1_pyramid"``): SSIM+L1 averaged over a Gaussian pyramid (optionally on
  Gaussian-blurred images; ``levels=1, blur_sigma>0`` is SSIM+L1 on blurred images): weighs the coarse layout
  (where the object is, how large) more than the fine texture an unseen instance cannot match.
* :class:`SilhouetteSSIML1Loss` (``"ssim_l1_silhouette"``): SSIM+L1 plus a soft silhouette-mismatch (1 - Dice) term on the soft foreground
  (the pixels darker than the white background) of both images.
* :class:`L1Loss` (``"l1"``), :class:`MSELoss` (``"mse"``).
* :class:`PerceptualLoss` (``"perceptual"``): MSE between VGG16/VGG19 features, with the weights
  from a file the user names (no package here ships ImageNet VGG weights; nothing is downloaded).
  Chen et al.'s variant is the default: VGG19 ``features[0..14]`` (output of conv3_3 before its
  ReLU), input ``(x + 1) / 2`` then ImageNet normalisation, mean squared error per sample.

Each loss class states ``latent_weight``: the default weight of gradient descent's z prior
``mean(z^2)`` next to this loss (:mod:`navpose_core.descent`). The prior must be weighed against the
loss's own scale: Chen et al.'s 1.0 belongs to their VGG loss; next to SSIM+L1 (values ~0.01 near a
match) it would outweigh the image ~100 : 1 and pull z to the mean appearance. The SSIM+L1 value is
measured by ``benchmarks/latent_prior.py`` (``benchmarks/results/latent_prior.md``).

Convention: images are float (B, C, H, W) in [-1, 1] (C = 3, RGB, for the perceptual loss);
``rendering`` and ``target`` have the same shape; a mask is (B, 1, H, W) with values in [0, 1]
(1 = object pixel), and a masked loss is the mask-weighted mean over pixels (and channels).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Protocol, runtime_checkable

import torch
import torch.nn.functional as F
from kornia.filters import gaussian_blur2d, get_gaussian_kernel1d
from kornia.geometry.transform import pyrdown
from kornia.metrics import ssim as kornia_ssim
from torch import Tensor, nn

from navpose_core.errors import CheckpointError, ConfigError, ImageError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_MASK_EPS = 1e-8
#: Default z-prior weights of gradient descent per loss (see the module docstring).
#: Chen et al.'s weight for their VGG loss (``lambda_reg = 1``).
LATENT_WEIGHT_PERCEPTUAL = 1.0
#: Measured for SSIM+L1 by ``benchmarks/latent_prior.py`` (shipped mug, 40 full-circle targets): every weight > 0
#: drags z from the exact goal (Adam normalises the step, so even 0.001 takes mean z^2 from 1.01 to 0.62 in 10 steps)
#: and no weight in 0.001-1 raised the GD or hybrid AP; so SSIM+L1 runs without the prior.
LATENT_WEIGHT_SSIM_L1 = 0.0
#: L1 and MSE: the same reasoning (Adam's step does not scale with the weight); not measured separately.
LATENT_WEIGHT_L1 = 0.0
LATENT_WEIGHT_MSE = 0.0
#: The pyramid and silhouette variants of SSIM+L1: the same value as SSIM+L1 (not measured separately).
LATENT_WEIGHT_SSIM_L1_VARIANTS = 0.0


@runtime_checkable
class ImageLoss(Protocol):
    """A per-sample image loss.

    Convention: ``rendering``, ``target`` (B, C, H, W) in [-1, 1]; ``mask`` None or (B, 1, H, W) in
    [0, 1]; returns (B,), differentiable.
    """

    def __call__(self, rendering: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        ...


def check_pair(rendering: Tensor, target: Tensor, mask: Tensor | None = None) -> None:
    """Raise :class:`ImageError` unless rendering/target/mask have compatible image shapes."""
    for name, img in (("rendering", rendering), ("target", target)):
        if not isinstance(img, Tensor) or img.ndim != 4:
            shape = tuple(img.shape) if isinstance(img, Tensor) else type(img).__name__
            raise ImageError(f"image loss: {name} must be a (B, C, H, W) tensor, got {shape}")
    if rendering.shape != target.shape:
        raise ImageError(
            f"image loss: rendering {tuple(rendering.shape)} and target {tuple(target.shape)} must have the same "
            "shape; resize the target to the generator's image size first"
        )
    if mask is not None:
        b, _, h, w = rendering.shape
        if not isinstance(mask, Tensor) or mask.shape != (b, 1, h, w):
            shape = tuple(mask.shape) if isinstance(mask, Tensor) else type(mask).__name__
            raise ImageError(f"image loss: the mask must have shape {(b, 1, h, w)} (B, 1, H, W), got {shape}")


def masked_mean(error: Tensor, mask: Tensor | None) -> Tensor:
    """(B, C, H, W) per-pixel error -> (B,) mean, weighted by a (B, 1, h, w) mask resized to the error's size."""
    if mask is None:
        return error.flatten(1).mean(1)
    mask = mask.to(error.dtype)
    if mask.shape[-2:] != error.shape[-2:]:
        mask = F.interpolate(mask, size=error.shape[-2:], mode="area")
    weighted = (error * mask).flatten(1).sum(1)
    return weighted / (mask.flatten(1).sum(1) * error.shape[1]).clamp_min(_MASK_EPS)


class L1Loss(nn.Module):
    """Mean absolute difference per sample, on images in [-1, 1].

    Convention: see :mod:`navpose_core.losses`.
    """

    latent_weight: float = LATENT_WEIGHT_L1

    def forward(self, rendering: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        check_pair(rendering, target, mask)
        return masked_mean((rendering - target).abs(), mask)


class MSELoss(nn.Module):
    """Mean squared difference per sample, on images in [-1, 1].

    Convention: see :mod:`navpose_core.losses`.
    """

    latent_weight: float = LATENT_WEIGHT_MSE

    def forward(self, rendering: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        check_pair(rendering, target, mask)
        return masked_mean((rendering - target).pow(2), mask)


def _reflect_blur_matrix(n: int, window: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """(n, n) matrix M with ``M @ v`` = kornia's 1-D Gaussian (sigma 1.5, ``window`` taps) of v with reflect padding."""
    kernel = get_gaussian_kernel1d(window, 1.5, dtype=torch.float64).view(-1).tolist()
    r = window // 2
    m = torch.zeros(n, n, dtype=torch.float64)
    for i in range(n):
        for t, k in enumerate(kernel):
            j = abs(i + t - r)  # torch's 'reflect' (the edge sample not repeated)
            m[i, j if j < n else 2 * (n - 1) - j] += k
    return m.to(device=device, dtype=dtype)


_BLUR_MATRICES: dict[tuple, tuple[Tensor, Tensor]] = {}


def gaussian_ssim_map(a: Tensor, b: Tensor, window: int, max_val: float = 1.0, eps: float = 1e-12) -> Tensor:
    """``kornia.metrics.ssim(a, b, window, max_val)`` ('same', reflect padding) with the blur as two matrix products.

    The five moment maps are stacked and blurred at once, each axis a GEMM with the (H, H) / (W, W) matrix of the
    reflect-padded Gaussian, so the forward and backward are four GEMMs instead of kornia's ten depthwise
    convolutions and their padding; equal to kornia's map within float rounding (tests: 1e-5). Needs
    H, W > window // 2 (reflect padding); otherwise kornia's own function runs.
    """
    bsz, c, h, w = a.shape
    if min(h, w) <= window // 2 or not a.is_floating_point():
        return kornia_ssim(a, b, window, max_val=max_val, eps=eps)
    key = (h, w, window, a.dtype, a.device)
    if key not in _BLUR_MATRICES:
        with torch.inference_mode(False), torch.no_grad():
            _BLUR_MATRICES[key] = (_reflect_blur_matrix(h, window, a.dtype, a.device),
                                   _reflect_blur_matrix(w, window, a.dtype, a.device).t().contiguous())
    mh, mwt = _BLUR_MATRICES[key]
    moments = torch.stack([a, b, a * a, b * b, a * b])  # (5, B, C, H, W)
    blurred = torch.matmul(mh, (moments.view(-1, w) @ mwt).view(-1, h, w)).view(5, bsz, c, h, w)
    mu1, mu2, e11, e22, e12 = blurred.unbind(0)
    c1, c2 = (0.01 * max_val) ** 2, (0.03 * max_val) ** 2
    mu1_mu2, mu1_sq, mu2_sq = mu1 * mu2, mu1 * mu1, mu2 * mu2
    num = (2.0 * mu1_mu2 + c1) * (2.0 * (e12 - mu1_mu2) + c2)
    den = (mu1_sq + mu2_sq + c1) * ((e11 - mu1_sq) + (e22 - mu2_sq) + c2)
    return num / (den + eps)


class SSIML1Loss(nn.Module):
    """``ssim_weight * (1 - SSIM) / 2 + l1_weight * |x - y| / 2``, the weight-free default.

    Both terms are computed on the images mapped to [0, 1] (so each term lies in [0, 1]); SSIM is
    kornia's Gaussian-window SSIM (sigma 1.5, ``same`` padding) of side ``window`` (odd), computed by
    :func:`gaussian_ssim_map` (the same map, fewer kernels).

    Convention: see :mod:`navpose_core.losses`.
    """

    latent_weight: float = LATENT_WEIGHT_SSIM_L1

    def __init__(self, ssim_weight: float = 0.85, l1_weight: float = 0.15, window: int = 7) -> None:
        super().__init__()
        if ssim_weight < 0 or l1_weight < 0 or ssim_weight + l1_weight <= 0:
            raise ConfigError(
                f"SSIML1Loss weights must be >= 0 and not both 0, got ssim_weight={ssim_weight}, l1_weight={l1_weight}"
            )
        if window < 3 or window % 2 == 0:
            raise ConfigError(f"SSIML1Loss.window must be an odd integer >= 3, got {window}")
        self.ssim_weight = float(ssim_weight)
        self.l1_weight = float(l1_weight)
        self.window = int(window)

    def forward(self, rendering: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        check_pair(rendering, target, mask)
        a = (rendering + 1.0) * 0.5
        b = (target + 1.0) * 0.5
        total = torch.zeros(a.shape[0], dtype=a.dtype, device=a.device)
        if self.ssim_weight > 0:
            ssim_map = gaussian_ssim_map(a, b, self.window, max_val=1.0)
            total = total + self.ssim_weight * masked_mean((1.0 - ssim_map) * 0.5, mask)
        if self.l1_weight > 0:
            total = total + self.l1_weight * masked_mean((a - b).abs(), mask)
        return total


class PyramidSSIML1Loss(nn.Module):
    """SSIM+L1 (:class:`SSIML1Loss`) averaged over ``levels`` levels of a Gaussian pyramid.

    Level 0 is the image (blurred by a Gaussian of ``blur_sigma`` pixels first when ``blur_sigma`` > 0), each
    further level kornia's ``pyrdown`` of the previous one (5x5 Gaussian, half the side); the loss is the mean of
    the levels' SSIM+L1 values (a mask is area-resized to each level). Every level must keep a side of at least
    ``window + 1`` pixels (the SSIM window; 32 px images allow 3 levels with ``window=7``).

    Convention: see :mod:`navpose_core.losses`; ``blur_sigma`` in pixels of the input image.
    """

    latent_weight: float = LATENT_WEIGHT_SSIM_L1_VARIANTS

    def __init__(self, levels: int = 3, blur_sigma: float = 0.0, ssim_weight: float = 0.85, l1_weight: float = 0.15,
                 window: int = 7) -> None:
        super().__init__()
        if levels < 1:
            raise ConfigError(f"PyramidSSIML1Loss.levels must be >= 1, got {levels}")
        if not blur_sigma >= 0:
            raise ConfigError(f"PyramidSSIML1Loss.blur_sigma must be >= 0 (0 = no blur), got {blur_sigma}")
        self.levels = int(levels)
        self.blur_sigma = float(blur_sigma)
        self.base = SSIML1Loss(ssim_weight=ssim_weight, l1_weight=l1_weight, window=window)

    def forward(self, rendering: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        check_pair(rendering, target, mask)
        smallest = min(rendering.shape[-2:]) // 2 ** (self.levels - 1)
        if smallest < self.base.window + 1:
            raise ImageError(
                f"PyramidSSIML1Loss: {self.levels} levels of a {tuple(rendering.shape[-2:])} image leave {smallest} px, "
                f"less than the SSIM window {self.base.window} + 1; use fewer levels or a smaller window")
        a, b = rendering, target
        if self.blur_sigma > 0:
            k = 2 * math.ceil(3.0 * self.blur_sigma) + 1
            a = gaussian_blur2d(a, (k, k), (self.blur_sigma, self.blur_sigma), border_type="replicate")
            b = gaussian_blur2d(b, (k, k), (self.blur_sigma, self.blur_sigma), border_type="replicate")
        total = self.base(a, b, mask)
        for _ in range(1, self.levels):
            a, b = pyrdown(a, border_type="replicate"), pyrdown(b, border_type="replicate")
            m = None if mask is None else F.interpolate(mask.to(a.dtype), size=a.shape[-2:], mode="area")
            total = total + self.base(a, b, m)
        return total / self.levels


def soft_foreground(image: Tensor, threshold: float = 0.05, temperature: float = 0.02) -> Tensor:
    """(B, 1, H, W) soft silhouette of images on a white background: ``sigmoid((darkness - threshold) / temperature)``.

    Convention: ``image`` in [-1, 1] (white = 1); darkness = ``(1 - mean over channels) / 2`` in [0, 1]; a pixel
    ``threshold`` darker than white has foreground 0.5.
    """
    darkness = (1.0 - image.mean(1, keepdim=True)) * 0.5
    return torch.sigmoid((darkness - threshold) / temperature)


class SilhouetteSSIML1Loss(nn.Module):
    """SSIM+L1 plus ``silhouette_weight`` times a soft silhouette mismatch of both images.

    The foreground is :func:`soft_foreground` (not-white pixels, soft); the mismatch is
    ``sum |f_r - f_t| / sum (f_r + f_t)`` per sample (mask-weighted when a mask is given): in [0, 1], 0 for
    identical images, ``1 - Dice`` for binary silhouettes. It scores the object's outline, which an unseen instance's shape still matches
    when its texture and shading do not.

    Convention: see :mod:`navpose_core.losses`; the images' background is white (the voxel generators' and
    ``navpose data synth``'s).
    """

    latent_weight: float = LATENT_WEIGHT_SSIM_L1_VARIANTS

    def __init__(self, silhouette_weight: float = 0.5, threshold: float = 0.05, temperature: float = 0.02,
                 ssim_weight: float = 0.85, l1_weight: float = 0.15, window: int = 7) -> None:
        super().__init__()
        if not silhouette_weight >= 0:
            raise ConfigError(f"SilhouetteSSIML1Loss.silhouette_weight must be >= 0, got {silhouette_weight}")
        if not (0.0 < threshold < 1.0 and temperature > 0):
            raise ConfigError(f"SilhouetteSSIML1Loss needs 0 < threshold < 1 and temperature > 0, got {threshold}, "
                              f"{temperature}")
        self.silhouette_weight = float(silhouette_weight)
        self.threshold = float(threshold)
        self.temperature = float(temperature)
        self.base = SSIML1Loss(ssim_weight=ssim_weight, l1_weight=l1_weight, window=window)

    def forward(self, rendering: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        check_pair(rendering, target, mask)
        total = self.base(rendering, target, mask)
        if self.silhouette_weight > 0:
            fr = soft_foreground(rendering, self.threshold, self.temperature)
            ft = soft_foreground(target, self.threshold, self.temperature)
            w = torch.ones_like(fr) if mask is None else mask.to(fr.dtype)
            xor = ((fr - ft).abs() * w).flatten(1).sum(1)
            area = ((fr + ft) * w).flatten(1).sum(1)
            total = total + self.silhouette_weight * xor / area.clamp_min(_MASK_EPS)
        return total


# --------------------------------------------------------------------------------------------------
# VGG features with torchvision's key layout

VGG_CONFIGS: dict[str, tuple[int, ...]] = {
    "vgg16": (64, 64, 0, 128, 128, 0, 256, 256, 256, 0, 512, 512, 512, 0, 512, 512, 512, 0),
    "vgg19": (64, 64, 0, 128, 128, 0, 256, 256, 256, 256, 0, 512, 512, 512, 512, 0, 512, 512, 512, 512, 0),
}
"""Output channels per conv (0 = 2x2 max-pool), as torchvision's ``cfgs['D']`` / ``cfgs['E']``."""


def vgg_layer_names(arch: str) -> list[str]:
    """Names of ``features[i]`` in order: conv{b}_{k}, relu{b}_{k}, pool{b}."""
    if arch not in VGG_CONFIGS:
        raise ConfigError(f"unknown VGG architecture {arch!r}; choose one of {sorted(VGG_CONFIGS)}")
    names: list[str] = []
    block, k = 1, 1
    for channels in VGG_CONFIGS[arch]:
        if channels == 0:
            names.append(f"pool{block}")
            block, k = block + 1, 1
        else:
            names += [f"conv{block}_{k}", f"relu{block}_{k}"]
            k += 1
    return names


def build_vgg_features(arch: str, layer: str) -> nn.Sequential:
    """``features[0..i]`` of torchvision's VGG, ending at ``layer`` (e.g. ``conv3_3`` = before its ReLU).

    Convention: indices and parameter names match torchvision (``0.weight`` inside the Sequential,
    ``features.0.weight`` in a full VGG state dict).
    """
    names = vgg_layer_names(arch)
    if layer not in names:
        raise ConfigError(f"layer {layer!r} is not in {arch}; choose one of {names}")
    last = names.index(layer)
    modules: list[nn.Module] = []
    in_ch = 3
    for channels in VGG_CONFIGS[arch]:
        if channels == 0:
            modules.append(nn.MaxPool2d(kernel_size=2, stride=2))
        else:
            modules += [nn.Conv2d(in_ch, channels, kernel_size=3, padding=1), nn.ReLU(inplace=False)]
            in_ch = channels
        if len(modules) > last:
            break
    return nn.Sequential(*modules[: last + 1])


class PerceptualLoss(nn.Module):
    """MSE between frozen VGG features of rendering and target (Chen et al.'s GD loss by default).

    Args:
        weights_path: a ``torch.save``-d state dict of torchvision's VGG (``features.0.weight`` ...,
            classifier keys ignored) or of its ``features`` alone (``0.weight`` ...). Loaded with
            ``weights_only=True``. Nothing is ever downloaded.
        arch: ``"vgg16"`` or ``"vgg19"``.
        layer: the last feature layer, e.g. ``"conv3_3"`` (before its ReLU, Chen's choice) or
            ``"relu3_3"``.
        resize_to: optional side the images are bilinearly resized to before the network.

    Convention: images (B, 3, H, W) RGB in [-1, 1] -> ``(x + 1) / 2`` -> ImageNet mean/std; the loss
    is the per-sample mean of the squared feature difference (mask-weighted at feature resolution).
    """

    latent_weight: float = LATENT_WEIGHT_PERCEPTUAL

    def __init__(self, weights_path: str | os.PathLike[str], arch: str = "vgg19", layer: str = "conv3_3",
                 resize_to: int | None = None) -> None:
        super().__init__()
        self.arch = arch
        self.layer = layer
        self.resize_to = resize_to
        self.features = build_vgg_features(arch, layer)
        self._load(Path(weights_path))
        self.features.eval()
        for p in self.features.parameters():
            p.requires_grad_(False)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def _load(self, path: Path) -> None:
        expected = list(self.features.state_dict())
        if not path.is_file():
            raise CheckpointError(
                f"perceptual loss weights {str(path)!r} do not exist; give a torch.save-d torchvision {self.arch} "
                f"state dict (keys features.0.weight ...), or use the weight-free loss 'ssim_l1'"
            )
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
            raise CheckpointError(f"cannot read perceptual loss weights {str(path)!r}: {exc}") from exc
        if not isinstance(state, dict):
            raise CheckpointError(f"perceptual loss weights {str(path)!r} hold a {type(state).__name__}, not a state dict")
        prefix = "features." if any(str(k).startswith("features.") for k in state) else ""
        picked: dict[str, Tensor] = {}
        missing: list[str] = []
        for key in expected:
            full = prefix + key
            if full in state:
                picked[key] = state[full]
            else:
                missing.append("features." + key)
        if missing:
            raise CheckpointError(
                f"perceptual loss weights {str(path)!r} lack {len(missing)} key(s) {self.arch} needs up to "
                f"{self.layer}: {missing[:4]}{' ...' if len(missing) > 4 else ''}; expected torchvision's layout "
                "(features.0.weight, features.0.bias, ...)"
            )
        own = self.features.state_dict()
        for key, value in picked.items():
            if tuple(value.shape) != tuple(own[key].shape):
                raise CheckpointError(
                    f"perceptual loss weights {str(path)!r}: features.{key} has shape {tuple(value.shape)}, "
                    f"{self.arch} expects {tuple(own[key].shape)}; is the file of another architecture?"
                )
        self.features.load_state_dict({k: v.float() for k, v in picked.items()}, strict=True)

    def train(self, mode: bool = True) -> "PerceptualLoss":
        super().train(mode)
        self.features.eval()  # frozen: always inference behaviour
        return self

    def extract(self, image: Tensor) -> Tensor:
        """VGG features of (B, 3, H, W) images in [-1, 1]."""
        if image.shape[1] != 3:
            raise ImageError(f"PerceptualLoss needs 3-channel RGB images, got {image.shape[1]} channels")
        x = (image + 1.0) * 0.5
        if self.resize_to is not None and x.shape[-1] != self.resize_to:
            x = F.interpolate(x, size=(self.resize_to, self.resize_to), mode="bilinear", align_corners=False)
        x = (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)
        return self.features(x)

    def forward(self, rendering: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        check_pair(rendering, target, mask)
        n = rendering.shape[0]
        feats = self.extract(torch.cat([rendering, target], dim=0))
        return masked_mean((feats[:n] - feats[n:]).pow(2), mask)


LOSSES: dict[str, type[nn.Module]] = {
    "ssim_l1": SSIML1Loss,
    "ssim_l1_pyramid": PyramidSSIML1Loss,
    "ssim_l1_silhouette": SilhouetteSSIML1Loss,
    "l1": L1Loss,
    "mse": MSELoss,
    "perceptual": PerceptualLoss,
}
DEFAULT_LOSS = "ssim_l1"


def default_latent_weight(name: str = DEFAULT_LOSS) -> float:
    """The default z-prior weight of gradient descent next to the loss ``name`` (its class's ``latent_weight``)."""
    if name not in LOSSES:
        raise ConfigError(f"unknown image loss {name!r}; choose one of {sorted(LOSSES)}")
    return float(getattr(LOSSES[name], "latent_weight"))


def loss_by_name(name: str = DEFAULT_LOSS, **kwargs: object) -> nn.Module:
    """Build an image loss by its registry name (``ssim_l1`` default, ``ssim_l1_pyramid``,
    ``ssim_l1_silhouette``, ``l1``, ``mse``, ``perceptual``).

    ``kwargs`` go to the loss's constructor (``perceptual`` needs ``weights_path``).
    """
    if name not in LOSSES:
        raise ConfigError(f"unknown image loss {name!r}; choose one of {sorted(LOSSES)}")
    try:
        return LOSSES[name](**kwargs)
    except TypeError as exc:
        raise ConfigError(f"image loss {name!r}: bad options {sorted(kwargs)}: {exc}") from exc
