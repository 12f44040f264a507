"""Training the z encoder in the simulator, command ``navpose-graf-train-encoder``.

The generator is fixed. A pool of centred renderings at poses and z drawn from the generator's prior is
rendered once (rendering dominates the cost); every step then warps a batch of the pool by a fresh in-plane
rotation, scale and shift from the prior (``navpose_core.warp.similarity_warp``, cheap) and regresses the
known z with an MSE loss (Adam). The pool is re-rendered every ``refresh_every`` steps when set.
The trained encoder is stored in the generator checkpoint (keys ``encoder``, ``encoder_config``,
``encoder_info``), written atomically; the generator then exposes ``encode(image) -> z``.

Convention: images in [-1, 1] RGB; z of the generator's size; the loss is the mean squared error over z.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor
from tqdm import tqdm

from navpose_core.errors import ConfigError
from navpose_core.state import NavState
from navpose_core.warp import similarity_warp
from navpose_graf.checkpoint import atomic_save, read_checkpoint
from navpose_graf.encoder import ConvEncoder, EncoderConfig
from navpose_graf.generator import GrafGenerator


@dataclass
class EncoderFitResult:
    """Losses of an encoder fit: mean training loss of the first and of the last (up to) 5 steps, held-out loss."""

    first_loss: float
    final_loss: float
    heldout_loss: float
    steps: int


@torch.no_grad()
def render_pool(generator: GrafGenerator, size: int, rng: torch.Generator) -> tuple[Tensor, Tensor]:
    """(images (N, 3, S, S) centred (identity warp), z (N, D)) at prior poses and codes."""
    prior = generator.prior()
    images, codes = [], []
    for start in range(0, size, 32):
        b = min(32, size - start)
        s = prior.sample(b, generator.latent_dim, generator=rng)
        centred = NavState(s.rotation * torch.tensor([1.0, 1.0, 0.0]), torch.tensor([[0.0, 0.0, 1.0]]).expand(b, 3), s.latent)
        images.append(generator.render(centred))
        codes.append(s.latent)
    return torch.cat(images), torch.cat(codes)


def random_warp(images: Tensor, generator: GrafGenerator, rng: torch.Generator) -> Tensor:
    s = generator.prior().sample(images.shape[0], generator.latent_dim, generator=rng)
    return similarity_warp(images, s.rotation[:, 2], s.translation, fill=generator._fill())


def fit_encoder(generator: GrafGenerator, encoder: ConvEncoder, steps: int = 500, batch_size: int = 32,
                lr: float = 1e-3, pool_size: int = 1024, refresh_every: int | None = None, seed: int = 0,
                progress: bool = True) -> EncoderFitResult:
    """Train ``encoder`` to regress z from the generator's images (in place) and attach it to the generator."""
    if encoder.config.latent_dim != generator.latent_dim:
        raise ConfigError(f"encoder latent_dim {encoder.config.latent_dim} != generator latent_dim {generator.latent_dim}")
    if pool_size < batch_size:
        raise ConfigError(f"pool_size ({pool_size}) must be >= batch_size ({batch_size})")
    rng = torch.Generator().manual_seed(seed)
    pool, codes = render_pool(generator, pool_size, rng)
    held_images, held_codes = render_pool(generator, min(256, pool_size), torch.Generator().manual_seed(seed + 1))
    held = random_warp(held_images, generator, torch.Generator().manual_seed(seed + 2))
    encoder.requires_grad_(True).train()
    opt = torch.optim.Adam(encoder.parameters(), lr=lr)
    losses: list[float] = []
    for step in tqdm(range(steps), desc="encoder", disable=not progress):
        if refresh_every and step and step % refresh_every == 0:
            pool, codes = render_pool(generator, pool_size, rng)
        idx = torch.randint(0, pool.shape[0], (batch_size,), generator=rng)
        images = random_warp(pool[idx], generator, rng)
        loss = F.mse_loss(encoder(images), codes[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    encoder.eval()
    with torch.no_grad():
        heldout = float(F.mse_loss(encoder(held), held_codes))
    generator.set_encoder(encoder)
    k = min(5, len(losses))
    first = sum(losses[:k]) / max(1, k)
    last = sum(losses[-k:]) / max(1, k)
    return EncoderFitResult(first_loss=first, final_loss=last, heldout_loss=heldout, steps=steps)


def train_encoder(checkpoint: str, out: str | None = None, steps: int = 500, batch_size: int = 32, lr: float = 1e-3,
                  pool_size: int = 1024, refresh_every: int | None = None, encoder_size: int | None = None,
                  width: int = 32, seed: int = 0, threads: int | None = None, progress: bool = True) -> Path:
    """Train a z encoder for the generator in ``checkpoint`` and store it in the checkpoint.

    Args:
        checkpoint: a GRAF checkpoint (navpose layout, or the original layout).
        out: where to write the checkpoint with the encoder (default: ``checkpoint`` itself, atomically).
        steps: optimisation steps.
        batch_size: images per step.
        lr: Adam learning rate.
        pool_size: centred renderings kept in the pool.
        refresh_every: re-render the pool every this many steps (default: never).
        encoder_size: encoder input side (default: the generator's image size).
        width: channels of the encoder's first conv.
        seed: random seed.
        threads: torch CPU threads.
        progress: show a progress bar.
    """
    if threads is not None:
        torch.set_num_threads(int(threads))
    gen = GrafGenerator(checkpoint)
    enc = ConvEncoder(EncoderConfig(image_size=encoder_size or gen.image_size, latent_dim=gen.latent_dim, width=width))
    result = fit_encoder(gen, enc, steps, batch_size, lr, pool_size, refresh_every, seed, progress)
    data = read_checkpoint(checkpoint)
    data["encoder"] = enc.state_dict()
    data["encoder_config"] = enc.config.to_dict()
    data["encoder_info"] = {"steps": result.steps, "first_loss": result.first_loss, "final_loss": result.final_loss,
                            "heldout_loss": result.heldout_loss}
    target = Path(out or checkpoint)
    atomic_save(data, target)
    print(f"encoder: train MSE {result.first_loss:.4f} -> {result.final_loss:.4f}, held-out MSE {result.heldout_loss:.4f}"
          f" (z variance is 1); written to {target}")
    return target


def main(argv: list[str] | None = None) -> None:
    """``navpose-graf-train-encoder``: see :func:`train_encoder`."""
    from jsonargparse import CLI

    CLI(train_encoder, args=argv, as_positional=False)


if __name__ == "__main__":
    main()
