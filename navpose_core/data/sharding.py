"""Evaluation loaders split across DDP processes: each rank its own batches, no target twice, none left out.

Lightning's default ``DistributedSampler`` pads the last shard by repeating samples (so every rank runs the same
number of batches, which training needs); an evaluation would then score those targets twice. Evaluation needs
no equal batch counts (the test loop runs no collective per batch; the metrics gather at the epoch's end).

:class:`EvaluationShards` deals out whole batches of the one-process order: with batches b0, b1, b2, ... of
``batch_size`` consecutive items, rank r navigates b_r, b_{r+W}, b_{r+2W}, ... So every target is navigated in the
same batch, beside the same targets, as on one process, and its result is the same to the bit (a policy's batched
kernels may round differently for another batch composition: the hybrid's network + GD does). It is a
``DistributedSampler``, so Lightning keeps it whatever ``use_distributed_sampler`` says.

Convention: W = the trainer's world size (devices x nodes), r = its global rank; one process (W = 1) reads the
dataset in order with no sampler; the loader must batch with the same ``batch_size`` and ``drop_last=False``.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, Sized

from torch.utils.data import Dataset, DistributedSampler, Sampler

from navpose_core.errors import ConfigError


class EvaluationShards(DistributedSampler):
    """Rank ``rank``'s items: the batches ``rank``, ``rank + W``, ... of the one-process order, in that order."""

    def __init__(self, dataset: Dataset[Any], batch_size: int, num_replicas: int, rank: int) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=False, drop_last=False)
        assert isinstance(dataset, Sized)
        n = len(dataset)
        starts = list(range(0, n, batch_size))[rank::num_replicas]
        self.items = [i for s in starts for i in range(s, min(s + batch_size, n))]
        self.num_samples = len(self.items)
        self.total_size = n

    def __iter__(self) -> Iterator[int]:
        return iter(self.items)

    def __len__(self) -> int:
        return self.num_samples


def evaluation_sampler(dataset: Dataset[Any], trainer: Any, batch_size: int,
                       what: str = "targets") -> Sampler[int] | None:
    """The sampler of ``dataset``'s evaluation loader on ``trainer``'s rank (None on one process, or when the
    dataset is empty: every rank then skips the loop alike).

    Raises ConfigError when there are fewer batches than processes: a rank without data would skip the loop
    (Lightning skips an empty one) and leave the others waiting at the end-of-epoch gather.
    """
    world = int(getattr(trainer, "world_size", 1)) if trainer is not None else 1
    assert isinstance(dataset, Sized)
    n = len(dataset)
    if world <= 1 or n == 0:
        return None
    batches = -(-n // batch_size)
    if batches < world:
        raise ConfigError(f"{n} {what} in {batches} batches of {batch_size} for {world} processes: each process "
                          f"needs at least one batch; use a smaller batch size (--data.batch_size) or at most "
                          f"{batches} processes (--trainer.devices x --trainer.num_nodes)")
    return EvaluationShards(dataset, batch_size, world, int(trainer.global_rank))
