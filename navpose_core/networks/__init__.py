"""Neural networks of navpose: the paper's policy network and its action mapping."""

from navpose_core.networks.action_mapping import ActionMapping
from navpose_core.networks.policy_network import (
    PolicyNetwork,
    PolicyOutput,
    PolicySample,
    pack_official_state,
    split_official_state,
)

__all__ = ["ActionMapping", "PolicyNetwork", "PolicyOutput", "PolicySample", "pack_official_state",
           "split_official_state"]
