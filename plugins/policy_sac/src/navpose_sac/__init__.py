"""navpose-policy-sac: the soft actor-critic navigation policy (entry point ``sac`` in ``navpose.policies``)."""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["SACPolicy", "QNetwork", "NavReplayBuffer", "EpisodeBatch", "hindsight_relabel", "__version__"]


def __getattr__(name: str) -> object:
    if name == "SACPolicy":
        from navpose_sac.policy import SACPolicy

        return SACPolicy
    if name == "QNetwork":
        from navpose_sac.critic import QNetwork

        return QNetwork
    if name == "NavReplayBuffer":
        from navpose_sac.replay import NavReplayBuffer

        return NavReplayBuffer
    if name in ("EpisodeBatch", "hindsight_relabel"):
        from navpose_sac import transitions

        return getattr(transitions, name)
    raise AttributeError(f"module 'navpose_sac' has no attribute {name!r}")
