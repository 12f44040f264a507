"""Training the voxel generator and its encoder (Chen et al.'s recipe) with Lightning.

Command: ``navpose-voxel-train fit --data.root DATA [--model.category mug] [--trainer.max_steps N]
[--model.export_path mug.pt] [--ckpt_path last.ckpt]`` (LightningCLI: ``--print_config``, YAML
configs, loggers, progress bars). The category defaults to the one the dataset's ``meta.json`` names (a
different ``--model.category`` is refused); a dataset made from the user's meshes (``navpose data synth
--meshes``) also passes its pose ranges and symmetry into the export (``category_facts``), so the generator's
prior is that category's. The final weights are exported to the navpose checkpoint format
(``export_path``) at the end of ``fit``; ``navpose-voxel-train export LIGHTNING_CKPT OUT.pt`` exports
any Lightning checkpoint.

Loss: the encoder's z = mu + exp(logvar / 2) * eps from view A; ``lambda_recon * L1(G(z, pose_B), B)``
plus ``lambda_kl * KL(N(mu, sigma) || N(0, I))`` (mean over the batch, summed over z). The original
code computed the KL term but never added it to the loss; here it is applied (weight 0.01).
Adam(betas = (0.5, 0.999)) over G and E jointly.

Convention: images in [-1, 1] in the data's colour order (recorded as ``channel_order`` in the
export); view B's pose is the state rotation (azimuth, elevation) radians, mapped to the original
angle input by :func:`navpose_voxel.mapping.state_to_original`.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any, Literal

import lightning as L
import torch
import torch.nn.functional as F
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.pytorch.cli import LightningCLI
from torch import Tensor
from torch.utils.data import DataLoader

from navpose_core.errors import CheckpointError, ConfigError, DatasetError
from navpose_core.state import NavState
from navpose_voxel.checkpoint import atomic_torch_save, save_checkpoint
from navpose_voxel.config import VoxelConfig
from navpose_voxel.data import ChenHDF5PairDataset, NavposePairDataset
from navpose_voxel.mapping import state_to_original
from navpose_voxel.networks import VoxelEncoder, VoxelGeneratorNet


class VoxelTrainer(L.LightningModule):
    """Chen et al.'s two-view VAE training of the voxel generator ``net_g`` and encoder ``net_e``.

    Args:
        config: the architecture (default: the CPU size).
        category: the category the data shows (stored in the export); None: the dataset's (meta.json).
        lr: Adam learning rate (the original used 3e-3 at batch 256).
        lambda_recon: weight of the L1 reconstruction of view B (10 as the original).
        lambda_kl: weight of the KL term (0.01; the original computed it but did not add it).
        lr_decay_start: fraction of the run after which the learning rate decays linearly to 0
            (the original: half of its epochs); 1.0 disables the decay.
        channel_order: colour order of the training data (navpose folders: rgb; Chen hdf5: bgr).
        export_path: where ``fit`` writes the navpose checkpoint at its end (None: no export).
        export_half: store the export's weights as float16 (as the original checkpoints).
    """

    def __init__(self, config: VoxelConfig = VoxelConfig(), category: str | None = None, lr: float = 1e-3,
                 lambda_recon: float = 10.0, lambda_kl: float = 0.01, lr_decay_start: float = 0.5,
                 channel_order: Literal["rgb", "bgr"] = "rgb", export_path: str | None = None,
                 export_half: bool = True) -> None:
        super().__init__()
        if lr <= 0 or lambda_recon < 0 or lambda_kl < 0 or not 0.0 <= lr_decay_start <= 1.0:
            raise ConfigError(f"need lr > 0, lambdas >= 0, 0 <= lr_decay_start <= 1; got lr={lr}, "
                              f"lambda_recon={lambda_recon}, lambda_kl={lambda_kl}, lr_decay_start={lr_decay_start}")
        self.config = config
        self.save_hyperparameters({"config": config.to_dict(), "category": category, "lr": lr,
                                   "lambda_recon": lambda_recon, "lambda_kl": lambda_kl,
                                   "lr_decay_start": lr_decay_start, "channel_order": channel_order})
        self.category = category
        self.channel_order = channel_order
        self.export_path = export_path
        self.export_half = export_half
        self.net_g = VoxelGeneratorNet(config)
        self.net_e = VoxelEncoder(config)
        self._fit_started = 0.0
        self.category_facts: dict[str, Any] | None = None

    # ---------------------------------------------------------------------------------------------
    def losses(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        a, b, rot_b = batch["A"], batch["B"], batch["rotation_B"]
        d = self.config.latent_dim
        out = self.net_e(a)
        mu, logvar = out[:, :d], out[:, d:]
        z = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)
        n = a.shape[0]
        state = NavState(rot_b, torch.zeros(n, 3, device=a.device), z)
        fake = self.net_g(z, state_to_original(state).angle_deg)
        recon = F.l1_loss(fake, b)
        kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(1)).mean()
        loss = self.hparams.lambda_recon * recon + self.hparams.lambda_kl * kl
        return {"loss": loss, "recon_l1": recon, "kl": kl}

    def training_step(self, batch: dict[str, Tensor], batch_idx: int) -> Tensor:
        out = self.losses(batch)
        self.log_dict({f"train/{k}": v for k, v in out.items()}, prog_bar=True, batch_size=batch["A"].shape[0])
        return out["loss"]

    def validation_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        out = self.losses(batch)
        self.log_dict({f"val/{k}": v for k, v in out.items()}, prog_bar=True, batch_size=batch["A"].shape[0])

    def configure_optimizers(self) -> Any:
        opt = torch.optim.Adam(self.parameters(), lr=self.hparams.lr, betas=(0.5, 0.999))
        total = self.trainer.estimated_stepping_batches if self._trainer is not None else 0
        start = self.hparams.lr_decay_start
        if not total or total == float("inf") or start >= 1.0:
            return opt
        begin = int(start * total)

        def factor(step: int) -> float:
            return 1.0 if step < begin else max(0.0, 1.0 - (step - begin) / max(1, total - begin))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def on_fit_start(self) -> None:
        self._fit_started = time.time()
        self._take_data_category()

    def _take_data_category(self) -> None:
        """The category (and a mesh category's pose ranges and symmetry) from the training data's meta.json."""
        datamodule = getattr(self.trainer, "datamodule", None)
        meta = getattr(getattr(datamodule, "train_set", None), "meta", None)
        named = meta.get("category") if isinstance(meta, dict) else None
        if self.category is None:
            if named is None:
                raise ConfigError("the training data names no category (a Chen hdf5 file): give --model.category NAME")
            self.category = str(named)
        elif named is not None and str(named) != self.category:
            raise ConfigError(f"--model.category {self.category} but the dataset {datamodule.root} holds category "
                              f"{named!r}; drop --model.category or train on that category's data")
        self.hparams["category"] = self.category
        if isinstance(meta, dict) and meta.get("pose_ranges") is not None:
            self.category_facts = {"pose_ranges": meta["pose_ranges"], "symmetric": bool(meta.get("symmetric"))}

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["navpose_category_facts"] = self.category_facts

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.category_facts = checkpoint.get("navpose_category_facts")

    def on_train_end(self) -> None:
        if self.export_path and self.trainer.is_global_zero:
            path = self.export(self.export_path)
            print(f"navpose-voxel: exported {path}")

    def export(self, path: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
        """Write the current weights as a navpose-voxel checkpoint (atomic)."""
        provenance = {"trainer": "navpose_voxel.train.VoxelTrainer", "hparams": dict(self.hparams),
                      "global_step": int(self.global_step) if self._trainer is not None else 0,
                      "train_seconds": round(time.time() - self._fit_started, 1) if self._fit_started else None}
        provenance.update(extra or {})
        return save_checkpoint(path, self.net_g.state_dict(), self.net_e.state_dict(), self.config,
                               self.category or "unknown", channel_order=self.channel_order, provenance=provenance,
                               half=self.export_half, category_facts=self.category_facts)


class VoxelData(L.LightningDataModule):
    """Pairs for :class:`VoxelTrainer` from a navpose dataset folder or a Chen hdf5 file.

    Args:
        root: a navpose dataset folder or a ``.hdf5`` file (Chen et al.'s layout).
        image_size: must equal the model's ``config.image_size``.
        batch_size: pairs per step.
        num_workers: DataLoader workers (0: in the main process; the data is held in memory).
        n_views: views per model (Chen hdf5 only).
        val_models: Chen hdf5 only: how many trailing models form the validation set.
    """

    def __init__(self, root: str, image_size: int = 32, batch_size: int = 32, num_workers: int = 0,
                 n_views: int = 2592, val_models: int = 0) -> None:
        super().__init__()
        self.root = root
        self.image_size = image_size
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.n_views = n_views
        self.val_models = val_models
        self.train_set: Any = None
        self.val_set: Any = None

    def setup(self, stage: str) -> None:
        if self.train_set is not None:
            return
        if str(self.root).endswith((".hdf5", ".h5")):
            import h5py

            with h5py.File(self.root, "r") as f:
                n_models = int(f["images"].shape[0]) // self.n_views
            train = list(range(n_models - self.val_models))
            self.train_set = ChenHDF5PairDataset(self.root, self.n_views, self.image_size, train)
            if self.val_models:
                self.val_set = ChenHDF5PairDataset(self.root, self.n_views, self.image_size,
                                                   list(range(n_models - self.val_models, n_models)))
        else:
            self.train_set = NavposePairDataset(self.root, "train", self.image_size)
            try:
                self.val_set = NavposePairDataset(self.root, "val", self.image_size)
            except DatasetError:
                self.val_set = None

    def train_dataloader(self) -> DataLoader:
        return DataLoader(self.train_set, batch_size=self.batch_size, shuffle=True, drop_last=True,
                          num_workers=self.num_workers, persistent_workers=self.num_workers > 0)

    def val_dataloader(self) -> Any:
        if self.val_set is None:
            return []
        return DataLoader(self.val_set, batch_size=self.batch_size, shuffle=False, num_workers=self.num_workers)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoints written to a temp file in the same folder, then moved into place."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_torch_save(checkpoint, target)


def _config_image_size(config: Any) -> int:
    if isinstance(config, VoxelConfig):
        return config.image_size
    data = config.as_dict() if hasattr(config, "as_dict") else dict(vars(config))
    return VoxelConfig(**data).image_size


class VoxelCLI(LightningCLI):
    """LightningCLI with atomic checkpoints and the data's image size tied to the model's."""

    def add_arguments_to_parser(self, parser: Any) -> None:
        parser.link_arguments("model.config", "data.image_size", compute_fn=_config_image_size)

    def instantiate_trainer(self, **kwargs: Any) -> L.Trainer:
        key = self.config_init.get("subcommand")
        cfg = self.config_init[key] if key else self.config_init
        if not cfg.get("trainer", {}).get("plugins"):
            kwargs.setdefault("plugins", [AtomicCheckpointIO()])
        return super().instantiate_trainer(**kwargs)


def export_lightning(ckpt_path: str, out: str, half: bool = True) -> Path:
    """Export a Lightning checkpoint of :class:`VoxelTrainer` to the navpose-voxel format."""
    if not Path(ckpt_path).is_file():
        raise CheckpointError(f"Lightning checkpoint not found: {ckpt_path!r}")
    data = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    hp = data.get("hyper_parameters", {})
    if "config" not in hp:
        raise CheckpointError(f"{ckpt_path!r} is not a VoxelTrainer checkpoint (no 'config' hyper-parameter)")
    model = VoxelTrainer(VoxelConfig.from_dict(hp["config"]), hp.get("category", "unknown"),
                         channel_order=hp.get("channel_order", "rgb"), export_half=half)
    model.load_state_dict(data["state_dict"], strict=True)
    model.category_facts = data.get("navpose_category_facts")
    return model.export(out, {"global_step": int(data.get("global_step", 0)), "source": str(ckpt_path)})


def main(argv: list[str] | None = None) -> None:
    words = list(sys.argv[1:] if argv is None else argv)
    if words[:1] == ["export"]:
        if len(words) != 3:
            raise SystemExit("usage: navpose-voxel-train export LIGHTNING_CKPT OUT.pt")
        print(export_lightning(words[1], words[2]))
        return
    VoxelCLI(VoxelTrainer, VoxelData, args=argv, save_config_kwargs={"overwrite": True},
             trainer_defaults={"max_epochs": -1, "log_every_n_steps": 20})


if __name__ == "__main__":
    main()
