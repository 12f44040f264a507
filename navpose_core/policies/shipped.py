"""The trained policies navpose ships as package data, chosen by name (``--policy.checkpoint mug``).

Convention: a shipped file is ``navpose_core/policies/checkpoints/<policy>_<name>.ckpt`` (``<name>`` is the
generator checkpoint it was trained with, e.g. ``dagger_mug.ckpt`` for the voxel ``mug``), next to
``<policy>_<name>.json`` (its provenance: command, samples, wall time, seed, commit, generator identity); a
plugin's policy ships its files in its own package (the class's ``shipped_checkpoints`` folder, e.g.
``navpose_sac/checkpoints/sac_mug.ckpt``).
A shipped file holds what loading needs: the state dict, hyper-parameters, the ``navpose`` section
(generator identity) and the round counter with an empty aggregate (resuming ``navpose fit`` from it starts a
fresh aggregate; SAC: its step counters without the replay buffer). Every file loads with ``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from navpose_core.errors import CheckpointError

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"


def checkpoint_dirs(policy_class: type | None = None) -> list[Path]:
    """Folders searched for shipped files: navpose_core's, then the policy class's own ``shipped_checkpoints``
    (a plugin's package data, e.g. ``navpose_sac/checkpoints``) when it declares one."""
    dirs = [CHECKPOINTS]
    extra = getattr(policy_class, "shipped_checkpoints", None) if policy_class is not None else None
    if extra is not None and Path(extra).resolve() != CHECKPOINTS:
        dirs.append(Path(extra).resolve())
    return dirs


def shipped_files(policy: str, policy_class: type | None = None) -> dict[str, Path]:
    """Shipped name -> file of ``policy`` (navpose_core's folder wins over a plugin's for the same name)."""
    prefix = f"{policy}_"
    found: dict[str, Path] = {}
    for folder in checkpoint_dirs(policy_class):
        for path in sorted(folder.glob(f"{prefix}*.ckpt")):
            found.setdefault(path.stem[len(prefix):], path)
    return found


def shipped_names(policy: str, policy_class: type | None = None) -> list[str]:
    """Names of the shipped checkpoints of ``policy`` (e.g. ``["bottle", "laptop", "mug"]`` for dagger)."""
    return sorted(shipped_files(policy, policy_class))


def describe_shipped(policy: str, policy_class: type | None = None) -> str:
    """``--policy.checkpoint NAME`` with the shipped names of ``policy``, or '' when none ships."""
    names = shipped_names(policy, policy_class)
    if not names:
        return ""
    return f"--policy.checkpoint NAME (a shipped {policy} policy: {', '.join(names)})"


def resolve_checkpoint(policy: str, value: str, policy_class: type | None = None) -> str:
    """The file of ``--policy.checkpoint VALUE``: a shipped name, else an existing path.

    ``policy_class``: the policy's class, whose ``shipped_checkpoints`` folder (a plugin's) is searched too.

    Raises:
        CheckpointError: neither a shipped name of ``policy`` nor an existing file (one line, listing the names).
    """
    files = shipped_files(policy, policy_class)
    if value in files:
        return str(files[value])
    if Path(value).expanduser().is_file():
        return str(Path(value).expanduser())
    names = ", ".join(sorted(files)) or "none"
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
    sac = checkpoint.get("navpose_sac")
    if sac is not None:
        if "per_rank" in sac:
            raise CheckpointError("a shipped SAC file is written from a one-process run (this checkpoint holds "
                                  f"{sac.get('world_size')} ranks' states)")
        out["navpose_sac"] = {**sac, "replay": None}  # counters and noise state; the replay buffer stays out
    imitation = checkpoint.get("imitation")
    if imitation is not None:
        dim = int(imitation["goals"].shape[-1])
        empty = torch.zeros(0, dim)
        out["imitation"] = {"round": imitation["round"], "goals": empty, "states": empty.clone(),
                            "world_size": 1, "on_policy": imitation.get("on_policy", True)}
    return out
