"""Rendering training images over several processes: the same images, and the same trained policy."""

from __future__ import annotations

import lightning as L
import pytest
import torch

from navpose_core.data.render_workers import RenderWorkers, render_vectors
from navpose_core.errors import ConfigError, InvalidInputError
from navpose_core.policies.imitation import DAggerPolicy


def test_workers_render_the_same_images_in_order(tiny) -> None:
    vectors = tiny.prior().sample(9, tiny.latent_dim, generator=torch.Generator().manual_seed(0)).as_vector()
    with RenderWorkers(tiny, workers=2) as pool:
        assert pool.workers == 2
        assert torch.equal(pool.render(vectors), render_vectors(tiny, vectors))
        assert torch.equal(pool.render(vectors[:1]), render_vectors(tiny, vectors[:1]))  # too small to split
    with pytest.raises(ConfigError, match="render_workers must be >= 0"):
        RenderWorkers(tiny, workers=-1)


def test_a_worker_error_reaches_the_caller(tiny) -> None:
    vectors = tiny.prior().sample(4, tiny.latent_dim, generator=torch.Generator().manual_seed(0)).as_vector()
    with RenderWorkers(tiny, workers=1) as pool:
        vectors[3, 0] = float("nan")  # in the second half: the worker's part
        with pytest.raises(InvalidInputError, match="a render worker failed: InvalidInputError: .*rendered NaN"):
            pool.render(vectors)


def _train(tiny, tmp_path, workers: int) -> dict[str, torch.Tensor]:
    L.seed_everything(0, verbose=False)
    policy = DAggerPolicy(tiny, steps=2, samples_per_round=32, batch_size=16, hidden_dim=16, seed=3,
                          render_workers=workers)
    trainer = L.Trainer(max_epochs=2, reload_dataloaders_every_n_epochs=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path, inference_mode=False,
                        deterministic=True, enable_checkpointing=False, limit_val_batches=0)
    trainer.fit(policy)
    assert policy._render_pool is None  # the workers are stopped when fitting ends
    assert "render_workers" not in policy.hparams  # a machine setting, not part of the policy
    return {k: v.clone() for k, v in policy.state_dict().items()}


def test_training_with_a_render_worker_gives_the_same_policy(tiny, tmp_path) -> None:
    alone, shared = _train(tiny, tmp_path, 0), _train(tiny, tmp_path, 1)
    assert alone.keys() == shared.keys()
    assert all(torch.equal(alone[k], shared[k]) for k in alone)


def test_the_caller_renders_its_part_with_one_thread_and_keeps_its_thread_count(tiny, monkeypatch) -> None:
    """With workers, this process renders with one thread (the workers use the other cores) and then returns to the
    thread count it had: a training process may run its network with 1 + workers threads between render calls."""
    vectors = tiny.prior().sample(6, tiny.latent_dim, generator=torch.Generator().manual_seed(0)).as_vector()
    before = torch.get_num_threads()
    with RenderWorkers(tiny, workers=1) as pool:
        seen: list[int] = []
        render = tiny.render

        def counting(state):  # type: ignore[no-untyped-def]
            seen.append(torch.get_num_threads())
            return render(state)

        monkeypatch.setattr(tiny, "render", counting)
        try:
            torch.set_num_threads(2)
            images = pool.render(vectors)
            assert seen == [1] and torch.get_num_threads() == 2
        finally:
            torch.set_num_threads(before)
        monkeypatch.setattr(tiny, "render", render)
        assert torch.equal(images, render_vectors(tiny, vectors))
