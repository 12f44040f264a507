"""Training the z encoder, command ``navpose-graf-train-encoder``: in the simulator and/or on the real training views.

The generator is fixed. Simulator samples: a pool of centred renderings at poses and z drawn from the
generator's prior is rendered once (rendering dominates the cost). Real samples (``data``, a posed checkpoint's
training dataset): the centred training views of the training cars, each labelled with its car's learned code
(the checkpoint's ``code_prior.codes_whitened``, the z the shipped generator reads); these are the images the
encoder meets at navigation time, where renders of prior samples are not. Every step draws ``batch_size`` images,
a ``real_fraction`` of them real, warps them by a fresh in-plane rotation, scale and shift from the prior
(``navpose_core.warp.similarity_warp``, cheap) and regresses the known z with an MSE loss (Adam); with
``photo_weight`` > 0 the real images add a photometric term: the MSE of ``photo_rays`` random pixels of
``G(known pose and warp, encoder z)`` against the warped view, back-propagated through the fixed field into the
encoder. The pool is re-rendered every ``refresh_every`` steps when set.
The trained encoder is stored in the generator checkpoint (keys ``encoder``, ``encoder_config``,
``encoder_info``), written atomically; the generator then exposes ``encode(image) -> z``.

Convention: images in [-1, 1] RGB; z of the generator's size; the code loss is the mean squared error over z,
the photometric loss the mean squared error of colours in [-1, 1].
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor
from tqdm import tqdm

from navpose_core.errors import CheckpointError, ConfigError, DatasetError
from navpose_core.state import NavState
from navpose_core.warp import similarity_warp
from navpose_graf.checkpoint import atomic_save, read_checkpoint
from navpose_graf.encoder import ConvEncoder, EncoderConfig
from navpose_graf.generator import GrafGenerator


@dataclass
class EncoderFitResult:
    """Losses of an encoder fit: mean training loss of the first and of the last (up to) 5 steps, held-out loss
    (simulator samples); with real views also the held-out code MSE on views of the training cars never used."""

    first_loss: float
    final_loss: float
    heldout_loss: float
    steps: int
    real_heldout_loss: float | None = None


@dataclass
class RealViews:
    """Real training views labelled with their instance codes.

    Convention: images (N, 3, S, S) RGB in [-1, 1], centred (in-plane 0, no shift, scale 1); azimuth, elevation
    (N,) radians; codes (N, D) the z (whitened) of each view's instance; ``heldout`` (N,) views kept out of
    training (the held-out code MSE).
    """

    images: Tensor
    azimuth: Tensor
    elevation: Tensor
    codes: Tensor
    heldout: Tensor


def load_real_views(checkpoint_data: dict, data: str, image_size: int, config, heldout_views: int = 2) -> RealViews:
    """The training views of a posed checkpoint's dataset with the checkpoint's learned (whitened) codes."""
    from navpose_graf.train_posed import load_posed_views

    prior = checkpoint_data.get("code_prior") or {}
    codes = prior.get("codes_whitened")
    if codes is None:
        raise CheckpointError("the checkpoint holds no learned codes (code_prior.codes_whitened): real-view encoder "
                              "training needs a `navpose-graf-train --objective posed` checkpoint")
    info = checkpoint_data.get("provenance") or {}
    views = load_posed_views(data, image_size, str(info.get("split", "train")), heldout_views, config)
    if len(views.instances) != codes.shape[0]:
        raise DatasetError(f"{data} has {len(views.instances)} training instances, the checkpoint learned "
                           f"{codes.shape[0]} codes; pass the dataset the checkpoint was trained on")
    return RealViews(images=views.images * 2.0 - 1.0, azimuth=views.azimuth, elevation=views.elevation,
                     codes=codes.float()[views.code], heldout=views.val)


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


def random_warp(images: Tensor, generator: GrafGenerator, rng: torch.Generator,
                with_state: bool = False) -> Tensor | tuple[Tensor, NavState]:
    s = generator.prior().sample(images.shape[0], generator.latent_dim, generator=rng)
    warped = similarity_warp(images, s.rotation[:, 2], s.translation, fill=generator._fill())
    return (warped, s) if with_state else warped


def photometric_loss(generator: GrafGenerator, z: Tensor, images: Tensor, azimuth: Tensor, elevation: Tensor,
                     warp: NavState, rays: int, rng: torch.Generator) -> Tensor:
    """MSE of ``rays`` random pixels of G(pose, warp, z) against the warped views (gradient to z only)."""
    n, s = images.shape[0], images.shape[-1]
    pix = torch.randint(0, s * s, (n, rays), generator=rng)
    pts = torch.stack([pix % s, pix // s], -1).to(images.dtype) * (2.0 / (s - 1)) - 1.0
    state = NavState(torch.stack([azimuth, elevation, warp.rotation[:, 2]], 1), warp.translation, z)
    pred = generator.render_points(state, pts)
    target = images.flatten(2).gather(2, pix.unsqueeze(1).expand(n, 3, rays))
    return F.mse_loss(pred, target)


def fit_encoder(generator: GrafGenerator, encoder: ConvEncoder, steps: int = 500, batch_size: int = 32,
                lr: float = 1e-3, pool_size: int = 1024, refresh_every: int | None = None, seed: int = 0,
                progress: bool = True, real: RealViews | None = None, real_fraction: float = 0.0,
                photo_weight: float = 0.0, photo_rays: int = 64) -> EncoderFitResult:
    """Train ``encoder`` to regress z (in place) and attach it to the generator.

    ``real_fraction`` of every batch comes from ``real`` (1.0: real views only, no simulator pool is rendered);
    ``photo_weight`` weighs the photometric term on those real images (see the module docstring).
    """
    if encoder.config.latent_dim != generator.latent_dim:
        raise ConfigError(f"encoder latent_dim {encoder.config.latent_dim} != generator latent_dim {generator.latent_dim}")
    if not 0.0 <= real_fraction <= 1.0:
        raise ConfigError(f"real_fraction must lie in [0, 1], got {real_fraction}")
    if real_fraction > 0 and real is None:
        raise ConfigError("real_fraction > 0 needs real views: pass --data (the posed checkpoint's training dataset)")
    if photo_weight < 0 or photo_rays < 1:
        raise ConfigError(f"photo_weight must be >= 0 and photo_rays >= 1, got {photo_weight}, {photo_rays}")
    n_real = int(round(batch_size * real_fraction)) if real is not None else 0
    n_sim = batch_size - n_real
    if n_sim and pool_size < n_sim:
        raise ConfigError(f"pool_size ({pool_size}) must be >= the simulator share of a batch ({n_sim})")
    rng = torch.Generator().manual_seed(seed)
    pool = codes = held = held_codes = None
    if n_sim:
        pool, codes = render_pool(generator, pool_size, rng)
        held_images, held_codes = render_pool(generator, min(256, pool_size), torch.Generator().manual_seed(seed + 1))
        held = random_warp(held_images, generator, torch.Generator().manual_seed(seed + 2))
    train_real = real_held = None
    if real is not None:
        train_real = (~real.heldout).nonzero().squeeze(1)
        real_held = real.heldout.nonzero().squeeze(1)
        if n_real and train_real.numel() == 0:
            raise ConfigError("every real view is held out; lower heldout_views")
    encoder.requires_grad_(True).train()
    opt = torch.optim.Adam(encoder.parameters(), lr=lr)
    losses: list[float] = []
    for step in tqdm(range(steps), desc="encoder", disable=not progress, mininterval=10):
        if n_sim and refresh_every and step and step % refresh_every == 0:
            pool, codes = render_pool(generator, pool_size, rng)
        loss = torch.zeros(())
        if n_sim:
            idx = torch.randint(0, pool.shape[0], (n_sim,), generator=rng)
            images = random_warp(pool[idx], generator, rng)
            loss = loss + F.mse_loss(encoder(images), codes[idx]) * (n_sim / batch_size)
        if n_real:
            assert real is not None and train_real is not None
            ridx = train_real[torch.randint(0, train_real.numel(), (n_real,), generator=rng)]
            images, warp = random_warp(real.images[ridx], generator, rng, with_state=True)
            z = encoder(images)
            loss = loss + F.mse_loss(z, real.codes[ridx]) * (n_real / batch_size)
            if photo_weight > 0:
                loss = loss + photo_weight * photometric_loss(generator, z, images, real.azimuth[ridx],
                                                              real.elevation[ridx], warp, photo_rays, rng)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    encoder.eval()
    with torch.no_grad():
        heldout = float(F.mse_loss(encoder(held), held_codes)) if held is not None else float("nan")
        real_heldout = None
        if real is not None and real_held is not None and real_held.numel():
            rh = random_warp(real.images[real_held], generator, torch.Generator().manual_seed(seed + 3))
            real_heldout = float(F.mse_loss(encoder(rh), real.codes[real_held]))
    generator.set_encoder(encoder)
    k = min(5, len(losses))
    first = sum(losses[:k]) / max(1, k)
    last = sum(losses[-k:]) / max(1, k)
    return EncoderFitResult(first_loss=first, final_loss=last, heldout_loss=heldout, steps=steps,
                            real_heldout_loss=real_heldout)


def train_encoder(checkpoint: str, out: str | None = None, steps: int = 500, batch_size: int = 32, lr: float = 1e-3,
                  pool_size: int = 1024, refresh_every: int | None = None, encoder_size: int | None = None,
                  width: int = 32, seed: int = 0, threads: int | None = None, progress: bool = True,
                  data: str | None = None, real_fraction: float = 0.5, heldout_views: int = 2,
                  photo_weight: float = 0.0, photo_rays: int = 64) -> Path:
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
        data: the navpose dataset a posed checkpoint was trained on: its training views, labelled with the learned
            codes, join the simulator samples (default: simulator samples only).
        real_fraction: share of every batch drawn from ``data`` (1: real views only); ignored without ``data``.
        heldout_views: views per training car kept out of the encoder's training (the real held-out MSE).
        photo_weight: weight of the photometric term on the real images (0: code regression only).
        photo_rays: random pixels per real image of the photometric term.
    """
    if threads is not None:
        torch.set_num_threads(int(threads))
    gen = GrafGenerator(checkpoint, grad_checkpoint=False)
    stored = read_checkpoint(checkpoint)
    real = load_real_views(stored, data, gen.image_size, gen.config, heldout_views) if data else None
    enc = ConvEncoder(EncoderConfig(image_size=encoder_size or gen.image_size, latent_dim=gen.latent_dim, width=width))
    fraction = real_fraction if real is not None else 0.0
    start = time.perf_counter()
    result = fit_encoder(gen, enc, steps, batch_size, lr, pool_size, refresh_every, seed, progress, real, fraction,
                         photo_weight if real is not None else 0.0, photo_rays)
    seconds = time.perf_counter() - start
    stored["encoder"] = enc.state_dict()
    stored["encoder_config"] = enc.config.to_dict()
    stored["encoder_info"] = {"steps": result.steps, "first_loss": result.first_loss, "final_loss": result.final_loss,
                              "heldout_loss": result.heldout_loss, "real_heldout_loss": result.real_heldout_loss,
                              "data": data, "real_fraction": fraction, "photo_weight": photo_weight if real else 0.0,
                              "photo_rays": photo_rays, "batch_size": batch_size, "lr": lr, "pool_size": pool_size,
                              "seed": seed, "wall_s": round(seconds, 1)}
    target = Path(out or checkpoint)
    atomic_save(stored, target)
    real_text = "" if result.real_heldout_loss is None else f", real held-out MSE {result.real_heldout_loss:.4f}"
    print(f"encoder: train loss {result.first_loss:.4f} -> {result.final_loss:.4f}, simulator held-out MSE "
          f"{result.heldout_loss:.4f}{real_text} (z variance is 1); {seconds:.0f} s; written to {target}")
    return target


def main(argv: list[str] | None = None) -> None:
    """``navpose-graf-train-encoder``: see :func:`train_encoder`."""
    from jsonargparse import CLI

    CLI(train_encoder, args=argv, as_positional=False)


if __name__ == "__main__":
    main()
