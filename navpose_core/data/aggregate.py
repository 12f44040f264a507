"""The imitation aggregate D: every labelled sample BC and DAgger train on, its render cache and its loader.

The aggregate is DAgger's data set (imitation's ``DAggerTrainer`` keeps it as round shards, Lightning's DQN
example as a replay buffer): it grows by one round of samples at the end of every epoch and is served whole,
freshly shuffled, in the next epoch. Samples are stored as (goal, state) vectors only; the images are a
deterministic function of them, rendered once (each distinct state vector once) into a cache that is never checkpointed (a resumed run rebuilds
the same cache), so the aggregate stays small and exact in every checkpoint.

Convention: ``goals`` and ``states`` are (N, 6 + D) float32 state vectors on the CPU
(:meth:`navpose_core.state.NavState.as_vector`), oldest first; the cache holds float16 CPU images
(N, 3, S, S) RGB in [-1, 1], targets rendered from ``goals`` and current renderings from ``states``.
``sources`` (N,) int64 says where a sample's target comes from: -1 the generator (rendered from its goal), i >= 0
image i of the rendered-target ``bank`` (:mod:`navpose_core.data.rendered_targets`; the goal's pose is that
image's exact pose, its z unknown). Batches carry ``sources`` as a fifth tensor when any sample has a bank target.
Epoch ``e`` serves ``passes`` shuffled passes under ``torch.Generator().manual_seed(seed + 104729 (e + 1))``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor
from torch.utils.data import DataLoader, Subset, TensorDataset

from navpose_core.errors import ConfigError

RENDER_CHUNK = 256
"""Samples rendered per generator call when the cache is (re)built."""


@dataclass(frozen=True)
class LoaderConfig:
    """How the aggregate is served each epoch: batch size, passes per epoch, shuffling seed."""

    batch_size: int = 64
    passes: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.batch_size <= 0:
            raise ConfigError(f"batch_size must be > 0, got {self.batch_size}")
        if self.passes <= 0:
            raise ConfigError(f"passes_per_round must be > 0, got {self.passes}")


class ImitationAggregate:
    """Goals, states, round counter, render cache and trimming of the imitation data set.

    Args:
        render: renders (n, 6 + D) state vectors into (n, 3, S, S) float16 CPU images (the policy's
            generator on its device, gradients off).
        loader: batch size, passes and seed of the epoch loaders.
        max_size: keep at most this many samples, the oldest dropped first; 0 keeps all.
        cache_renderings: keep the rendered images between epochs instead of re-rendering the whole
            aggregate every epoch.
    """

    def __init__(self, latent_dim: int, render: Callable[[Tensor], Tensor], loader: LoaderConfig = LoaderConfig(),
                 max_size: int = 0, cache_renderings: bool = True) -> None:
        dim = 6 + int(latent_dim)
        self.goals = torch.zeros(0, dim)
        self.states = torch.zeros(0, dim)
        self.round = 0
        self.render = render
        self.loader = loader
        self.max_size = int(max_size)
        self.cache_renderings = bool(cache_renderings)
        self._cache_targets: Tensor | None = None
        self._cache_renderings: Tensor | None = None
        self._cache_key: tuple[float, float] = (0.0, 0.0)
        self.sources = torch.zeros(0, dtype=torch.long)
        self.bank: Tensor | None = None

    @property
    def has_bank_targets(self) -> bool:
        return bool((self.sources >= 0).any())

    def __len__(self) -> int:
        return int(self.goals.shape[0])

    # ------------------------------------------------------------------------------------ growing
    def _cache_is_complete(self) -> bool:
        return (self._cache_targets is not None and self._cache_targets.shape[0] == self.goals.shape[0]
                and self._cache_key == (self.goals.sum().item(), self.states.sum().item()))

    def append(self, goals: Tensor, states: Tensor, targets: Tensor | None = None,
               renderings: Tensor | None = None, sources: Tensor | None = None) -> None:
        """Add samples (then trim to ``max_size``); images rendered while collecting go straight into the cache.
        ``sources``: bank index of each sample's target, -1 for the generator's (default: all -1)."""
        if sources is None:
            sources = torch.full((goals.shape[0],), -1, dtype=torch.long)
        if bool((sources >= 0).any()) and (self.bank is None or int(sources.max()) >= self.bank.shape[0]):
            raise ConfigError("samples with rendered targets need the bank of rendered targets they index")
        self.sources = torch.cat([self.sources, sources.cpu().long()])
        extend_cache = (self.cache_renderings and targets is not None and renderings is not None
                        and (len(self) == 0 or self._cache_is_complete()))
        self.goals = torch.cat([self.goals, goals.cpu().float()])
        self.states = torch.cat([self.states, states.cpu().float()])
        if extend_cache:
            assert targets is not None and renderings is not None
            if self._cache_targets is None or self._cache_renderings is None or self._cache_targets.shape[0] == 0:
                self._cache_targets, self._cache_renderings = targets, renderings
            else:
                self._cache_targets = torch.cat([self._cache_targets, targets])
                self._cache_renderings = torch.cat([self._cache_renderings, renderings])
        if self.max_size and len(self) > self.max_size:
            self.goals = self.goals[-self.max_size:]
            self.states = self.states[-self.max_size:]
            self.sources = self.sources[-self.max_size:]
            if extend_cache and self._cache_targets is not None and self._cache_renderings is not None:
                self._cache_targets = self._cache_targets[-self.max_size:]
                self._cache_renderings = self._cache_renderings[-self.max_size:]
        if extend_cache:
            self._cache_key = (self.goals.sum().item(), self.states.sum().item())

    # ------------------------------------------------------------------------------------ serving
    @torch.no_grad()
    def rendered(self) -> tuple[Tensor, Tensor]:
        """Target and current renderings of every sample, rendering only what the cache lacks."""
        n = len(self)
        done = self._cache_targets.shape[0] if self._cache_targets is not None else 0
        if done > n or (done and self._cache_key != (self.goals[:done].sum().item(), self.states[:done].sum().item())):
            done, self._cache_targets, self._cache_renderings = 0, None, None  # the aggregate was trimmed/replaced
        if done < n:
            new_t, new_r = self._render_unique(self.goals[done:], self.states[done:], self.sources[done:])
            if self._cache_targets is None or self._cache_renderings is None:
                self._cache_targets, self._cache_renderings = new_t, new_r
            else:
                self._cache_targets = torch.cat([self._cache_targets, new_t])
                self._cache_renderings = torch.cat([self._cache_renderings, new_r])
            self._cache_key = (self.goals.sum().item(), self.states.sum().item())
        assert self._cache_targets is not None and self._cache_renderings is not None
        return self._cache_targets, self._cache_renderings

    def _render_unique(self, goals: Tensor, states: Tensor, sources: Tensor) -> tuple[Tensor, Tensor]:
        """Images of goals and states, each distinct state vector rendered once (the episode start, which
        ``start_fraction`` of the off-policy states share, is rendered a single time); a target from the bank
        is taken from it, not rendered."""
        from_generator = sources < 0
        rendered_goals = goals[from_generator]
        unique, inverse = torch.unique(torch.cat([rendered_goals, states]), dim=0, return_inverse=True)
        images = torch.cat([self.render(unique[start:start + RENDER_CHUNK])
                            for start in range(0, unique.shape[0], RENDER_CHUNK)])[inverse]
        m = rendered_goals.shape[0]
        renderings = images[m:]
        if bool(from_generator.all()):
            return images[:m], renderings
        if self.bank is None:
            raise ConfigError("this aggregate holds samples with rendered targets but no bank of them is loaded: "
                              "give the policy the same rendered_targets dataset it was trained with")
        targets = torch.empty((goals.shape[0],) + tuple(renderings.shape[1:]), dtype=renderings.dtype)
        targets[from_generator] = images[:m]
        targets[~from_generator] = self.bank[sources[~from_generator]].to(renderings.dtype)
        return targets, renderings

    def dataloader(self, epoch: int) -> DataLoader:
        """Epoch ``epoch``'s loader over the whole aggregate: batches (goals, states[, targets, renderings])."""
        if self.cache_renderings:
            targets, renderings = self.rendered()
            tensors = [self.goals.clone(), self.states.clone(), targets, renderings]
            if self.has_bank_targets:
                tensors.append(self.sources.clone())
            data = TensorDataset(*tensors)
        else:
            if self.has_bank_targets:
                raise ConfigError("rendered targets need cache_renderings=True (their images are not re-rendered)")
            data = TensorDataset(self.goals.clone(), self.states.clone())
        order = torch.Generator().manual_seed(self.loader.seed + 104729 * (epoch + 1))
        n = len(data)
        index = torch.cat([torch.randperm(n, generator=order) for _ in range(self.loader.passes)])
        return DataLoader(Subset(data, index.tolist()), batch_size=self.loader.batch_size, shuffle=False,
                          drop_last=False)

    # -------------------------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, object]:
        """Round counter and samples (the cache is rebuilt from them; ``sources`` only with bank targets)."""
        state: dict[str, object] = {"round": self.round, "goals": self.goals.clone(), "states": self.states.clone()}
        if self.has_bank_targets:
            state["sources"] = self.sources.clone()
        return state

    def load_state_dict(self, state: dict[str, object]) -> None:
        goals, states = state["goals"], state["states"]
        assert isinstance(goals, Tensor) and isinstance(states, Tensor)
        self.round = int(state["round"])  # type: ignore[call-overload]
        self.goals = goals.float()
        self.states = states.float()
        sources = state.get("sources")
        self.sources = (sources.long() if isinstance(sources, Tensor)
                        else torch.full((self.goals.shape[0],), -1, dtype=torch.long))
