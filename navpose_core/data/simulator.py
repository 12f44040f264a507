"""Simulator targets: goal states sampled from the generator's prior, rendered by the policy's generator.

Convention: batches are ``{"goal": (B, 6 + D), "index": (B,)}``: state vectors (see
:mod:`navpose_core.state`) and their positions in the seeded goal tensor; the policy renders them
with its generator, so targets are exact and cost no storage. The same seed gives the same goals on
every machine and process count (sampling happens on the CPU, the split across DDP ranks is by
index). ``limit`` evaluates a prefix of the SAME goal tensor (the costly policies of a comparison:
GD-32 on the first k targets the others see; a smaller ``num_targets`` would not do, because the
prior draws all poses before any latent, so its first k goals differ in z).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import lightning as L
import torch
from torch.utils.data import DataLoader, TensorDataset

from navpose_core.errors import ConfigError


@runtime_checkable
class TrainingData(Protocol):
    """What a trainable policy trains on, as its ``training_data`` attribute; the trainer asks for a fresh
    loader every epoch (the imitation aggregate grows each round: :mod:`navpose_core.data.aggregate`)."""

    def dataloader(self, epoch: int) -> DataLoader: ...


class SimulatorTargets(L.LightningDataModule):
    """Goal states from the prior of the model's generator (the paper's "targets sampled from G").

    Args:
        num_targets: test targets (the paper's Faces/Cars evaluations use 2000).
        num_val_targets: validation targets evaluated after each training epoch (0 disables).
        batch_size: targets per evaluation batch.
        seed: seed of the goal states.
        full_azimuth: sample targets over the full azimuth circle.
        limit: test only the first ``limit`` of the ``num_targets`` goals (None: all).
    """

    def __init__(self, num_targets: int = 200, num_val_targets: int = 64, batch_size: int = 50, seed: int = 1234,
                 full_azimuth: bool = False, limit: int | None = None) -> None:
        super().__init__()
        if num_targets <= 0 or batch_size <= 0 or num_val_targets < 0:
            raise ConfigError(
                f"num_targets ({num_targets}) and batch_size ({batch_size}) must be > 0, num_val_targets "
                f"({num_val_targets}) >= 0"
            )
        if limit is not None and limit <= 0:
            raise ConfigError(f"limit ({limit}) must be > 0 (or None for all {num_targets} targets)")
        self.num_targets = num_targets
        self.limit = limit
        self.num_val_targets = num_val_targets
        self.batch_size = batch_size
        self.seed = seed
        self.full_azimuth = full_azimuth

    def with_limit(self, limit: int | None) -> SimulatorTargets:
        """The same goals (same seed, count and prior), tested on their first ``limit`` only."""
        return SimulatorTargets(self.num_targets, self.num_val_targets, self.batch_size, self.seed, self.full_azimuth,
                                limit)

    def _goals(self, n: int, salt: int, limit: int | None = None) -> TensorDataset:
        model = self.trainer.lightning_module if self.trainer is not None else None
        generator = getattr(model, "generator", None)
        if generator is None:
            raise ConfigError("SimulatorTargets needs a navpose policy module with a generator")
        prior = generator.prior()
        if self.full_azimuth or getattr(model, "full_azimuth", False):
            prior = prior.with_full_azimuth()
        rng = torch.Generator().manual_seed(self.seed + salt)
        goals = prior.sample(n, generator.latent_dim, generator=rng).as_vector()
        index = torch.arange(n)
        if limit is not None:
            goals, index = goals[:limit], index[:limit]
        trainer = self.trainer
        if trainer is not None and trainer.world_size > 1:
            # each rank its share, none twice
            goals, index = goals[trainer.global_rank::trainer.world_size], index[trainer.global_rank::trainer.world_size]
        return _DictDataset(goals, index)  # type: ignore[return-value]

    def train_dataloader(self) -> DataLoader:
        """The loader of the policy's :class:`TrainingData` for this epoch (e.g. DAgger's aggregate)."""
        model = self.trainer.lightning_module if self.trainer is not None else None
        data = getattr(model, "training_data", None)
        if not isinstance(data, TrainingData):
            raise ConfigError(
                f"SimulatorTargets has no training data of its own and policy {type(model).__name__} declares none "
                "(a `training_data` with dataloader(epoch)); train a learned policy (bc, dagger, sac)"
            )
        return data.dataloader(self.trainer.current_epoch)

    def val_dataloader(self) -> DataLoader | list:
        if self.num_val_targets == 0:
            return []
        return DataLoader(self._goals(self.num_val_targets, salt=1), batch_size=self.batch_size)

    def test_dataloader(self) -> DataLoader:
        return DataLoader(self._goals(self.num_targets, salt=0, limit=self.limit), batch_size=self.batch_size)


class _DictDataset(torch.utils.data.Dataset):
    def __init__(self, goals: torch.Tensor, index: torch.Tensor) -> None:
        self.goals = goals
        self.index = index

    def __len__(self) -> int:
        return int(self.goals.shape[0])

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {"goal": self.goals[index], "index": self.index[index]}
