"""Image losses: shapes, zero at identity, gradients, masks, the perceptual loss's weights file."""

from __future__ import annotations

import pytest
import torch

from navpose_core.errors import CheckpointError, ConfigError, ImageError
from navpose_core.losses import (
    ImageLoss,
    L1Loss,
    MSELoss,
    PerceptualLoss,
    PyramidSSIML1Loss,
    SilhouetteSSIML1Loss,
    SSIML1Loss,
    build_vgg_features,
    loss_by_name,
    soft_foreground,
    vgg_layer_names,
)
from navpose_core.descent import GDConfig, build_loss
from navpose_core.state import NavState
from navpose_core.testing.tiny_generator import TinyGenerator


def _vgg_file(tmp_path, arch: str = "vgg19", with_classifier: bool = True):
    torch.manual_seed(0)
    feats = build_vgg_features(arch, vgg_layer_names(arch)[-1])
    for m in feats:
        if isinstance(m, torch.nn.Conv2d):  # ImageNet-trained VGG keeps activations O(1); so does He init
            torch.nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
    state = {f"features.{k}": v for k, v in feats.state_dict().items()}
    if with_classifier:
        state["classifier.0.weight"] = torch.zeros(2, 2)
    path = tmp_path / f"{arch}.pth"
    torch.save(state, path)
    return path


def _images(b: int = 3, size: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    gen = TinyGenerator(image_size=size)
    prior = gen.prior()
    g = torch.Generator().manual_seed(0)
    return gen.render(prior.sample(b, gen.latent_dim, generator=g)), gen.render(prior.sample(b, gen.latent_dim, generator=g))


@pytest.fixture
def losses(tmp_path) -> dict[str, torch.nn.Module]:
    return {"ssim_l1": SSIML1Loss(), "l1": L1Loss(), "mse": MSELoss(),
            "perceptual": PerceptualLoss(_vgg_file(tmp_path)),
            "ssim_l1_pyramid": PyramidSSIML1Loss(), "ssim_l1_blur": PyramidSSIML1Loss(levels=1, blur_sigma=1.0),
            "ssim_l1_silhouette": SilhouetteSSIML1Loss()}


def test_shapes_zero_at_identity_positive_elsewhere(losses) -> None:
    a, b = _images()
    for name, loss in losses.items():
        assert isinstance(loss, ImageLoss)
        same = loss(a, a)
        diff = loss(a, b)
        assert same.shape == (3,) and diff.shape == (3,), name
        assert same.abs().max() < 1e-5, name
        assert (diff > 1e-4).all(), name


def test_gradients_reach_the_state(losses) -> None:
    gen = TinyGenerator(image_size=32)
    prior = gen.prior()
    goal = prior.sample(2, gen.latent_dim, generator=torch.Generator().manual_seed(1))
    target = gen.render(goal)
    start = prior.initial_state(2, gen.latent_dim)
    for name, loss in losses.items():
        rot = start.rotation.clone().requires_grad_(True)
        state = NavState(rot, start.translation, start.latent)
        loss(gen.render(state), target).sum().backward()
        assert rot.grad is not None and rot.grad.abs().sum() > 0, name
        assert torch.isfinite(rot.grad).all(), name


def test_loss_decreases_towards_the_goal() -> None:
    """A pose landscape check: the default loss grows with the azimuth offset from the goal."""
    gen = TinyGenerator(image_size=32)
    goal = gen.prior().initial_state(1, gen.latent_dim)
    target = gen.render(goal)
    values = []
    for offset in (0.0, 0.2, 0.5, 1.0):
        s = NavState(goal.rotation + torch.tensor([[offset, 0.0, 0.0]]), goal.translation, goal.latent)
        values.append(float(SSIML1Loss()(gen.render(s), target)))
    assert values == sorted(values) and values[0] < 1e-6


def test_masks(losses) -> None:
    a, b = _images(2)
    mask = torch.zeros(2, 1, 32, 32)
    mask[:, :, 8:24, 8:24] = 1.0
    b_outside = a.clone()
    b_outside[:, :, :4] = b[:, :, :4]  # differences only outside the mask
    for name, loss in losses.items():
        if name.startswith("ssim_l1") or name == "perceptual":
            continue  # their receptive fields (SSIM window, pyramid, VGG) reach across the mask border
        assert loss(a, b_outside, mask).abs().max() < 1e-6, name
        assert (loss(a, b_outside) > 0).all(), name
    for name, loss in losses.items():
        full = loss(a, b, torch.ones(2, 1, 32, 32))
        torch.testing.assert_close(full, loss(a, b), atol=1e-5, rtol=1e-4, msg=name)
        assert loss(a, b, mask).shape == (2,)


def test_chen_perceptual_layout_and_normalisation(tmp_path) -> None:
    names = vgg_layer_names("vgg19")
    assert names[14] == "conv3_3" and names[15] == "relu3_3" and len(names) == 37
    assert vgg_layer_names("vgg16")[-1] == "pool5" and len(vgg_layer_names("vgg16")) == 31
    loss = PerceptualLoss(_vgg_file(tmp_path))
    assert len(loss.features) == 15 and isinstance(loss.features[14], torch.nn.Conv2d)
    a, b = _images(2)
    with torch.no_grad():
        x = ((a + 1) / 2 - torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)) / torch.tensor(
            [0.229, 0.224, 0.225]).view(1, 3, 1, 1)
        y = ((b + 1) / 2 - torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)) / torch.tensor(
            [0.229, 0.224, 0.225]).view(1, 3, 1, 1)
        expected = (loss.features(x) - loss.features(y)).pow(2).flatten(1).mean(1)
    torch.testing.assert_close(loss(a, b), expected)
    assert not any(p.requires_grad for p in loss.parameters())
    loss.train()
    assert not loss.features.training
    # vgg16 at relu2_2 from a features-only file (no "features." prefix)
    feats = build_vgg_features("vgg16", "pool5")
    path = tmp_path / "bare.pth"
    torch.save(feats.state_dict(), path)
    assert PerceptualLoss(path, arch="vgg16", layer="relu2_2")(a, b).shape == (2,)


