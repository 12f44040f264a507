"""Imitation training on a mix of generator images and rendered training instances, and the colour augmentation."""

from __future__ import annotations

import lightning as L
import pytest
import torch

from navpose_core.data.augment import make_colour_augmentation
from navpose_core.data.rendered_targets import load_rendered_targets
from navpose_core.data.synth import SynthConfig, synthesize
from navpose_core.errors import CheckpointError, ConfigError
from navpose_core.policies.imitation import DAggerPolicy
from navpose_core.testing import TinyGenerator


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    out = tmp_path_factory.mktemp("renders") / "mug"
    synthesize(SynthConfig(category="mug", out=out, instances=3, views=4, size=32, seed=0, split=(1.0, 0.0, 0.0),
                           purpose="navigation", supersample=1), progress=False)
    return out


def test_load_the_train_split_at_the_generator_size(renders) -> None:
    bank = load_rendered_targets(renders, 16, "mug")
    assert bank.images.shape == (12, 3, 16, 16) and bank.images.dtype == torch.float16
    assert bank.poses.shape == (12, 6) and len(bank.instances) == 3
    assert bool((bank.images <= 1).all() and (bank.images >= -1).all())
    with pytest.raises(ConfigError, match="holds 'mug' renders, the generator is 'laptop'"):
        load_rendered_targets(renders, 16, "laptop")
    with pytest.raises(ConfigError, match="no 'test' images"):
        load_rendered_targets(renders, 16, "mug", split="test")
    with pytest.raises(ConfigError, match="not a navpose dataset"):
        load_rendered_targets(renders / "images", 16, "mug")


def _fit(policy, epochs, tmp_path, ckpt=None):
    trainer = L.Trainer(max_epochs=epochs, reload_dataloaders_every_n_epochs=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path, inference_mode=False,
                        enable_checkpointing=False, limit_val_batches=0)
    trainer.fit(policy, ckpt_path=ckpt)
    return trainer


def test_dagger_trains_on_the_mix_with_exact_pose_labels(renders, tmp_path) -> None:
    tiny = TinyGenerator(image_size=32, latent_dim=4, category="mug")
    kw = dict(steps=2, samples_per_round=32, batch_size=16, hidden_dim=16, seed=1, rendered_targets=str(renders),
              rendered_fraction=0.5, colour_augment=0.5)
    policy = DAggerPolicy(tiny, **kw)
    trainer = _fit(policy, 2, tmp_path)
    agg = policy.aggregate
    bank = policy.rendered
    rendered = agg.sources >= 0
    assert 0 < int(rendered.sum()) < len(agg)  # both kinds of target, in round 0 and in the rollouts
    assert bool(rendered[:32].any()) and bool(rendered[32:].any())
    # a rendered target's goal pose is its render's exact pose, and its cached target is the render itself
    torch.testing.assert_close(agg.goals[rendered, :6], bank.poses[agg.sources[rendered]])
    targets, _ = agg.rendered()
    assert torch.equal(targets[rendered], bank.images[agg.sources[rendered]])
    assert len(next(iter(agg.dataloader(0)))) == 5
    assert policy.hparams["rendered_targets"] == str(renders) and policy.hparams["colour_augment"] == 0.5
    # the checkpoint keeps the sources; resuming needs the same renders
    path = tmp_path / "mix.ckpt"
    trainer.save_checkpoint(path)
    fresh = DAggerPolicy(tiny, **kw)
    fresh.on_load_checkpoint(torch.load(path, weights_only=True))
    assert torch.equal(fresh.aggregate.sources, agg.sources)
    plain = DAggerPolicy(tiny, **{**kw, "rendered_targets": None})
    with pytest.raises(CheckpointError, match="holds rendered targets"):
        plain.on_load_checkpoint(torch.load(path, weights_only=True))


def test_the_paper_recipe_is_unchanged_by_the_new_options(tiny) -> None:
    policy = DAggerPolicy(tiny, samples_per_round=16)
    for key in ("rendered_targets", "rendered_fraction", "colour_augment"):
        assert key not in policy.hparams  # defaults leave the hyper-parameters (and cache keys) as before
    with pytest.raises(ConfigError, match="rendered_fraction must lie in"):
        DAggerPolicy(tiny, rendered_fraction=1.5)
    with pytest.raises(ConfigError, match="colour_augment must lie in"):
        DAggerPolicy(tiny, colour_augment=-0.1)


def test_colour_augmentation_keeps_the_background_and_is_seeded(tiny) -> None:
    images = tiny.render(tiny.prior().sample(8, 4, generator=torch.Generator().manual_seed(0)))
    out = make_colour_augmentation(0.8, seed=3)(images)
    again = make_colour_augmentation(0.8, seed=3)(images)
    assert torch.equal(out, again) and out.shape == images.shape
    white = ((images + 1) / 2 >= 0.99).all(dim=1, keepdim=True).expand_as(images)
    assert torch.equal(out[white], images[white]) and not torch.allclose(out[~white], images[~white])
    assert bool((out >= -1).all() and (out <= 1).all())
    assert torch.equal(make_colour_augmentation(0.0, seed=3)(images), images)
