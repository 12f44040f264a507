"""GAN training (one step, resume, config refusal), datasets, patch sampler and encoder training."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from navpose_core.errors import CheckpointError, DatasetError
from navpose_graf.config import GrafConfig
from navpose_graf.data import ImageFolderDataset
from navpose_graf.discriminator import PatchDiscriminator
from navpose_graf.encoder import ConvEncoder, EncoderConfig
from navpose_graf.generator import GrafGenerator
from navpose_graf.patches import PatchSampler
from navpose_graf.train_encoder import fit_encoder, train_encoder
from navpose_graf.train_gan import GanConfig, GrafGAN, sample_poses, train

TINY_GAN = GanConfig(batch_size=2, patch_size=8, ndf=4, ema_beta=0.5)


def _write_images(folder, n=4, size=20, rgba=False):
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        img = np.full((size, size + 4, 4 if rgba else 3), 255, np.uint8)
        cv2.circle(img, (size // 2, size // 2), size // 4, tuple(int(c) for c in rng.integers(0, 255, img.shape[2])), -1)
        cv2.imwrite(str(folder / f"im{i}.png"), img)
    return folder


def test_discriminator_matches_graf_layout():
    d = PatchDiscriminator(32, 64)
    keys = {k: tuple(v.shape) for k, v in d.state_dict().items()}
    assert keys["main.0.weight_orig"] == (128, 3, 4, 4) and keys["main.3.weight_orig"] == (256, 128, 4, 4)
    assert keys["main.6.weight_orig"] == (512, 256, 4, 4) and keys["main.9.weight_orig"] == (1, 512, 4, 4)
    assert not any(k.endswith("bias") for k in keys)
    assert d(torch.zeros(2, 3, 32, 32)).shape == (2, 1)


def test_patch_sampler_anneals_and_stays_inside():
    s = PatchSampler(patch_size=8)
    assert s.current_min_scale(0) == 0.9
    assert s.current_min_scale(200_000) == 0.25
    g = s.sample(64, 0, torch.Generator().manual_seed(0))
    assert g.shape == (64, 8, 8, 2) and g.abs().max() <= 1.0 + 1e-6
    extent = g[:, -1, -1, 0] - g[:, 0, 0, 0]
    assert extent.min() >= 2 * 0.9 - 1e-5


def test_poses_come_from_the_configured_distribution():
    cfg = GrafConfig()
    az, el = sample_poses(cfg, 2000, torch.Generator().manual_seed(0))
    lo, hi = cfg.elevation_range()
    assert el.min() >= lo - 1e-6 and el.max() <= hi + 1e-6
    # uniform on the sphere: sin(elevation) is uniform, so its mean is the interval's midpoint
    assert torch.sin(el).mean().item() == pytest.approx(0.5 * (np.sin(lo) + 1.0), abs=0.02)


def test_one_gan_step_changes_generator_discriminator_and_ema(tiny_config):
    torch.manual_seed(0)
    m = GrafGAN(tiny_config, TINY_GAN)
    g0 = [p.detach().clone() for p in m.generator.parameters()]
    d0 = [p.detach().clone() for p in m.discriminator.parameters()]
    e0 = [p.detach().clone() for p in m.generator_test.parameters()]
    opt_g, opt_d = m.configure_optimizers()[0]

    class _Opt:  # minimal stand-ins for Lightning's wrappers, so the step runs without a Trainer
        def __init__(self, o):
            self.o = o

        def zero_grad(self):
            self.o.zero_grad()

        def step(self):
            self.o.step()

    m.optimizers = lambda: (_Opt(opt_g), _Opt(opt_d))  # type: ignore[method-assign]
    m.lr_schedulers = lambda: []  # type: ignore[method-assign]
    m.manual_backward = lambda loss: loss.backward()  # type: ignore[method-assign]
    m.log_dict = lambda *a, **k: None  # type: ignore[method-assign]
    m.training_step(torch.rand(2, 3, tiny_config.image_size, tiny_config.image_size) * 2 - 1, 0)
    assert m.iteration == 1
    assert any(not torch.equal(a, b) for a, b in zip(g0, m.generator.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(d0, m.discriminator.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(e0, m.generator_test.parameters()))


def test_train_resume_and_config_refusal(tmp_path, tiny_config):
    data = _write_images(tmp_path / "carla", n=4, rgba=True)
    out = tmp_path / "g.pt"
    train(str(data), str(out), model=tiny_config, gan=TINY_GAN, steps=2, checkpoint_every=1, progress=False)
    saved = torch.load(out, weights_only=True)
    assert saved["it"] == 2 and saved["config"] == tiny_config.to_dict() and "g_optimizer" in saved
    train(str(data), str(out), model=tiny_config, gan=TINY_GAN, steps=3, progress=False)
    assert torch.load(out, weights_only=True)["it"] == 3
    other = GrafConfig.from_dict({**tiny_config.to_dict(), "netwidth": 16})
    with pytest.raises(CheckpointError, match="netwidth: checkpoint has 32, requested 16"):
        train(str(data), str(out), model=other, gan=TINY_GAN, steps=4, progress=False)
    # trained at 8 px, renders at any size
    gen = GrafGenerator(str(out), image_size=12)
    assert gen.render(gen.prior().sample(1, gen.latent_dim)).shape == (1, 3, 12, 12)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # atomic writes leave no temp files


def test_image_layouts(tmp_path):
    carla = ImageFolderDataset(_write_images(tmp_path / "c", n=3, rgba=True), "carla", image_size=16)
    assert len(carla) == 3 and carla[0].shape == (3, 16, 16) and carla[0].min() >= -1 and carla[0].max() <= 1
    assert carla[0][:, 0, 0].tolist() == [1.0, 1.0, 1.0]  # transparent corner -> white
    celeb = _write_images(tmp_path / "celeb", n=2, size=30)
    cv2.imwrite(str(celeb / "x.jpg"), np.zeros((40, 30, 3), np.uint8))
    assert len(ImageFolderDataset(celeb, "celeba", image_size=8, crop=20)) == 3
    with pytest.raises(DatasetError, match="no training images"):
        ImageFolderDataset(tmp_path / "c", "celeba", image_size=8, limit=0)
    with pytest.raises(DatasetError, match="unknown image layout"):
        ImageFolderDataset(tmp_path / "c", "voc")
    # navpose dataset format: images of the chosen split only
    root = tmp_path / "nav"
    (root / "images").mkdir(parents=True)
    recs = []
    for inst in (0, 1):
        cv2.imwrite(str(root / "images" / f"{inst}.png"), np.full((16, 16, 3), 40 * inst, np.uint8))
        recs.append({"image": f"images/{inst}.png", "mask": f"masks/{inst}.png", "instance": inst, "view": 0,
                     "state": [0.0] * 5 + [1.0], "R": np.eye(3).tolist(), "t": [0.0, 0.0, 1.0]})
    (root / "records.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    (root / "meta.json").write_text(json.dumps({"format": "navpose-dataset", "version": 1, "category": "car",
                                                "image_size": 16, "splits": {"train": [1], "val": [], "test": [0]}}))
    (root / "COMPLETE").write_text("")
    nav = ImageFolderDataset(root, "navpose", image_size=16, split="train")
    assert len(nav) == 1 and nav[0].mean().item() == pytest.approx(40 / 127.5 - 1, abs=1e-6)


def test_encoder_training_reduces_loss_and_is_stored(tmp_path, tiny_checkpoint):
    gen = GrafGenerator(str(tiny_checkpoint))
    enc = ConvEncoder(EncoderConfig(image_size=8, latent_dim=gen.latent_dim, width=8))
    torch.manual_seed(0)
    res = fit_encoder(gen, enc, steps=40, batch_size=16, lr=3e-3, pool_size=16, progress=False)  # fits 16 codes
    assert res.final_loss < 0.95 * res.first_loss and hasattr(gen, "encode")  # seeded: deterministic
    out = train_encoder(str(tiny_checkpoint), out=str(tmp_path / "with_enc.pt"), steps=2, batch_size=4, pool_size=8,
                        width=4, progress=False)
    loaded = GrafGenerator(str(out))
    z = loaded.encode(loaded.render(loaded.prior().sample(2, loaded.latent_dim)))
    assert z.shape == (2, loaded.latent_dim)
