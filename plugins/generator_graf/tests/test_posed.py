"""Posed (auto-decoder) training at toy size: the loss falls, a seed reproduces it, resume == uninterrupted, the fitted
prior folded into the network renders the same images, the camera check, and the bounding-sphere ray sampling."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from navpose_core.errors import CheckpointError, ConfigError
from navpose_core.state import NavState
from navpose_graf.config import GrafConfig, preset
from navpose_graf.generator import GrafGenerator
from navpose_graf.nerf import ConditionalNeRF
from navpose_graf.rendering import RenderOptions, render_rays, sphere_interval
from navpose_graf.train_gan import train
from navpose_graf.train_posed import PosedConfig, PosedTrainer, load_posed_views

TINY_POSED = PosedConfig(images_per_step=2, rays_per_image=16, lr=5e-3, code_lr=5e-3, val_views=1)


@pytest.fixture(scope="module")
def car_data(tmp_path_factory):
    """4 procedural cars x 4 centred views at 8 px (`navpose data synth --purpose generator`)."""
    from navpose_core.data.synth import SynthConfig, synthesize

    out = tmp_path_factory.mktemp("posed") / "car8"
    return synthesize(SynthConfig(category="car", out=out, instances=4, views=4, size=8, split=(0.5, 0.25, 0.25),
                                  supersample=1), progress=False)


@pytest.fixture
def toy_config() -> GrafConfig:
    """The car preset's camera and bounds with a tiny network (3 x 32, 8 samples, z 4 + 4) at 8 px."""
    return replace(preset("car"), netdepth=3, netwidth=32, skips=(1,), multires=3, multires_views=2, dim_shape=4,
                   dim_appearance=4, image_size=8, n_samples=8, chunk=64)


def _losses(trainer: PosedTrainer, data, n: int) -> list[float]:
    index = (~data.val).nonzero().squeeze(1)
    return [trainer.step(data, index)["loss"] for _ in range(n)]


def test_posed_recipe_lowers_the_loss_and_is_reproducible(car_data, toy_config):
    data = load_posed_views(car_data, 8, "train", 1, toy_config)
    assert data.images.shape == (8, 3, 8, 8) and int(data.val.sum()) == 2 and len(data.instances) == 2
    runs = []
    for _ in range(2):
        trainer = PosedTrainer(toy_config, TINY_POSED, len(data.instances), steps=60, seed=3)
        runs.append((_losses(trainer, data, 60), trainer.codes.detach().clone()))
    losses, codes = runs[0]
    assert sum(losses[-10:]) / 10 < 0.7 * sum(losses[:10]) / 10
    assert runs[1][0] == losses and torch.equal(runs[1][1], codes)  # same seed, same run


def test_resume_continues_exactly_and_the_folded_prior_renders_the_codes(tmp_path, car_data, toy_config):
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    train(str(car_data), str(a), objective="posed", model=toy_config, posed=TINY_POSED, steps=12, checkpoint_every=6,
          progress=False)
    train(str(car_data), str(b), objective="posed", model=toy_config, posed=TINY_POSED, steps=6, progress=False)
    assert torch.load(b, weights_only=True)["it"] == 6
    train(str(car_data), str(b), objective="posed", model=toy_config, posed=TINY_POSED, steps=12, progress=False)
    sa, sb = torch.load(a, weights_only=True), torch.load(b, weights_only=True)
    assert sb["it"] == 12 and sa["objective"] == "posed"
    assert all(torch.equal(sa["posed"]["net"][k], sb["posed"]["net"][k]) for k in sa["posed"]["net"])
    assert torch.equal(sa["posed"]["codes"], sb["posed"]["codes"])
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]

    # the shipped network reads whitened codes z' (N(0, I) prior) and renders what the raw network renders from z
    data = load_posed_views(car_data, 8, "train", 1, toy_config)
    trainer = PosedTrainer(toy_config, TINY_POSED, len(data.instances), steps=12)
    trainer.load_checkpoint_dict(sa, "a")
    idx = torch.arange(data.images.shape[0])
    expected = trainer.render_views(data, idx)
    white = sa["code_prior"]["codes_whitened"]
    assert white.shape == (2, toy_config.latent_dim)
    gen = GrafGenerator(str(a))
    state = NavState(torch.stack([data.azimuth, data.elevation, torch.zeros(len(idx))], 1),
                     torch.tensor([[0.0, 0.0, 1.0]]).expand(len(idx), 3), white[data.code])
    with torch.no_grad():
        got = (gen.render(state) + 1) / 2
    assert torch.allclose(got, expected, atol=1e-4)

    # a different architecture is refused on resume, and GAN fine-tuning can start from the posed field
    with pytest.raises(CheckpointError, match="netwidth: checkpoint has 32, requested 16"):
        train(str(car_data), str(a), objective="posed", model=replace(toy_config, netwidth=16), posed=TINY_POSED,
              steps=13, progress=False)
    from navpose_graf.train_gan import GanConfig

    gan_out = tmp_path / "gan.pt"
    train(str(car_data), str(gan_out), objective="gan", layout="navpose", model=toy_config, init=str(a),
          gan=GanConfig(batch_size=2, patch_size=8, ndf=4), steps=1, progress=False)
    assert torch.load(gan_out, weights_only=True)["it"] == 1


def test_camera_mismatch_and_bad_objective_are_refused(car_data, toy_config):
    with pytest.raises(ConfigError, match="radius 2.5 vs the data's distance 1.25"):
        load_posed_views(car_data, 8, "train", 0, replace(toy_config, radius=2.5, near=1.8, far=3.2))
    with pytest.raises(ConfigError, match="centred_principal"):
        load_posed_views(car_data, 8, "train", 0, replace(toy_config, centred_principal=False))
    with pytest.raises(ConfigError, match="unknown --objective"):
        train(str(car_data), "x.pt", objective="glo", model=toy_config)


