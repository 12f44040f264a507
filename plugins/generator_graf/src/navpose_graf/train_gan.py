"""Training GRAF from unposed images (Lightning), command ``navpose-graf-train`` (``--objective gan``; the posed
recipe, ``--objective posed``, is :mod:`navpose_graf.train_posed`).

GRAF's recipe (``docs/original_code.md`` §2): poses drawn only from the known pose distribution
(u, v of the config, uniform on the sphere), z ~ N(0, I); fake 32 x 32 patches rendered through the
scale-annealed patch sampler with stratified depths and annealed density noise; real patches from the same
sampler; non-saturating GAN loss, R1 penalty 10 on real patches; RMSprop (alpha 0.99, eps 1e-8, lr_g 5e-4,
lr_d 1e-4), MultiStepLR(gamma 0.5); EMA generator (beta 0.999) used for rendering.

One rendering per iteration serves both updates: D is updated on the detached patches, then G through the
updated D on the same patches (GAN_stability renders a fresh batch for G; the gradient is distributed the
same, and this halves the rendering cost).

Convention: checkpoints are navpose-graf dicts (:mod:`navpose_graf.checkpoint`), written atomically every
``checkpoint_every`` steps and at the end, with the model config embedded; ``resume`` continues from the
file at ``out`` and refuses a different architecture or scene.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from navpose_core.errors import CheckpointError, ConfigError, DatasetError
from navpose_graf.camera import sphere_to_state, uv_to_angles
from navpose_graf.checkpoint import FORMAT, VERSION, atomic_save, read_checkpoint
from navpose_graf.config import ARCHITECTURE_FIELDS, SCENE_FIELDS, GrafConfig, preset as get_preset
from navpose_graf.data import ImageFolderDataset
from navpose_graf.discriminator import PatchDiscriminator
from navpose_graf.generator import render_view_points
from navpose_graf.nerf import ConditionalNeRF
from navpose_graf.patches import PatchSampler, extract_patches
from navpose_graf.rendering import RenderOptions
from navpose_graf.train_posed import PosedConfig, train_posed

OBJECTIVES: tuple[str, ...] = ("gan", "posed")


@dataclass(frozen=True)
class GanConfig:
    """GAN hyper-parameters (GRAF defaults).

    Args:
        batch_size: images per step (GRAF: 8).
        lr_g: generator RMSprop learning rate.
        lr_d: discriminator RMSprop learning rate.
        reg_param: R1 weight on real patches.
        ema_beta: EMA decay of ``generator_test``.
        patch_size: side of the patches (GRAF: 32 = ``N_samples 1024``).
        min_scale: smallest patch scale after annealing.
        max_scale: largest patch scale.
        scale_anneal: annealing rate of the patch scale.
        ndf: discriminator width (GRAF: 64).
        raw_noise_std: initial density-noise std (annealed linearly to 0).
        noise_anneal_steps: steps over which the density noise decays (GRAF: 5000).
        milestones: steps where the learning rates halve.
        lr_gamma: learning-rate factor at each milestone.
    """

    batch_size: int = 8
    lr_g: float = 5e-4
    lr_d: float = 1e-4
    reg_param: float = 10.0
    ema_beta: float = 0.999
    patch_size: int = 32
    min_scale: float = 0.25
    max_scale: float = 1.0
    scale_anneal: float = 0.0025
    ndf: int = 64
    raw_noise_std: float = 1.0
    noise_anneal_steps: int = 5000
    milestones: tuple[int, ...] = (50000, 100000, 200000)
    lr_gamma: float = 0.5

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ConfigError(f"GanConfig.batch_size must be >= 1, got {self.batch_size}")
        if not (0.0 <= self.ema_beta < 1.0):
            raise ConfigError(f"GanConfig.ema_beta must be in [0, 1), got {self.ema_beta}")
        if not (0.0 < self.min_scale <= self.max_scale <= 1.0):
            raise ConfigError(f"GanConfig needs 0 < min_scale <= max_scale <= 1, got {self.min_scale}, {self.max_scale}")

    def sampler(self) -> PatchSampler:
        return PatchSampler(self.patch_size, self.min_scale, self.max_scale, self.scale_anneal)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["milestones"] = list(self.milestones)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "GanConfig":
        d = dict(data)
        d["milestones"] = tuple(d.get("milestones", ()))
        return cls(**d)


def sample_poses(config: GrafConfig, batch: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
    """(azimuth, elevation) (B,), (B,) radians from GRAF's pose distribution: u, v uniform in the config's ranges."""
    u0, u1 = config.u_range
    v0, v1 = config.v_range
    u = u0 + (u1 - u0) * torch.rand(batch, generator=generator)
    v = v0 + (v1 - v0) * torch.rand(batch, generator=generator)
    return sphere_to_state(*uv_to_angles(u, v))


def compute_grad2(d_out: Tensor, x_in: Tensor) -> Tensor:
    """Per-sample squared gradient norm of D's output w.r.t. its input (GAN_stability ``compute_grad2``)."""
    (grad,) = torch.autograd.grad(d_out.sum(), x_in, create_graph=True, retain_graph=True, only_inputs=True)
    return grad.pow(2).reshape(grad.shape[0], -1).sum(1)


