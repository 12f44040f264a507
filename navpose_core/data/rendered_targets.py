"""Rendered training targets: posed renders of training instances, to mix into imitation training.

The paper trains the policy on the generator's own images only. navpose's renderer (``navpose data synth
--purpose navigation``) makes images of real meshes with known poses, so the expert's pose label is exact for
them too (the residual from the state to the render's pose); only the render's latent z is unknown, so these
samples carry no z label (the eq. 5 z term is left out for them). :class:`RenderedTargets` holds the
training split of such a dataset in memory; the imitation aggregate draws targets from it.

Convention: ``images`` (N, 3, S, S) float16 CPU RGB in [-1, 1] on white, S the generator's image size (the
dataset is resized with :class:`~navpose_core.data.datamodule.NavposeDataset`'s area averaging when it differs);
``poses`` (N, 6) float32 (azimuth, elevation, in-plane, tx, ty, s) as in the dataset records, the state
convention of :mod:`navpose_core.state`. Only the ``split`` given is read (default ``train``): a held-out split
never enters training.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from navpose_core.data.datamodule import NavposeDataset
from navpose_core.errors import ConfigError


@dataclass(frozen=True)
class RenderedTargets:
    """Images and exact poses of rendered training targets (see the module convention)."""

    images: Tensor
    poses: Tensor
    root: str = ""
    instances: tuple[int, ...] = ()

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def draw(self, n: int, rng: torch.Generator) -> Tensor:
        """n indices drawn uniformly with replacement (CPU, from ``rng``)."""
        return torch.randint(len(self), (n,), generator=rng)


def load_rendered_targets(root: str | Path, image_size: int, category: str | None = None,
                          split: str = "train") -> RenderedTargets:
    """The ``split`` of a navpose dataset folder as :class:`RenderedTargets` at ``image_size`` pixels.

    Refuses a dataset of another category than the generator's (``category``) and an empty split.
    """
    path = Path(root)
    if not (path / "meta.json").exists():
        raise ConfigError(f"rendered_targets: {path} is not a navpose dataset (no meta.json); make one with "
                          "`navpose data synth --category CATEGORY --purpose navigation --split 1,0,0 --out DIR`")
    ds = NavposeDataset(path, split, image_size=int(image_size))
    if category and ds.category and ds.category != category:
        raise ConfigError(f"rendered_targets: {path} holds {ds.category!r} renders, the generator is {category!r}; "
                          f"synthesize {category} instances")
    if len(ds) == 0:
        raise ConfigError(f"rendered_targets: {path} has no {split!r} images; synthesize it with --split 1,0,0")
    items = [ds[i] for i in range(len(ds))]
    images = torch.stack([it["image"] for it in items]).to(torch.float16)
    poses = torch.stack([it["state"] for it in items]).float()
    return RenderedTargets(images, poses, str(path), tuple(ds.instances))
