"""NavposeDataModule applies its augmentation to training batches only (it reads its trainer as ``self.trainer``)."""

from types import SimpleNamespace

import torch

from navpose_core.data.datamodule import NavposeDataModule
from navpose_core.data.synth import SynthConfig, synthesize


def test_augmentation_applies_to_training_batches_only(tmp_path):
    root = synthesize(SynthConfig(category="mug", out=tmp_path / "mug", instances=3, views=1, size=16, seed=0,
                                  purpose="navigation", supersample=1), progress=False)
    dm = NavposeDataModule(root, batch_size=2, augment=lambda images: images * 0 - 1)
    batch = next(iter(dm.train_dataloader()))
    dm.trainer = SimpleNamespace(training=True)  # type: ignore[assignment]
    assert torch.all(dm.on_after_batch_transfer(batch, 0)["image"] == -1)
    dm.trainer = SimpleNamespace(training=False)  # type: ignore[assignment]
    assert torch.equal(dm.on_after_batch_transfer(batch, 0)["image"], batch["image"])