def test_bounding_sphere_sampling():
    o = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0], [0.0, 2.0, 2.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.2, -1.0], [0.0, 0.0, -1.0]])
    t_in, t_out = sphere_interval(o, d, 0.5, 0.1, 10.0)
    assert t_in[0].item() == pytest.approx(1.5) and t_out[0].item() == pytest.approx(2.5)
    assert t_out[1] > t_in[1] and t_out[2] <= t_in[2]  # the third ray misses the sphere
    cfg = GrafConfig(netdepth=2, netwidth=16, skips=(), multires=2, multires_views=1, dim_shape=2, dim_appearance=2,
                     n_samples=8, radius=2.0, near=0.1, far=10.0, bound_radius=0.5)
    torch.manual_seed(0)
    net = ConditionalNeRF(cfg)
    z = torch.zeros(3, 4, requires_grad=True)
    opts = RenderOptions(near=0.1, far=10.0, n_samples=8, white_bkgd=True, chunk=2, bound_radius=0.5)
    out = render_rays(net, o, d, z, opts)
    assert torch.equal(out.rgb[2], torch.ones(3)) and out.acc[2] == 0  # a miss is the white background
    assert torch.isfinite(out.rgb).all() and (out.acc[:2] > 0).all()
    out.rgb.sum().backward()
    assert z.grad is not None and torch.isfinite(z.grad).all() and (z.grad[2] == 0).all()


def test_encoder_learns_the_real_views_codes(tmp_path, car_data, toy_config):
    """Real-view encoder training: the training views labelled with the posed checkpoint's learned codes (code
    regression plus the photometric term through the fixed field); the loss falls, the stored record says so, and a
    checkpoint without learned codes is refused."""
    from navpose_graf.encoder import ConvEncoder, EncoderConfig
    from navpose_graf.train_encoder import fit_encoder, load_real_views, train_encoder

    posed = tmp_path / "posed.pt"
    train(str(car_data), str(posed), objective="posed", model=toy_config, posed=TINY_POSED, steps=6, progress=False)
    stored = torch.load(posed, weights_only=True)
    real = load_real_views(stored, str(car_data), 8, toy_config, heldout_views=1)
    assert real.images.shape == (8, 3, 8, 8) and real.images.min() >= -1 and int(real.heldout.sum()) == 2
    assert torch.equal(real.codes[0], stored["code_prior"]["codes_whitened"][0])
    gen = GrafGenerator(str(posed), grad_checkpoint=False)
    enc = ConvEncoder(EncoderConfig(image_size=8, latent_dim=gen.latent_dim, width=8))
    torch.manual_seed(0)
    res = fit_encoder(gen, enc, steps=40, batch_size=4, lr=3e-3, progress=False, real=real, real_fraction=1.0,
                      photo_weight=1.0, photo_rays=8)
    assert res.final_loss < 0.9 * res.first_loss and res.real_heldout_loss is not None
    assert math.isnan(res.heldout_loss)  # real views only: no simulator pool rendered
    out = train_encoder(str(posed), out=str(tmp_path / "enc.pt"), steps=2, batch_size=4, pool_size=4, width=4,
                        data=str(car_data), real_fraction=0.5, heldout_views=1, photo_weight=1.0, photo_rays=8,
                        progress=False)
    info = torch.load(out, weights_only=True)["encoder_info"]
    assert info["real_fraction"] == 0.5 and info["data"] == str(car_data) and math.isfinite(info["real_heldout_loss"])
    no_codes = {k: v for k, v in stored.items() if k != "code_prior"}
    with pytest.raises(CheckpointError, match="no learned codes"):
        load_real_views(no_codes, str(car_data), 8, toy_config)
    with pytest.raises(ConfigError, match="needs real views"):
        fit_encoder(gen, enc, steps=1, real=None, real_fraction=0.5, progress=False)


def test_a_mesh_category_s_pose_ranges_reach_the_trained_field_s_prior(tmp_path, car_data, toy_config):
    """A dataset whose meta.json records pose ranges (``navpose data synth --meshes``) gives the trained GRAF field
    that prior (as the voxel generator does); without them the config's GRAF prior stays."""
    import json
    import shutil

    from navpose_core.data.pose_ranges import PoseRanges, prior_from_meta

    data = tmp_path / "kettle"
    shutil.copytree(car_data, data)
    meta = json.loads((data / "meta.json").read_text())
    ranges = PoseRanges(azimuth=(-60.0, 60.0), elevation=(10.0, 40.0), inplane=(-5.0, 5.0), shift=(-0.1, 0.1),
                        scale=(0.9, 1.1))
    meta.update(pose_ranges=ranges.to_dict(), symmetric=False)
    (data / "meta.json").write_text(json.dumps(meta))
    out = tmp_path / "kettle.pt"
    train(str(data), str(out), objective="posed", model=toy_config, posed=TINY_POSED, steps=2, progress=False)
    prior = GrafGenerator(checkpoint=str(out)).prior()
    expected = prior_from_meta({"pose_ranges": ranges.to_dict(), "symmetric": False})
    assert prior.limits == expected.limits and prior.initial == expected.initial
    assert not prior.periodic_azimuth
    assert GrafGenerator(checkpoint=str(out)).category == meta["category"]
    plain = tmp_path / "car.pt"
    train(str(car_data), str(plain), objective="posed", model=toy_config, posed=TINY_POSED, steps=2, progress=False)
    assert GrafGenerator(checkpoint=str(plain)).prior().limits != expected.limits
