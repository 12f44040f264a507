"""The SAC replay buffer: torchrl's ``TensorDictReplayBuffer`` with input checks and a checkpointable state.

Nothing non-finite ever enters: :meth:`NavReplayBuffer.add` rejects a batch with a NaN/inf reward,
action or state (a clear :class:`~navpose_core.errors.InvalidInputError`), before writing anything.
Its state is a plain dict of tensors in chronological order (oldest first), so it can live inside
a Lightning checkpoint loaded with ``weights_only=True``, and a resumed buffer overwrites its
oldest transitions first, as the original would have.

Convention: transitions as :func:`navpose_sac.transitions.to_transitions` builds them (images
uint8); :meth:`sample` returns float images in [-1, 1] and adds ``("next", "target")`` and
``("next", "goal")`` (neither changes within an episode), keys torchrl's ``SACLoss`` reads.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler

from navpose_core.errors import CheckpointError, ConfigError, InvalidInputError
from navpose_core.io import uint8_to_signed

FLOAT_KEYS: tuple[tuple[str, ...], ...] = (("action",), ("state",), ("goal",), ("next", "reward"), ("next", "state"))
IMAGE_KEYS: tuple[tuple[str, ...], ...] = (("target",), ("rendering",), ("next", "rendering"))


class NavReplayBuffer:
    """A ring buffer of navigation transitions (CPU storage).

    Args:
        capacity: the most transitions kept (oldest overwritten first); must be > 0.
    """

    def __init__(self, capacity: int) -> None:
        if int(capacity) <= 0:
            raise ConfigError(f"the replay buffer size must be > 0, got {capacity}; e.g. --policy.buffer_size 20000")
        self.capacity = int(capacity)
        self._rb = self._new_buffer()
        self._pid = os.getpid()
        self._written = 0  # transitions written since the buffer was (re)filled; the write position mod capacity
        self._size = 0

    def _new_buffer(self) -> TensorDictReplayBuffer:
        return TensorDictReplayBuffer(storage=LazyTensorStorage(self.capacity), sampler=RandomSampler())

    @property
    def _buffer(self) -> TensorDictReplayBuffer:
        """The torchrl buffer of this process. torchrl keeps a storage's length in shared memory
        (``multiprocessing.Value``): after a fork (``ddp_fork``) every rank would move the same counter and
        sample rows another rank wrote, so a forked process copies its transitions into a buffer of its own."""
        if self._pid != os.getpid():
            data = None
            if self._size:
                data = self._rb.storage[: self._size].clone()
                oldest = self._written % self.capacity
                if self._size == self.capacity and oldest:
                    data = torch.cat([data[oldest:], data[:oldest]], dim=0)
            self._rb = self._new_buffer()
            self._pid = os.getpid()
            self._written = self._size  # rewritten oldest first
            if data is not None:
                self._rb.extend(data)
        return self._rb

    def __len__(self) -> int:
        return self._size

    def add(self, transitions: TensorDict) -> None:
        """Append a batch of transitions; raises before writing if any value is not finite."""
        for key in FLOAT_KEYS:
            value = transitions.get(key)
            bad = ~torch.isfinite(value)
            if bool(bad.any()):
                rows = torch.nonzero(bad.flatten(1).any(1)).flatten()[:5].tolist()
                raise InvalidInputError(
                    f"replay buffer: {'/'.join(key)} is NaN or inf in {int(bad.flatten(1).any(1).sum())} of "
                    f"{transitions.batch_size[0]} transitions (e.g. rows {rows}); nothing was stored. Check the "
                    "generator's renderings and the reward weights"
                )
        for key in IMAGE_KEYS:
            if transitions.get(key).dtype != torch.uint8:
                raise InvalidInputError(f"replay buffer: {'/'.join(key)} must be uint8 (navpose_core.io.signed_to_uint8), "
                                        f"got {transitions.get(key).dtype}")
        n = int(transitions.batch_size[0])
        if n == 0:
            return
        if n > self.capacity:
            transitions = transitions[n - self.capacity:]
            n = self.capacity
        self._buffer.extend(transitions.cpu())
        self._written += n
        self._size = min(self._size + n, self.capacity)

    def sample(self, batch_size: int, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
               ) -> TensorDict:
        """A uniform minibatch with float images and ``("next", "target")``, on ``device``."""
        if self._size == 0:
            raise InvalidInputError("the replay buffer is empty: collect transitions before sampling")
        td = self._buffer.sample(batch_size).to(device)
        for key in IMAGE_KEYS:
            td.set(key, uint8_to_signed(td.get(key), dtype))
        td.set(("next", "target"), td.get("target"))
        td.set(("next", "goal"), td.get("goal"))
        return td

    def chronological(self) -> TensorDict | None:
        """All stored transitions, oldest first (None when empty)."""
        if self._size == 0:
            return None
        data = self._buffer.storage[: self._size].clone()  # a copy: views would save the whole preallocated storage
        oldest = self._written % self.capacity
        if self._size == self.capacity and oldest:
            data = torch.cat([data[oldest:], data[:oldest]], dim=0)
        return data

    # ------------------------------------------------------------------------------- checkpoints
    def __getstate__(self) -> dict[str, Any]:
        """Pickled as its state dict (``ddp_spawn`` pickles the policy to its processes; torchrl's lazy storage
        refuses to be pickled before its first write)."""
        return self.state_dict()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(int(state["capacity"]))  # type: ignore[misc]
        self.load_state_dict(state)

    def state_dict(self) -> dict[str, Any]:
        data = self.chronological()
        return {"capacity": self.capacity, "size": self._size,
                "data": None if data is None else data.to_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        try:
            size = int(state["size"])
            data = state["data"]
        except (KeyError, TypeError) as exc:
            raise CheckpointError(f"the checkpoint's replay buffer state is malformed ({exc}); "
                                  "resume without it (save_replay=False) or use another checkpoint") from None
        self._buffer.empty()
        self._size, self._written = 0, 0
        if size and data is not None:
            self.add(TensorDict.from_dict(data, batch_size=[size]))
