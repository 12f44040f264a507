"""SAC under Lightning DDP on CPU (gloo, 2 processes, ``ddp_fork``): synchronised training, per-rank data, checkpoints."""

from __future__ import annotations

import lightning as L
import pytest
import torch

from navpose_core.data.simulator import SimulatorTargets
from navpose_core.errors import InvalidInputError
from navpose_core.testing.tiny_generator import TinyGenerator
from navpose_sac.policy import SACPolicy, rank_seed, rank_state

SMALL = dict(num_envs=4, horizon=3, batch_size=16, learning_starts=16, hidden_dim=32, buffer_size=500, actor_delay=0)


class _SaveRankState(L.Callback):
    """Each rank writes its parameters, buffers and replay after its last training step."""

    def __init__(self, folder) -> None:
        self.folder = folder

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if batch_idx == trainer.num_training_batches - 1:
            torch.save({"state_dict": {k: v.detach().clone() for k, v in pl_module.state_dict().items()},
                        "replay": pl_module.replay.state_dict(), "updates": pl_module.updates,
                        "env_steps": pl_module.env_steps}, self.folder / f"rank{trainer.global_rank}.pt")


def test_rank_seeds_and_resume_states() -> None:
    assert rank_seed(7, 0) == 7 and len({rank_seed(7, r) for r in range(8)}) == 8
    flat = {"env_steps": 3}
    assert rank_state(flat, 0, 1) == (flat, False) and rank_state(flat, 1, 2) == (flat, True)
    ddp = {"world_size": 2, "per_rank": [{"env_steps": 1}, {"env_steps": 2}]}
    assert rank_state(ddp, 1, 2) == ({"env_steps": 2}, False)
    assert rank_state(ddp, 0, 1) == ({"env_steps": 1}, False)
    assert rank_state(ddp, 2, 3) == ({"env_steps": 1}, True)  # a third rank: saved rank 0's data, its own stream


@pytest.mark.slow
def test_sac_trains_in_sync_on_two_processes_and_checkpoints_once(tmp_path) -> None:
    policy = SACPolicy(TinyGenerator(image_size=16, latent_dim=2), steps=2, steps_per_epoch=6, **SMALL)
    ckpt_dir = tmp_path / "ckpt"
    trainer = L.Trainer(accelerator="cpu", devices=2, strategy="ddp_fork", max_epochs=1, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, default_root_dir=str(tmp_path),
                        num_sanity_val_steps=0, use_distributed_sampler=False, callbacks=[_SaveRankState(tmp_path), L.pytorch.callbacks.ModelCheckpoint(
                            dirpath=ckpt_dir, save_last=True)])
    trainer.fit(policy, datamodule=SimulatorTargets(num_targets=4, num_val_targets=6, batch_size=3))

    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["updates"] == r1["updates"] > 0
    assert r0["env_steps"] == r1["env_steps"] == 6 * 4  # each rank: 6 steps of its 4 episodes (as navpose's CLI)
    # different episodes on each rank (own goals and noise) ...
    assert not torch.equal(r0["replay"]["data"]["goal"][:12], r1["replay"]["data"]["goal"][:12])
    # ... yet the same parameters and buffers after the step (gradients all-reduced, BatchNorm statistics averaged)
    assert r0["state_dict"].keys() == r1["state_dict"].keys()
    different = [k for k in r0["state_dict"] if not torch.equal(r0["state_dict"][k], r1["state_dict"][k])]
    assert different == []
    trained = SACPolicy(TinyGenerator(image_size=16, latent_dim=2), steps=2, **SMALL).state_dict()
    assert not torch.equal(trained["network.linear1.weight"], r0["state_dict"]["network.linear1.weight"])

    # one checkpoint, written by rank 0, holding both ranks' replay and counters
    files = sorted(p.name for p in ckpt_dir.iterdir())
    assert "last.ckpt" in files and not any(f.endswith(".tmp") for f in files)
    ckpt = torch.load(ckpt_dir / "last.ckpt", weights_only=True)
    info = ckpt["navpose_sac"]
    assert info["world_size"] == 2 and len(info["per_rank"]) == 2
    for saved, live in zip(info["per_rank"], (r0, r1)):
        assert saved["updates"] == live["updates"]
        assert torch.equal(saved["replay"]["data"]["action"], live["replay"]["data"]["action"])
    # validation ran under DDP (the base class's torchmetrics gather both ranks' targets)
    assert any(k.startswith("val/AP_rot30") for k in trainer.callback_metrics)

    # the checkpoint loads into a one-process policy (rank 0's state) and navigates
    resumed = SACPolicy(TinyGenerator(image_size=16, latent_dim=2), steps=2, **SMALL)
    resumed.load_state_dict(ckpt["state_dict"])
    resumed.on_load_checkpoint(ckpt)
    assert resumed.updates == r0["updates"] and len(resumed.replay) == r0["replay"]["size"]
    torch.testing.assert_close(resumed.network.linear1.weight, r0["state_dict"]["network.linear1.weight"])
    gen = resumed.generator
    target = gen.render(gen.prior().sample(2, gen.latent_dim, generator=torch.Generator().manual_seed(0)))
    assert torch.isfinite(resumed.predict_states(target).as_vector()).all()


def _child_adds(buffer, transitions, queue) -> None:
    buffer.add(transitions)
    queue.put(len(buffer))


def test_a_forked_replay_buffer_keeps_its_own_length() -> None:
    """torchrl keeps a storage's length in shared memory; after a fork (``ddp_fork``) each rank needs its own."""
    import multiprocessing

    from navpose_sac.replay import NavReplayBuffer
    from navpose_sac.transitions import EpisodeBatch, to_transitions

    def transitions(seed: int):
        g = torch.Generator().manual_seed(seed)
        episode = EpisodeBatch(target=torch.rand(2, 3, 8, 8, generator=g) * 2 - 1, goal=torch.rand(2, 8, generator=g),
                               states=torch.rand(4, 2, 8, generator=g), renderings=torch.rand(4, 2, 3, 8, 8, generator=g) * 2 - 1,
                               actions=torch.rand(3, 2, 8, generator=g), rewards=torch.rand(3, 2, generator=g))
        return to_transitions(episode)

    buffer = NavReplayBuffer(50)
    buffer.add(transitions(0))
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_child_adds, args=(buffer, transitions(1), queue))
    child.start()
    assert queue.get(timeout=60) == 12
    child.join(timeout=60)
    assert child.exitcode == 0
    assert len(buffer) == 6 and len(buffer._buffer) == 6  # the child's writes did not move this process's storage
    own = transitions(0)["action"]
    sampled = buffer.sample(64)["action"]
    assert all(any(torch.equal(row, o) for o in own) for row in sampled)


def test_a_non_finite_loss_names_its_rank(monkeypatch) -> None:
    policy = SACPolicy(TinyGenerator(image_size=16, latent_dim=2), **SMALL)
    policy.fit_steps(4 * 3 * 2)  # fill the buffer past learning_starts
    real = policy.loss_module.forward

    def nan_critic(batch):
        out = real(batch)
        out["loss_qvalue"] = out["loss_qvalue"] * float("nan")
        return out

    monkeypatch.setattr(policy.loss_module, "forward", nan_critic)
    with pytest.raises(InvalidInputError, match="non-finite on rank 0 .*lower the learning rates"):
        policy.update(policy.configure_optimizers())
