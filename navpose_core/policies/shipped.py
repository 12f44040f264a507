"""The trained policies navpose ships as package data, chosen by name (``--policy.checkpoint mug``).

Convention: a shipped file is ``navpose_core/policies/checkpoints/<policy>_<name>.ckpt`` (``<name>`` is the
generator checkpoint it was trained with, e.g. ``dagger_mug.ckpt`` for the voxel ``mug``), next to
``<policy>_<name>.json`` (its provenance: command, samples, wall time, seed, commit, generator identity).
A shipped file holds what loading needs: the state dict, hyper-parameters, the ``navpose`` section
(generator identity) and the round counter, with an empty aggregate (resuming ``navpose fit`` from it
starts a fresh aggregate). Every file loads with ``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from navpose_core.errors import CheckpointError

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"


def shipped_names(policy: str) -> list[str]:
    """Names of the shipped checkpoints of ``policy`` (e.g. ``["bottle", "laptop", "mug"]`` for dagger)."""
    prefix = f"{policy}_"
    return sorted(p.stem[len(prefix):] for p in CHECKPOINTS.glob(f"{prefix}*.ckpt"))


def describe_shipped(policy: str) -> str:
    """``--policy.checkpoint NAME`` with the shipped names of ``policy``, or '' when none ships."""
    names = shipped_names(policy)
    if not names:
        return ""
    return f"--policy.checkpoint NAME (a shipped {policy} policy: {', '.join(names)})"


def resolve_checkpoint(policy: str, value: str) -> str:
    """The file of ``--policy.checkpoint VALUE``: a shipped name, else an existing path.

    Raises:
        CheckpointError: neither a shipped name of ``policy`` nor an existing file (one line, listing the names).
    """
    shipped = CHECKPOINTS / f"{policy}_{value}.ckpt"
    if shipped.is_file():
        return str(shipped)
    if Path(value).expanduser().is_file():
        return str(Path(value).expanduser())
    names = ", ".join(shipped_names(policy)) or "none"
    raise CheckpointError(f"--policy.checkpoint {value!r} is neither a shipped {policy} policy ({names}) nor an "
                          "existing file; give one of those names or the path of a checkpoint written by "
                          f"`navpose fit --policy {policy}`")


def strip_checkpoint(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """What a shipped file keeps of a Lightning checkpoint: weights, hyper-parameters, navpose metadata."""
    import torch

    if "navpose" not in checkpoint or "state_dict" not in checkpoint:
        raise CheckpointError("not a navpose policy checkpoint (no 'navpose' or 'state_dict' section)")
    out: dict[str, Any] = {key: checkpoint[key] for key in
                           ("state_dict", "navpose", "pytorch-lightning_version", "epoch", "global_step")
                           if key in checkpoint}
    # LightningCLI reads a checkpoint's hyper-parameters as the init args of ``_class_path`` (navpose fit writes it)
    hparams = {k: v for k, v in dict(checkpoint.get("hyper_parameters") or {}).items() if k != "_instantiator"}
    out["hyper_parameters"] = {"_class_path": checkpoint["navpose"]["policy"], **hparams}
    imitation = checkpoint.get("imitation")
    if imitation is not None:
        dim = int(imitation["goals"].shape[-1])
        empty = torch.zeros(0, dim)
        out["imitation"] = {"round": imitation["round"], "goals": empty, "states": empty.clone(),
                            "world_size": 1, "on_policy": imitation.get("on_policy", True)}
    return out
