"""The imitation trainer's learning-rate schedule over rounds and DAgger's episode-start samples per round.

Both are options of the learning-curve work (issue 20): the defaults (constant rate, all on-policy) keep the paper's
recipe and the hyper-parameters of every policy trained before they existed.
"""

from __future__ import annotations

import math

import lightning as L
import pytest
import torch

from navpose_core.errors import ConfigError
from navpose_core.policies.imitation import BCPolicy, DAggerPolicy, round_lr
from navpose_core.testing import TinyGenerator


@pytest.fixture(scope="module")
def tiny() -> TinyGenerator:
    return TinyGenerator(image_size=32, latent_dim=4)


def _trainer(epochs: int, tmp_path, **kw) -> L.Trainer:
    return L.Trainer(max_epochs=epochs, reload_dataloaders_every_n_epochs=1, logger=False, enable_progress_bar=False,
                     enable_model_summary=False, default_root_dir=tmp_path, limit_val_batches=0, inference_mode=False,
                     **kw)


def test_schedule_values():
    assert round_lr(1e-3, 17) == 1e-3
    assert round_lr(1e-3, 0, "cosine", 10, 0.1) == pytest.approx(1e-3)
    assert round_lr(1e-3, 5, "cosine", 10, 0.1) == pytest.approx(1e-3 * 0.55)
    assert round_lr(1e-3, 10, "cosine", 10, 0.1) == pytest.approx(1e-4)
    assert round_lr(1e-3, 25, "cosine", 10, 0.1) == pytest.approx(1e-4)  # the floor after the horizon
    assert round_lr(1e-3, 5, "exponential", 10, 0.01) == pytest.approx(1e-4)
    assert round_lr(1e-3, 99, "exponential", 10, 0.01) == pytest.approx(1e-5)
    values = [round_lr(1.0, r, "cosine", 8, 0.05) for r in range(10)]
    assert all(a >= b for a, b in zip(values, values[1:]))
    assert values[4] == pytest.approx(0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi / 2)))


@pytest.mark.parametrize("kw", [{"lr_schedule": "linear"}, {"lr_schedule": "cosine", "lr_schedule_rounds": 0},
                                {"lr_schedule": "cosine", "lr_floor": 0.0}, {"lr_floor": 1.5},
                                {"round_start_fraction": -0.1}, {"round_start_fraction": 1.5}])
def test_options_are_validated(tiny, kw):
    with pytest.raises(ConfigError):
        DAggerPolicy(tiny, **kw)


def test_defaults_add_no_hyperparameters(tiny):
    hp = DAggerPolicy(tiny).hparams
    for key in ("lr_schedule", "lr_schedule_rounds", "lr_floor", "round_start_fraction"):
        assert key not in hp
    hp = DAggerPolicy(tiny, lr_schedule="cosine", lr_schedule_rounds=5, round_start_fraction=0.25).hparams
    assert (hp["lr_schedule"], hp["lr_schedule_rounds"], hp["round_start_fraction"]) == ("cosine", 5, 0.25)


def test_each_round_trains_at_its_scheduled_rate_and_a_resume_continues_it(tiny, tmp_path):
    kw = dict(steps=2, samples_per_round=64, initial_samples=64, batch_size=32, lr=1e-2, lr_schedule="cosine",
              lr_schedule_rounds=4, lr_floor=0.1, batchnorm_samples=64)
    seen: list[tuple[int, float]] = []

    class Spy(L.Callback):
        def on_train_batch_start(self, trainer, module, batch, batch_idx):  # after the epoch-start hooks
            if batch_idx == 0:
                seen.append((module.aggregate.round, trainer.optimizers[0].param_groups[0]["lr"]))

    policy = BCPolicy(tiny, **kw)
    trainer = _trainer(3, tmp_path, callbacks=[Spy()], enable_checkpointing=True)
    trainer.fit(policy)
    ckpt = tmp_path / "r3.ckpt"
    trainer.save_checkpoint(ckpt)
    resumed = BCPolicy(tiny, **kw)
    _trainer(5, tmp_path, callbacks=[Spy()], enable_checkpointing=False).fit(resumed, ckpt_path=str(ckpt),
                                                                             weights_only=False)
    assert [r for r, _ in seen] == [0, 1, 2, 3, 4]
    for r, lr in seen:
        assert lr == pytest.approx(round_lr(1e-2, r, "cosine", 4, 0.1))


def test_dagger_round_keeps_its_fraction_of_start_samples(tiny):
    policy = DAggerPolicy(tiny, steps=3, samples_per_round=40, initial_samples=40, round_start_fraction=0.25,
                          start_fraction=0.0, batchnorm_samples=0)
    policy.setup("fit")
    assert len(policy.aggregate) == 40
    start = policy.prior.initial_state(1, tiny.latent_dim).as_vector()[0]
    assert not (policy.aggregate.states == start).all(dim=1).any()  # round 0: no start states (start_fraction 0)
    policy.aggregate_round()
    states = policy.aggregate.states[40:]
    assert states.shape[0] == 40
    at_start = (states == start).all(dim=1)
    # 10 off-policy start samples (the last ones), and the 30 on-policy ones: 10 episodes of 3 states, one at start
    assert bool(at_start[30:].all()) and int(at_start[:30].sum()) == 10
    targets, renderings = policy.aggregate.rendered()  # the images came with the samples, in their order
    assert targets.shape[0] == renderings.shape[0] == 80
    torch.testing.assert_close(renderings[-1].float(), renderings[-2].float())  # the one start state


def test_without_start_fraction_a_round_is_all_on_policy(tiny):
    policy = DAggerPolicy(tiny, steps=3, samples_per_round=30, initial_samples=30, start_fraction=0.0,
                          batchnorm_samples=0)
    policy.setup("fit")
    policy.aggregate_round()
    start = policy.prior.initial_state(1, tiny.latent_dim).as_vector()[0]
    assert int((policy.aggregate.states[30:] == start).all(dim=1).sum()) == 10  # one per 3-step episode
