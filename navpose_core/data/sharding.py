"""Evaluation loaders split across DDP processes: each rank its own shard, no target twice, none left out.

Lightning's default ``DistributedSampler`` pads the last shard by repeating samples (so every rank runs the same
number of batches, which training needs); an evaluation would then score those targets twice. Evaluation needs no
equal batch counts (the test loop runs no collective per batch; the metrics gather at the epoch's end), so the
loaders here use Lightning's ``UnrepeatedDistributedSampler``: rank r takes items r, r + W, r + 2W, ... A
``DistributedSampler`` subclass, it is kept as it is by Lightning whatever ``use_distributed_sampler`` says.

Convention: W = the trainer's world size (devices x nodes), r = its global rank; one process (W = 1) reads
the dataset in order with no sampler.
"""

from __future__ import annotations

from typing import Any, Sized

from torch.utils.data import Dataset, Sampler

from navpose_core.errors import ConfigError


def evaluation_sampler(dataset: Dataset[Any], trainer: Any, what: str = "targets") -> Sampler[int] | None:
    """The sampler of ``dataset``'s evaluation loader on ``trainer``'s rank (None on one process).

    Raises ConfigError when there are fewer items than processes: a rank without data would leave the others
    waiting at the end-of-epoch gather.
    """
    world = int(getattr(trainer, "world_size", 1)) if trainer is not None else 1
    if world <= 1:
        return None
    from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler

    assert isinstance(dataset, Sized)
    n = len(dataset)
    if n < world:
        raise ConfigError(f"{n} {what} for {world} processes: each process needs at least one; run at most {n} "
                          f"processes (--trainer.devices x --trainer.num_nodes)")
    return UnrepeatedDistributedSampler(dataset, num_replicas=world, rank=int(trainer.global_rank), shuffle=False)
