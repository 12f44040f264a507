"""Imitation policies infer with BatchNorm statistics of their final weights (the policy benchmark's BC bug).

Eval mode (inference, DAgger's rollouts) normalises with the BatchNorm running statistics. Left as training
leaves them, they are the momentum-0.1 average of the last training batches, under weights that were still
moving: the policy benchmark's BC (mug, full azimuth circle, session 7) got the azimuth sign right on 18 % of its
own start-state training samples in eval mode and on 90 % with the same weights and recalibrated statistics
(``benchmarks/results/policies_mug.md``). Every round now ends by re-estimating them
(:meth:`ImitationPolicy.recalibrate_batchnorm`); these tests fail without that.
"""

from __future__ import annotations

import lightning as L
import pytest
import torch

from navpose_core.errors import ConfigError
from navpose_core.policies.imitation import BCPolicy, DAggerPolicy
from navpose_core.testing import TinyGenerator


@pytest.fixture(scope="module")
def tiny() -> TinyGenerator:
    return TinyGenerator(image_size=32, latent_dim=4)


def _fit(policy, epochs: int, tmp_path) -> None:
    L.Trainer(max_epochs=epochs, reload_dataloaders_every_n_epochs=1, logger=False, enable_progress_bar=False,
              enable_model_summary=False, default_root_dir=tmp_path, limit_val_batches=0, inference_mode=False,
              enable_checkpointing=False).fit(policy)


def _norms(net) -> list[torch.nn.BatchNorm2d]:
    return [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]


def _statistics_of(net, target, rendering) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Running statistics one train-mode pass of this batch gives from scratch (the net is left as it was)."""
    saved = [(m.running_mean.clone(), m.running_var.clone(), m.num_batches_tracked.clone(), m.momentum)
             for m in _norms(net)]
    for m in _norms(net):
        m.reset_running_stats()
        m.momentum = None
    with torch.no_grad():
        net.train()
        net.raw_action(target, rendering)
    out = [(m.running_mean.clone(), m.running_var.clone()) for m in _norms(net)]
    for m, (mean, var, count, momentum) in zip(_norms(net), saved):
        m.running_mean.copy_(mean)
        m.running_var.copy_(var)
        m.num_batches_tracked.copy_(count)
        m.momentum = momentum
    return out


def _gap_to_final_statistics(policy) -> float:
    """Largest |stored - reference| running mean or variance, the reference computed with the final weights on the
    samples the last round's recalibration saw (the aggregate before the last round's samples, one batch)."""
    n = len(policy.aggregate) - policy.samples_per_round
    assert 0 < n <= 256
    targets, renderings = policy.aggregate.rendered()
    reference = _statistics_of(policy.network, targets[:n].float(), renderings[:n].float())
    return max(max(float((m.running_mean - mean).abs().max()), float((m.running_var - var).abs().max()))
               for m, (mean, var) in zip(_norms(policy.network), reference))


@pytest.mark.parametrize("cls", [BCPolicy, DAggerPolicy])
def test_running_statistics_are_those_of_the_final_weights(tiny, tmp_path, cls):
    torch.manual_seed(0)
    policy = cls(tiny, steps=2, samples_per_round=64, batch_size=16, hidden_dim=16, start_fraction=0.5)
    _fit(policy, 2, tmp_path)
    assert _gap_to_final_statistics(policy) < 1e-4  # the same batch, only the summation order differs


def test_without_recalibration_the_statistics_lag(tiny, tmp_path):
    """batchnorm_samples=0 keeps the training's momentum average (the defect): the same checks fail."""
    torch.manual_seed(0)
    policy = BCPolicy(tiny, samples_per_round=64, batch_size=16, hidden_dim=16, start_fraction=0.5,
                      batchnorm_samples=0)
    _fit(policy, 2, tmp_path)
    assert _gap_to_final_statistics(policy) > 1e-2


def test_recalibration_changes_nothing_but_the_statistics(tiny):
    policy = BCPolicy(tiny, samples_per_round=32, hidden_dim=16, batchnorm_samples=20)
    policy.aggregate.append(*policy._new_samples(32, salt=0, on_policy=False))
    before = {k: v.clone() for k, v in policy.network.state_dict().items()}
    policy.network.eval()
    policy.recalibrate_batchnorm()
    after = policy.network.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.split(".")[-1] in ("running_mean", "running_var", "num_batches_tracked") for k in changed)
    assert not policy.network.training and all(m.momentum == 0.1 for m in _norms(policy.network))
    # 20 samples: one batch, each BatchNorm called on its target and its rendering half
    assert all(int(m.num_batches_tracked) == 2 for m in _norms(policy.network))
    with pytest.raises(ConfigError, match="batchnorm_samples"):
        BCPolicy(tiny, batchnorm_samples=-1)


def test_a_policy_left_in_eval_mode_still_trains_in_train_mode(tiny, tmp_path):
    """Lightning keeps the mode fit finds: a policy evaluated before training must not train with frozen BatchNorm."""
    policy = BCPolicy(tiny, samples_per_round=32, batch_size=16, hidden_dim=16, batchnorm_samples=0)
    policy.eval()
    _fit(policy, 1, tmp_path)
    assert all(int(m.num_batches_tracked) == 2 * 2 for m in _norms(policy.network))  # 2 batches x 2 streams


def test_checkpoint_from_before_the_recalibration_resumes_without_it(tiny):
    policy = BCPolicy(tiny, hidden_dim=16, samples_per_round=16)
    policy.aggregate.append(*policy._new_samples(16, salt=0, on_policy=False))
    checkpoint: dict = {}
    policy.on_save_checkpoint(checkpoint)  # the navpose and imitation sections a trainer writes
    checkpoint["hyper_parameters"] = {k: v for k, v in policy.hparams.items() if k != "batchnorm_samples"}
    old = BCPolicy(tiny, hidden_dim=16, samples_per_round=16)
    old.on_load_checkpoint(checkpoint)
    assert old.batchnorm_samples == 0 and old.hparams["batchnorm_samples"] == 0
    new = BCPolicy(tiny, hidden_dim=16, samples_per_round=16)
    new.on_load_checkpoint({**checkpoint, "hyper_parameters": dict(policy.hparams)})
    assert new.batchnorm_samples == 4096


def test_the_cpu_optimiser_is_the_fused_adam_with_the_loop_adams_updates(tiny) -> None:
    """configure_optimizers on a CPU: torch's fused Adam (a speed-up only): 20 steps with the same gradients give the
    parameters of the loop implementation within 1e-6 (benchmarks/results/dagger_throughput.md)."""
    policy = DAggerPolicy(tiny, steps=2, samples_per_round=16, hidden_dim=16)
    optimiser = policy.configure_optimizers()
    assert optimiser.defaults.get("fused") is True
    params = [p for p in policy.network.parameters() if p.requires_grad]
    copies = [p.detach().clone().requires_grad_() for p in params]
    loop = torch.optim.Adam(copies, lr=policy.lr)
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        for p, q in zip(params, copies):
            p.grad = torch.randn(p.shape, generator=gen)
            q.grad = p.grad.clone()
        optimiser.step()
        loop.step()
    for p, q in zip(params, copies):
        torch.testing.assert_close(p.detach(), q.detach(), atol=1e-6, rtol=0)
