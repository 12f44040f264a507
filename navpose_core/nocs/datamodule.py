"""REAL275 for ``navpose test``: detections in, NOCS ``results_*.pkl`` out, scored by the NOCS protocol.

``navpose test --generator voxel --generator.checkpoint laptop --policy dagger+gd --ckpt_path ... \\
    --data navpose_core.nocs.datamodule.Real275DataModule --data.root /data/nocs``

Every detection of the generator's category is cropped as the reference code does, navigated, and
its final state converted to a camera-frame pose (REAL275 intrinsics, the category's mean scale).
At the end the predictions are exported as NOCS result files (detections of other classes get zero
poses, as the paper's code writes them) into ``<report dir>/results/`` and scored there, so
``navpose score <report dir>/results`` reproduces the reported numbers.

Under DDP (``--trainer.strategy ddp``, ``ddp_spawn``, ``ddp_fork``, torchrun, SLURM) every process reads the
detections and navigates its own batches (rank r: batches r, r + W, ... of the one-process order), the final
states are gathered through torchmetrics, and rank 0 alone writes one result file per image and the report: the
same files and numbers as one process.

Convention: batches are ``{"image": (B, 3, S, S) crops RGB in [-1, 1], "detection": (B,) indices}``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from navpose_core.crop_camera import CATEGORY_MEAN_SCALES, REAL275_INTRINSICS, crop_state_to_camera_pose, pose_matrix
from navpose_core.data.sharding import evaluation_sampler
from navpose_core.errors import ConfigError
from navpose_core.nocs.real275 import Detection, Real275Dataset
from navpose_core.report import PolicyEvaluation
from navpose_core.state import NavState


class _Detections(Dataset):
    def __init__(self, detections: list[Detection]) -> None:
        self.detections = detections

    def __len__(self) -> int:
        return len(self.detections)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return {"image": self.detections[index].crop, "detection": index}


class Real275DataModule(L.LightningDataModule):
    """REAL275 test images with Chen et al.'s detections (``root`` holds ``nocs_det/`` and ``real_test/``).

    Args:
        root: the dataset folder.
        categories: categories to evaluate (default: the generator's category).
        skip: evaluate every ``skip``-th image (the paper's code used 20 by default; navpose uses 1).
        on_error: ``raise`` on a bad file, or ``skip`` it and count it in the report.
        compat: score with the reference scorer's defects (see ``navpose_core.metrics.nocs_scorer``).
        batch_size: detections per batch.
    """

    def __init__(self, root: str, categories: list[str] | None = None, skip: int = 1, on_error: str = "raise",
                 compat: bool = False, batch_size: int = 32) -> None:
        super().__init__()
        self.root = root
        self.categories = categories
        self.skip = skip
        self.on_error = on_error
        self.compat = compat
        self.batch_size = batch_size
        self.dataset: Real275Dataset | None = None
        self.detections: list[Detection] = []

    def setup(self, stage: str) -> None:
        model = self.trainer.lightning_module if self.trainer is not None else None
        generator = getattr(model, "generator", None)
        if generator is None:
            raise ConfigError("Real275DataModule needs a navpose policy module with a generator")
        categories = self.categories or [generator.category]
        self.dataset = Real275Dataset(Path(self.root), categories=categories, size=generator.image_size,
                                      skip=self.skip, on_error=self.on_error)
        self.detections = list(self.dataset.iter_detections())
        if not self.detections:
            raise ConfigError(f"no detections of {categories} under {self.root}")

    def test_dataloader(self) -> DataLoader:
        """In detection order; under DDP each rank its own batches (no padding repeats: ``data.sharding``)."""
        data = _Detections(self.detections)
        return DataLoader(data, batch_size=self.batch_size,
                          sampler=evaluation_sampler(data, self.trainer, self.batch_size, "REAL275 detections"))

    def score_predictions(self, indices: torch.Tensor, states: NavState, policy: str,
                          out_dir: Path) -> list[PolicyEvaluation]:
        """Export the final states as NOCS result files under ``out_dir/results`` and score them."""
        from navpose_core.metrics.nocs_scorer import score_folder
        from navpose_core.nocs.evaluations import evaluations_from_score
        from navpose_core.nocs.export import write_result

        assert self.dataset is not None
        poses: dict[str, dict[int, np.ndarray]] = {}
        records: dict[str, Any] = {}
        for k, idx in enumerate(indices.tolist()):
            det = self.detections[idx]
            scale = CATEGORY_MEAN_SCALES[det.category]
            R, t = crop_state_to_camera_pose(states.index(k), det.crop_info, REAL275_INTRINSICS, scale)
            name = det.image.name
            poses.setdefault(name, {})[det.det_index] = pose_matrix(R, t)[0].detach().cpu().numpy()
            records[name] = det.image.record
        results = out_dir / "results"
        for image in self.dataset.files:  # every image gets a result file (zero poses where nothing was evaluated)
            name = image.name
            if name not in records:
                loaded = self.dataset.load(self.dataset.files.index(image))
                if loaded is None:
                    continue
                records[name] = loaded.record.record
            write_result(records[name], poses.get(name, {}), results, name)
        score = score_folder(results, compat=self.compat)
        categories = sorted({d.category for d in self.detections})
        evaluations = evaluations_from_score(score, policy, categories)
        for ev in evaluations:
            ev.skipped = len(self.dataset.skipped)
        return evaluations