def test_perceptual_weights_errors(tmp_path) -> None:
    with pytest.raises(CheckpointError, match="do not exist"):
        PerceptualLoss(tmp_path / "missing.pth")
    small = build_vgg_features("vgg19", "relu1_2")
    torch.save({f"features.{k}": v for k, v in small.state_dict().items()}, tmp_path / "small.pth")
    with pytest.raises(CheckpointError, match="features.5.weight"):
        PerceptualLoss(tmp_path / "small.pth")
    wrong = {f"features.{k}": torch.zeros(1) for k in build_vgg_features("vgg19", "conv3_3").state_dict()}
    torch.save(wrong, tmp_path / "wrong.pth")
    with pytest.raises(CheckpointError, match="expects"):
        PerceptualLoss(tmp_path / "wrong.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        PerceptualLoss(tmp_path / "junk.pth")
    with pytest.raises(ConfigError, match="conv3_3"):
        PerceptualLoss(_vgg_file(tmp_path), layer="conv9_9")


def test_registry_and_bad_inputs(tmp_path) -> None:
    assert isinstance(loss_by_name(), SSIML1Loss)
    assert isinstance(loss_by_name("l1"), L1Loss) and isinstance(loss_by_name("mse"), MSELoss)
    assert isinstance(loss_by_name("perceptual", weights_path=_vgg_file(tmp_path)), PerceptualLoss)
    assert loss_by_name("ssim_l1", window=5).window == 5
    with pytest.raises(ConfigError, match="ssim_l1"):
        loss_by_name("lpips")
    with pytest.raises(ConfigError, match="bad options"):
        loss_by_name("l1", weight=2)
    with pytest.raises(ConfigError):
        SSIML1Loss(window=4)
    with pytest.raises(ConfigError):
        SSIML1Loss(ssim_weight=0, l1_weight=0)
    a, _ = _images(2)
    with pytest.raises(ImageError, match="same shape"):
        L1Loss()(a, a[:, :, :16])
    with pytest.raises(ImageError, match="mask"):
        L1Loss()(a, a, torch.ones(2, 32, 32))
    with pytest.raises(ImageError, match=r"\(B, C, H, W\)"):
        MSELoss()(a[0], a[0])


def test_pyramid_and_silhouette_losses() -> None:
    """The SSIM+L1 variants: selectable by name (and by GD), 0 at identical images, finite translation gradients, the
    silhouette term alone sees a shifted outline and ignores a colour change inside it, bad options are refused."""
    a, b = _images(2)
    pyr = loss_by_name("ssim_l1_pyramid", levels=2, blur_sigma=0.5)
    sil = loss_by_name("ssim_l1_silhouette", silhouette_weight=1.0)
    assert isinstance(pyr, PyramidSSIML1Loss) and pyr.levels == 2 and pyr.blur_sigma == 0.5
    assert isinstance(sil, SilhouetteSSIML1Loss) and sil.silhouette_weight == 1.0
    assert isinstance(build_loss(GDConfig(loss="ssim_l1_pyramid", loss_options={"levels": 3})), PyramidSSIML1Loss)
    assert isinstance(build_loss(GDConfig(loss="ssim_l1_silhouette")), SilhouetteSSIML1Loss)
    for loss in (pyr, sil):
        assert loss(a, a).abs().max() < 1e-6
        assert (loss(a, b) > 1e-4).all()
    # one pyramid level without blur is SSIM+L1 itself
    torch.testing.assert_close(PyramidSSIML1Loss(levels=1)(a, b), SSIML1Loss()(a, b))
    # the silhouette term alone: a darker object of the same outline costs ~0, a shifted one does not
    only = SilhouetteSSIML1Loss(silhouette_weight=1.0, ssim_weight=0.0, l1_weight=1e-12)
    fg = soft_foreground(a) > 0.99
    darker = torch.where(fg, a - 0.3, a)
    assert only(a, darker).max() < 0.05
    assert (only(a, torch.roll(a, 3, dims=-1)) > 0.1).all()
    gen = TinyGenerator(image_size=32)
    prior = gen.prior()
    goal = prior.sample(2, gen.latent_dim, generator=torch.Generator().manual_seed(1))
    target = gen.render(goal)
    start = prior.initial_state(2, gen.latent_dim)
    for loss in (pyr, sil, only):
        tr = start.translation.clone().requires_grad_(True)
        loss(gen.render(NavState(goal.rotation, tr, goal.latent)), target).sum().backward()
        assert tr.grad is not None and torch.isfinite(tr.grad).all() and tr.grad.abs().sum() > 0
    with pytest.raises(ImageError, match="fewer levels"):
        PyramidSSIML1Loss(levels=4)(a, b)
    with pytest.raises(ConfigError, match="levels"):
        loss_by_name("ssim_l1_pyramid", levels=0)
    with pytest.raises(ConfigError, match="silhouette_weight"):
        SilhouetteSSIML1Loss(silhouette_weight=-1.0)
    with pytest.raises(ConfigError, match="bad options"):
        loss_by_name("ssim_l1_silhouette", sigma=1.0)



@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape,window", [((4, 3, 32, 32), 7), ((2, 1, 9, 13), 7), ((3, 2, 16, 12), 11), ((1, 3, 4, 5), 3)])
def test_gaussian_ssim_map_is_kornias(shape, window, dtype) -> None:
    """The GEMM-blurred SSIM map and its gradients equal kornia's ssim (reflect padding, sigma 1.5) within 1e-5.

    On images with flat regions (a white background) float32 SSIM is ill-conditioned (E[x^2] - mu^2 cancels):
    there kornia's own float32 map is ~5e-4 from the float64 one, so the check is accuracy against float64:
    no worse than kornia's (with a margin for rounding).
    """
    from kornia.metrics import ssim as kornia_ssim

    from navpose_core.losses import gaussian_ssim_map

    g = torch.Generator().manual_seed(1)
    a = torch.rand(shape, generator=g, dtype=dtype)
    b = (a + 0.3 * torch.randn(shape, generator=g, dtype=dtype)).clamp(0, 1)
    w = torch.rand(shape, generator=g, dtype=dtype)
    a1, b1 = a.clone().requires_grad_(True), b.clone().requires_grad_(True)
    a2, b2 = a.clone().requires_grad_(True), b.clone().requires_grad_(True)
    ours, ref = gaussian_ssim_map(a1, b1, window), kornia_ssim(a2, b2, window, max_val=1.0)
    assert ours.shape == ref.shape
    assert float((ours - ref).abs().max()) < 1e-5
    (ours * w).sum().backward()
    (ref * w).sum().backward()
    for x, y in ((a1.grad, a2.grad), (b1.grad, b2.grad)):
        assert float((x - y).abs().max()) < 1e-5 * max(1.0, float(y.abs().max()))
    with torch.no_grad():  # kornia's no-grad CPU path as well
        assert float((gaussian_ssim_map(a, b, window) - kornia_ssim(a, b, window)).abs().max()) < 1e-5
        # flat regions: white background with a smooth blob, the target shifted
        yy, xx = torch.meshgrid(torch.linspace(-1, 1, shape[2], dtype=dtype), torch.linspace(-1, 1, shape[3], dtype=dtype),
                                indexing="ij")
        blob = (1 - 0.8 * torch.exp(-(xx ** 2 + yy ** 2) / 0.2)).expand(shape)
        other = (1 - 0.8 * torch.exp(-((xx - 0.2) ** 2 + yy ** 2) / 0.2)).expand(shape)
        truth = kornia_ssim(blob.double(), other.double(), window)
        err_ours = float((gaussian_ssim_map(blob, other, window) - truth).abs().max())
        err_kornia = float((kornia_ssim(blob, other, window) - truth).abs().max())
        assert err_ours <= 1.5 * err_kornia + 1e-6
    loss = SSIML1Loss(window=window)
    assert loss(a * 2 - 1, b * 2 - 1).shape == (shape[0],)
