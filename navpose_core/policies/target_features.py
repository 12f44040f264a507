"""Encode the episode's target once: the Siamese policy network sees the same target at every step.

:class:`TargetFeatureCache` is a mixin for navigation policies that act through a
:class:`~navpose_core.networks.PolicyNetwork` held as ``self.network``: :meth:`NavPolicyModule.navigate` calls
``begin_episode(target)`` before the first step and ``end_episode()`` after the last; in between,
:meth:`target_features` returns the target's encoder features, computed at the first step. With gradients on
(training) or for another tensor than the episode's target it returns None, and the network encodes the target
itself, so the cache never changes what a policy computes (only how often). It saves about a third of a network
pass; on a CPU, where the voxel rendering dominates a step, that is not measurable in seconds per image
(``benchmarks/results/target_feature_cache.md``).
"""

from __future__ import annotations

import torch
from torch import Tensor


class TargetFeatureCache:
    """Mixin: per-episode cache of ``self.network.encode_target(target)``."""

    _episode_target: Tensor | None = None
    _episode_features: tuple[Tensor, Tensor] | None = None

    def begin_episode(self, target: Tensor) -> None:
        """Remember the episode's target; its features are computed at the first :meth:`target_features` call."""
        self._episode_target = target
        self._episode_features = None

    def end_episode(self) -> None:
        self._episode_target = None
        self._episode_features = None

    def target_features(self, target: Tensor) -> tuple[Tensor, Tensor] | None:
        """The features of ``target`` if it is the episode's target and gradients are off, else None."""
        if target is not self._episode_target or torch.is_grad_enabled():
            return None
        if self._episode_features is None:
            self._episode_features = self.network.encode_target(target)  # type: ignore[attr-defined]
        return self._episode_features
