"""Synthetic posed category data: procedural instances, headless rendering, the dataset format.

Submodules (imported on demand so ``import navpose_core.data`` stays light):
``categories`` (pose table), ``shapes`` (procedural instances), ``synth_camera`` (intrinsics, state -> R, t of a
synthetic render), ``aggregate`` (the imitation data set),
``render`` (pybullet TinyRenderer), ``format`` (navpose dataset v1), ``chen_hdf5`` (Chen et al.'s layout),
``synth`` (the synthesis pipeline), ``datamodule`` (NavposeDataset, NavposeDataModule),
``augment`` (kornia augmentations), ``cli`` (``navpose data ...``).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CATEGORIES": "categories", "CATEGORY_TABLE": "categories", "CategorySpec": "categories", "category_spec": "categories",
    "make_instance": "shapes", "Instance": "shapes", "Intrinsics": "synth_camera",
    "synth_state_to_camera_pose": "synth_camera",
    "SynthConfig": "synth", "synthesize": "synth", "read_dataset": "format", "Record": "format",
    "NavposeDataset": "datamodule", "NavposeDataModule": "datamodule",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"navpose_core.data.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'navpose_core.data' has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