class GrafGAN(L.LightningModule):
    """GRAF's generator (``generator`` + EMA ``generator_test``) and patch discriminator, trained adversarially."""

    def __init__(self, config: GrafConfig, gan: GanConfig, seed: int = 0) -> None:
        super().__init__()
        self.config, self.gan, self.seed = config, gan, seed
        self.automatic_optimization = False
        self.generator = ConditionalNeRF(config)
        self.generator_test = copy.deepcopy(self.generator).requires_grad_(False)
        self.discriminator = PatchDiscriminator(gan.patch_size, gan.ndf)
        self.sampler = gan.sampler()
        self.iteration = 0
        self.target_steps: int | None = None
        self._resume_state: dict[str, Any] | None = None

    # ---------------------------------------------------------------------------------------------- optimisers
    def configure_optimizers(self) -> Any:
        g = torch.optim.RMSprop(self.generator.parameters(), lr=self.gan.lr_g, alpha=0.99, eps=1e-8)
        d = torch.optim.RMSprop(self.discriminator.parameters(), lr=self.gan.lr_d, alpha=0.99, eps=1e-8)
        gs = torch.optim.lr_scheduler.MultiStepLR(g, list(self.gan.milestones), self.gan.lr_gamma)
        ds = torch.optim.lr_scheduler.MultiStepLR(d, list(self.gan.milestones), self.gan.lr_gamma)
        return [g, d], [gs, ds]

    def on_train_start(self) -> None:
        if self._resume_state is None:
            return
        st = self._resume_state
        g_opt, d_opt = self.optimizers()  # type: ignore[misc]
        g_opt.optimizer.load_state_dict(st["g_optimizer"])
        d_opt.optimizer.load_state_dict(st["d_optimizer"])
        gs, ds = self.lr_schedulers()  # type: ignore[misc]
        gs.load_state_dict(st["g_scheduler"])
        ds.load_state_dict(st["d_scheduler"])
        self._resume_state = None

    # ---------------------------------------------------------------------------------------------- one step
    def render_fake(self, batch: int, rng: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Fake patches (B, 3, P, P) in [-1, 1] from G at prior poses and z, plus the patch grids."""
        cfg, p = self.config, self.gan.patch_size
        az, el = sample_poses(cfg, batch, rng)
        z = torch.randn(batch, cfg.latent_dim, generator=rng)
        grids = self.sampler.sample(batch, self.iteration, rng)
        noise = self.gan.raw_noise_std * max(0.0, 1.0 - self.iteration / max(1, self.gan.noise_anneal_steps))
        opts = RenderOptions(near=cfg.near, far=cfg.far, n_samples=cfg.n_samples, white_bkgd=cfg.white_bkgd,
                             chunk=cfg.chunk, perturb=True, raw_noise_std=noise, bound_radius=cfg.bound_radius)
        dev = self.device
        out = render_view_points(self.generator, cfg, az.to(dev), el.to(dev), z.to(dev), grids.view(batch, p * p, 2).to(dev),
                                 cfg.image_size, opts, generator=None)
        fake = (out.rgb * 2 - 1).view(batch, p, p, 3).permute(0, 3, 1, 2)
        return fake, grids

    def training_step(self, batch: Tensor, batch_idx: int) -> None:
        g_opt, d_opt = self.optimizers()  # type: ignore[misc]
        real_images = batch
        b = real_images.shape[0]
        real = extract_patches(real_images, self.sampler.sample(b, self.iteration).to(self.device))
        fake, _ = self.render_fake(b)

        # discriminator: non-saturating BCE + R1 on real patches
        self.discriminator.requires_grad_(True)
        d_opt.zero_grad()
        real.requires_grad_(True)
        d_real = self.discriminator(real)
        loss_real = F.binary_cross_entropy_with_logits(d_real, torch.ones_like(d_real))
        r1 = self.gan.reg_param * compute_grad2(d_real, real).mean()
        d_fake = self.discriminator(fake.detach())
        loss_fake = F.binary_cross_entropy_with_logits(d_fake, torch.zeros_like(d_fake))
        self.manual_backward(loss_real + r1 + loss_fake)
        d_opt.step()

        # generator: non-saturating loss through the updated discriminator
        self.discriminator.requires_grad_(False)
        g_opt.zero_grad()
        d_gen = self.discriminator(fake)
        loss_g = F.binary_cross_entropy_with_logits(d_gen, torch.ones_like(d_gen))
        self.manual_backward(loss_g)
        g_opt.step()
        self.update_ema()
        for sch in self.lr_schedulers():  # type: ignore[union-attr]
            sch.step()
        self.iteration += 1
        if self.target_steps is not None and self.iteration >= self.target_steps:
            self.trainer.should_stop = True
        self.log_dict({"loss_g": loss_g.detach(), "loss_d": (loss_real + loss_fake).detach(), "r1": r1.detach()},
                      prog_bar=True, on_step=True, batch_size=b)

    @torch.no_grad()
    def update_ema(self) -> None:
        beta = self.gan.ema_beta
        for p_test, p in zip(self.generator_test.parameters(), self.generator.parameters()):
            p_test.mul_(beta).add_(p.detach(), alpha=1 - beta)

    # ---------------------------------------------------------------------------------------------- checkpoints
    def checkpoint_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"format": FORMAT, "version": VERSION, "config": self.config.to_dict(),
                               "image_offset": [0.0, 0.0],  # trained on current images (checkpoint.py)
                               "gan_config": self.gan.to_dict(), "generator": self.generator.state_dict(),
                               "generator_test": self.generator_test.state_dict(),
                               "discriminator": self.discriminator.state_dict(), "it": self.iteration, "seed": self.seed}
        if self._trainer is not None and self.trainer.optimizers:
            g, d = self.trainer.optimizers
            gs, ds = (c.scheduler for c in self.trainer.lr_scheduler_configs)
            out.update(g_optimizer=g.state_dict(), d_optimizer=d.state_dict(), g_scheduler=gs.state_dict(),
                       d_scheduler=ds.state_dict())
        return out

    def init_generator(self, data: dict[str, Any], config: GrafConfig, source: str) -> None:
        """Start G and its EMA from a trained field (``generator_test``, e.g. a posed checkpoint); D starts fresh."""
        if data.get("format") != FORMAT or "generator_test" not in data:
            raise CheckpointError(f"{source} is not a navpose-graf checkpoint with a trained field ('generator_test')")
        bad = GrafConfig.from_dict(data["config"]).mismatches(config, ARCHITECTURE_FIELDS + SCENE_FIELDS)
        if bad:
            raise CheckpointError(f"cannot start from {source}: its config differs: " + "; ".join(bad))
        self.generator.load_state_dict(data["generator_test"])
        self.generator_test.load_state_dict(data["generator_test"])

    def load_checkpoint_dict(self, data: dict[str, Any]) -> None:
        self.generator.load_state_dict(data["generator"])
        self.generator_test.load_state_dict(data["generator_test"])
        self.discriminator.load_state_dict(data["discriminator"])
        self.iteration = int(data["it"])
        if "g_optimizer" in data:
            self._resume_state = {k: data[k] for k in ("g_optimizer", "d_optimizer", "g_scheduler", "d_scheduler")}


class GrafCheckpoint(L.Callback):
    """Writes the navpose-graf checkpoint atomically every ``every`` steps and at the end of training."""

    def __init__(self, path: str | Path, every: int = 100) -> None:
        self.path, self.every = Path(path), max(1, int(every))

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: GrafGAN, *args: Any) -> None:
        if pl_module.iteration % self.every == 0:
            atomic_save(pl_module.checkpoint_dict(), self.path)

    def on_train_end(self, trainer: L.Trainer, pl_module: GrafGAN) -> None:
        atomic_save(pl_module.checkpoint_dict(), self.path)


def check_resume(data: dict[str, Any], config: GrafConfig, source: str) -> None:
    """Refuse to continue a checkpoint whose architecture or scene differs from ``config``."""
    if data.get("format") != FORMAT or "discriminator" not in data:
        raise CheckpointError(f"{source} is not a resumable navpose-graf training checkpoint (it lacks "
                              "format/discriminator); write to a new --out path")
    stored = GrafConfig.from_dict(data["config"])
    bad = stored.mismatches(config, ARCHITECTURE_FIELDS + SCENE_FIELDS)
    if bad:
        raise CheckpointError(f"cannot resume {source}: its config differs: " + "; ".join(bad)
                              + ". Use the same preset/model options, or a new --out path.")


def train(data: str, out: str, objective: str = "gan", layout: str = "carla", preset: str = "cpu",
          model: GrafConfig | None = None, gan: GanConfig | None = None, posed: PosedConfig | None = None,
          init: str | None = None, steps: int = 1000, image_size: int | None = None, crop: int | None = 108,
          split: str = "train", limit: int | None = None, resume: bool = True, checkpoint_every: int = 100,
          seed: int = 0, threads: int | None = None, accelerator: str = "auto", progress: bool = True) -> Path:
    """Train a GRAF generator and write its checkpoint.

    ``--objective gan``: GRAF's adversarial recipe on unposed images (any layout). ``--objective posed``: the
    auto-decoder recipe (:mod:`navpose_graf.train_posed`) on a posed navpose dataset (``--layout`` is ignored,
    ``--limit`` counts instances). A GAN run can start from a posed checkpoint's field with ``--init PATH``
    (GAN fine-tuning after posed training).

    Args:
        data: the image folder (posed: a navpose dataset of centred views, ``--purpose generator``).
        out: checkpoint path (navpose-graf format); an existing file is resumed when ``resume``.
        objective: ``gan`` or ``posed``.
        layout: ``carla`` (PNG folder), ``celeba`` (JPG/PNG folder, centre-cropped) or ``navpose`` (dataset format).
        preset: base model config (``cpu`` or ``carla``); ``model`` replaces it entirely when given.
        model: full model config.
        gan: GAN hyper-parameters (default GRAF's; ``batch_size`` 8).
        posed: posed-recipe hyper-parameters (:class:`navpose_graf.train_posed.PosedConfig`).
        init: GAN only: start the generator (and its EMA) from this checkpoint's field (e.g. a posed one).
        steps: total training steps (a resumed run continues up to this count).
        image_size: training resolution (default: the model config's).
        crop: centre-crop side for the ``celeba`` layout.
        split: split of a ``navpose`` dataset.
        limit: use at most this many images.
        resume: continue from ``out`` if it exists (else start over and overwrite).
        checkpoint_every: write the checkpoint every this many steps.
        seed: random seed.
        threads: torch CPU threads (default: torch's).
        accelerator: Lightning accelerator.
        progress: show Lightning's progress bar.
    """
    if objective not in OBJECTIVES:
        raise ConfigError(f"unknown --objective {objective!r}; choose one of {', '.join(OBJECTIVES)}")
    if threads is not None:
        torch.set_num_threads(int(threads))
    config = model or get_preset(preset)
    if image_size is not None:
        config = config.with_render(image_size=image_size)
    if objective == "posed":
        if init is not None:
            raise ConfigError("--init applies to --objective gan (fine-tuning a trained field); drop it for posed training")
        return train_posed(data, out, config, posed, steps, split, limit, resume, checkpoint_every, seed, progress)
    gan = gan or GanConfig()
    out_path = Path(out)
    module = GrafGAN(config, gan, seed)
    if resume and out_path.exists():
        saved = read_checkpoint(out_path)
        check_resume(saved, config, f"checkpoint {str(out_path)!r}")
        module.load_checkpoint_dict(saved)
    elif init is not None:
        module.init_generator(read_checkpoint(init), config, f"checkpoint {init!r}")
    if steps - module.iteration <= 0:
        return out_path
    module.target_steps = steps
    dataset: Dataset[Tensor] = ImageFolderDataset(data, layout, config.image_size, crop, split, limit)
    if len(dataset) < gan.batch_size:  # type: ignore[arg-type]
        raise DatasetError(f"{data} has {len(dataset)} images, fewer than batch_size {gan.batch_size}")  # type: ignore[arg-type]
    L.seed_everything(seed + module.iteration, workers=True, verbose=False)
    loader = DataLoader(dataset, batch_size=gan.batch_size, shuffle=True, drop_last=True, num_workers=0)
    trainer = L.Trainer(max_steps=-1, accelerator=accelerator, devices=1, logger=False, enable_checkpointing=False,
                        callbacks=[GrafCheckpoint(out_path, checkpoint_every)], enable_progress_bar=progress,
                        enable_model_summary=False, max_epochs=-1)
    trainer.fit(module, loader)
    return out_path


def main(argv: list[str] | None = None) -> None:
    """``navpose-graf-train``: see :func:`train` (``--help``, ``--print_config``, ``--config FILE.yaml``)."""
    from jsonargparse import CLI

    CLI(train, args=argv, as_positional=False)


if __name__ == "__main__":
    main()
