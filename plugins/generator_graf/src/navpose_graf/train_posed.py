"""Posed training of GRAF's ``ConditionalNeRF`` (auto-decoder / GLO), ``navpose-graf-train --objective posed``.

navpose's datasets have known poses, so the field can be fitted directly: every training instance owns a latent
code ``z = [z_shape | z_app]`` (shape into the density branch, appearance into the colour branch, GRAF's split,
as CodeNeRF, Jang & Agapito, ICCV 2021), optimised jointly with the network by the photometric loss of random ray
batches (``images_per_step`` images x ``rays_per_image`` pixels per step, stratified depths), plus a silhouette
term (accumulated opacity vs the object mask) and a small L2 code regulariser.

The navigation prior: the codes' fitted Gaussian (mean and covariance, shape and appearance blocks separately) is
folded into the network's first z-reading layers (``pts_linears.0``, the skip layer and ``views_linears.0``:
``W z + b`` with ``z = mu + L z'`` becomes ``(W L) z' + (b + W mu)``), so the shipped generator's codes are
``z' ~ N(0, I)`` and ``GrafGenerator.prior()`` is unchanged. The whitened training codes and the fit are stored
in the checkpoint (``code_prior``).

Convention: data = a navpose dataset (``docs/dataset_format.md``) of centred views (purpose ``generator``: in-plane 0,
tx = ty = 0, s = 1); the state's (azimuth, elevation) map to GRAF's camera by :mod:`navpose_graf.camera`; the model
config's camera must match the dataset's intrinsics and distance (checked). Colours in [0, 1] for the loss. The
checkpoint is a navpose-graf dict (``generator`` = ``generator_test`` = the folded field) plus the training state
``posed`` (raw network, codes, optimiser, step), written atomically every ``checkpoint_every`` steps; the same
command resumes it. Every step's randomness comes from ``seed`` and the step index, so a resumed run is identical
to an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor
from tqdm import tqdm

from navpose_core.errors import CheckpointError, ConfigError, DatasetError
from navpose_graf.checkpoint import FORMAT, VERSION, atomic_save, read_checkpoint
from navpose_graf.config import ARCHITECTURE_FIELDS, SCENE_FIELDS, GrafConfig
from navpose_core.io import read_image
from navpose_graf.data import to_tensor
from navpose_graf.generator import render_view_points
from navpose_graf.nerf import ConditionalNeRF
from navpose_graf.rendering import RenderOptions

OBJECTIVE = "posed"


@dataclass(frozen=True)
class PosedConfig:
    """Hyper-parameters of the posed (auto-decoder) recipe.

    Args:
        images_per_step: training images drawn per step.
        rays_per_image: random pixels of each image per step.
        lr: Adam learning rate of the network, decaying exponentially: ``lr * lr_decay ** (step / lr_decay_steps)``
            (independent of the total step count, so a run extended with a larger ``--steps`` continues smoothly).
        code_lr: Adam learning rate of the codes (same decay).
        lr_decay: learning-rate factor per ``lr_decay_steps``.
        lr_decay_steps: steps over which the learning rates fall by ``lr_decay``.
        code_init_std: std of the codes' initialisation.
        code_reg: weight of ``mean ||z||^2`` in the loss.
        mask_weight: weight of the silhouette loss ``mean (acc - mask)^2``.
        val_views: views per training instance held out for the validation PSNR (never trained on).
        val_every: steps between validation renders (0: only at checkpoints).
    """

    images_per_step: int = 8
    rays_per_image: int = 256
    lr: float = 5e-4
    code_lr: float = 1e-3
    lr_decay: float = 0.1
    lr_decay_steps: int = 16000
    code_init_std: float = 0.01
    code_reg: float = 1e-4
    mask_weight: float = 0.1
    val_views: int = 2
    val_every: int = 0

    def __post_init__(self) -> None:
        if self.images_per_step < 1 or self.rays_per_image < 1:
            raise ConfigError(f"PosedConfig needs images_per_step >= 1 and rays_per_image >= 1, got "
                              f"{self.images_per_step}, {self.rays_per_image}")
        if not (0.0 < self.lr_decay <= 1.0) or self.lr_decay_steps < 1:
            raise ConfigError(f"PosedConfig needs 0 < lr_decay <= 1 and lr_decay_steps >= 1, got {self.lr_decay}, "
                              f"{self.lr_decay_steps}")
        if self.val_views < 0:
            raise ConfigError(f"PosedConfig.val_views must be >= 0, got {self.val_views}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class PosedData:
    """Training views in memory.

    Convention: images (N, 3, S, S) RGB in [0, 1] on white; masks (N, S, S) in {0, 1}; azimuth, elevation (N,)
    radians; code (N,) index of the view's instance in ``instances``; ``val`` (N,) True for held-out views.
    """

    images: Tensor
    masks: Tensor
    azimuth: Tensor
    elevation: Tensor
    code: Tensor
    instances: list[int]
    val: Tensor
    category_facts: dict[str, Any] | None = None  # the dataset's pose ranges + symmetry (a `--meshes` category)


def load_posed_views(root: str | Path, image_size: int, split: str = "train", val_views: int = 0,
                     config: GrafConfig | None = None, limit_instances: int | None = None) -> PosedData:
    """The centred views of ``split`` of a navpose dataset, checked against the model's camera.

    The last ``val_views`` views (by view index) of every instance are marked as validation views.
    """
    from navpose_core.data.format import read_dataset, split_instances

    root = Path(root)
    meta, records = read_dataset(root)
    keep = split_instances(meta, split)
    if limit_instances is not None:
        keep = keep[: int(limit_instances)]
    if config is not None:
        check_camera(meta, config, root)
    keep_set = set(keep)
    recs = sorted((r for r in records if r.instance in keep_set), key=lambda r: (r.instance, r.view))
    if not recs:
        raise DatasetError(f"{root} has no images in split {split!r}; choose a split with instances")
    bad = [r for r in recs if any(abs(x) > 1e-6 for x in r.state[2:5]) or abs(r.state[5] - 1.0) > 1e-6]
    if bad:
        raise DatasetError(f"{root} holds {len(bad)} non-centred views (in-plane, shift or scale set, e.g. {bad[0].image}); "
                           "posed GRAF training needs a generator dataset: navpose data synth --purpose generator")
    index = {inst: k for k, inst in enumerate(sorted(keep_set & {r.instance for r in recs}))}
    images, masks = [], []
    for r in recs:
        images.append(to_tensor(read_image(root / r.image, "rgb"), image_size).add(1.0).mul(0.5).clamp(0.0, 1.0))
        masks.append(to_tensor(read_image(root / r.mask, "rgb"), image_size)[0].add(1.0).mul(0.5).round())
    views_per = {}
    for r in recs:
        views_per.setdefault(r.instance, []).append(r.view)
    val = torch.tensor([val_views > 0 and r.view in sorted(views_per[r.instance])[-val_views:] for r in recs])
    return PosedData(images=torch.stack(images), masks=torch.stack(masks),
                     azimuth=torch.tensor([r.state[0] for r in recs]), elevation=torch.tensor([r.state[1] for r in recs]),
                     code=torch.tensor([index[r.instance] for r in recs]), instances=sorted(index), val=val,
                     category_facts=category_facts(meta))


def category_facts(meta: dict[str, Any]) -> dict[str, Any] | None:
    """The category name, pose ranges and symmetry a dataset's meta.json records (``navpose data synth --meshes``), or None."""
    if isinstance(meta, dict) and meta.get("pose_ranges") is not None:
        return {"pose_ranges": meta["pose_ranges"], "symmetric": bool(meta.get("symmetric")),
                "category": str(meta.get("category", ""))}
    return None


def check_camera(meta: dict[str, Any], config: GrafConfig, root: Path) -> None:
    """Refuse a model whose camera differs from the dataset's (focal, principal point, distance)."""
    k = meta.get("intrinsics")
    size = int(meta.get("image_size", 0))
    dist = meta.get("distance")
    if k is None or dist is None or size < 1:
        raise DatasetError(f"{root}/meta.json lacks intrinsics, distance or image_size; posed training needs them")
    f_data = float(k[0][0]) / size
    f_model = config.focal(1)
    c_data = float(k[0][2])
    c_model = config.principal(size)
    problems = []
    if abs(f_data - f_model) > 1e-3 * f_data:
        problems.append(f"focal/size {f_model:.4f} vs the data's {f_data:.4f} (fov_deg = 2 atan(size / 2 / focal))")
    if abs(c_data - c_model) > 1e-3:
        problems.append(f"principal point {c_model} vs the data's {c_data} (centred_principal)")
    if abs(float(dist) - config.radius) > 1e-6:
        problems.append(f"radius {config.radius} vs the data's distance {dist}")
    if problems:
        raise ConfigError(f"the GRAF model's camera does not match {root}: " + "; ".join(problems)
                          + ". Use --preset car for `navpose data synth` data, or set the model fields.")


def fit_gaussian(codes: Tensor, eps: float = 1e-6) -> tuple[Tensor, Tensor]:
    """(mean (D,), L (D, D)) with ``cov = L L^T`` (PCA square root ``U sqrt(S)``) of codes (K, D)."""
    mu = codes.mean(0)
    x = codes - mu
    cov = x.T @ x / max(1, codes.shape[0] - 1) + eps * torch.eye(codes.shape[1], dtype=codes.dtype)
    s, u = torch.linalg.eigh(cov)
    return mu, u * s.clamp_min(eps).sqrt()


def fold_prior(state: dict[str, Tensor], config: GrafConfig, mu_s: Tensor, l_s: Tensor, mu_a: Tensor,
               l_a: Tensor) -> dict[str, Tensor]:
    """A state dict whose network reads ``z'`` where the input one read ``z = mu + L z'`` (per z block)."""
    out = {k: v.clone() for k, v in state.items()}
    c0, ds = config.input_ch, config.dim_shape

    def fold(prefix: str, start: int, mu: Tensor, lmat: Tensor) -> None:
        w, b = out[f"{prefix}.weight"], out[f"{prefix}.bias"]
        wz = w[:, start:start + mu.shape[0]]
        out[f"{prefix}.bias"] = b + wz @ mu
        w = w.clone()
        w[:, start:start + mu.shape[0]] = wz @ lmat
        out[f"{prefix}.weight"] = w

    if ds:
        fold("pts_linears.0", c0, mu_s, l_s)
        for i in config.skips:
            fold(f"pts_linears.{i + 1}", c0, mu_s, l_s)
    if config.dim_appearance and config.use_viewdirs:
        fold("views_linears.0", config.netwidth + config.input_ch_views, mu_a, l_a)
    return out


def whiten(codes: Tensor, config: GrafConfig) -> tuple[Tensor, dict[str, Tensor]]:
    """(whitened codes (K, D), the fitted prior) of raw codes (K, D)."""
    ds = config.dim_shape
    mu_s, l_s = fit_gaussian(codes[:, :ds]) if ds else (codes.new_zeros(0), codes.new_zeros(0, 0))
    mu_a, l_a = fit_gaussian(codes[:, ds:]) if config.dim_appearance else (codes.new_zeros(0), codes.new_zeros(0, 0))
    ws = torch.linalg.solve(l_s, (codes[:, :ds] - mu_s).T).T if ds else codes[:, :0]
    wa = torch.linalg.solve(l_a, (codes[:, ds:] - mu_a).T).T if config.dim_appearance else codes[:, :0]
    return torch.cat([ws, wa], 1), {"shape_mean": mu_s, "shape_L": l_s, "app_mean": mu_a, "app_L": l_a}


class PosedTrainer:
    """Network + per-instance codes + Adam; one :meth:`step` = one random ray batch."""

    def __init__(self, config: GrafConfig, posed: PosedConfig, n_codes: int, steps: int, seed: int = 0) -> None:
        self.config, self.posed, self.steps, self.seed = config, posed, int(steps), int(seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.net = ConditionalNeRF(config)
            self.codes = torch.nn.Parameter(torch.randn(n_codes, config.latent_dim) * posed.code_init_std)
        self.opt = torch.optim.Adam([{"params": self.net.parameters(), "lr": posed.lr},
                                     {"params": [self.codes], "lr": posed.code_lr}])
        self.step_index = 0
        self.elapsed_s = 0.0

    def _set_lr(self) -> None:
        factor = self.posed.lr_decay ** (self.step_index / self.posed.lr_decay_steps)
        self.opt.param_groups[0]["lr"] = self.posed.lr * factor
        self.opt.param_groups[1]["lr"] = self.posed.code_lr * factor

    def step(self, data: PosedData, train_index: Tensor) -> dict[str, float]:
        """One optimisation step on views ``train_index``; returns the losses."""
        cfg, p = self.config, self.posed
        rng = torch.Generator().manual_seed(self.seed * 1_000_003 + self.step_index)
        s = data.images.shape[-1]
        pick = train_index[torch.randint(0, train_index.numel(), (p.images_per_step,), generator=rng)]
        pix = torch.randint(0, s * s, (p.images_per_step, p.rays_per_image), generator=rng)
        rows, cols = pix // s, pix % s
        pts = torch.stack([cols, rows], -1).to(torch.float32) * (2.0 / (s - 1)) - 1.0
        b = torch.arange(p.images_per_step).unsqueeze(1)
        target = data.images[pick].permute(0, 2, 3, 1)[b, rows, cols]  # (B, R, 3)
        mask = data.masks[pick][b, rows, cols]  # (B, R)
        z = self.codes[data.code[pick]]
        opts = RenderOptions(near=cfg.near, far=cfg.far, n_samples=cfg.n_samples, white_bkgd=cfg.white_bkgd,
                             chunk=max(cfg.chunk, p.images_per_step * p.rays_per_image), perturb=True,
                             bound_radius=cfg.bound_radius)
        self._set_lr()
        out = render_view_points(self.net, cfg, data.azimuth[pick], data.elevation[pick], z, pts, s, opts,
                                 generator=rng)
        rgb = out.rgb.view(p.images_per_step, p.rays_per_image, 3)
        acc = out.acc.view(p.images_per_step, p.rays_per_image)
        photo = F.mse_loss(rgb, target)
        sil = F.mse_loss(acc, mask)
        reg = z.pow(2).sum(-1).mean()
        loss = photo + p.mask_weight * sil + p.code_reg * reg
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.step_index += 1
        return {"loss": float(loss.detach()), "photo": float(photo.detach()), "mask": float(sil.detach())}

    # ------------------------------------------------------------------------------------------ evaluation
    @torch.no_grad()
    def render_views(self, data: PosedData, index: Tensor) -> Tensor:
        """(N, 3, S, S) renders in [0, 1] of views ``index`` with their instances' codes."""
        cfg = self.config
        s = data.images.shape[-1]
        from navpose_graf.generator import pixel_grid_points

        opts = RenderOptions(near=cfg.near, far=cfg.far, n_samples=cfg.n_samples, white_bkgd=cfg.white_bkgd,
                             chunk=cfg.chunk, bound_radius=cfg.bound_radius)
        outs = []
        for start in range(0, index.numel(), 16):
            idx = index[start:start + 16]
            pts = pixel_grid_points(s, idx.numel(), torch.float32, torch.device("cpu"))
            o = render_view_points(self.net, cfg, data.azimuth[idx], data.elevation[idx], self.codes[data.code[idx]],
                                   pts, s, opts)
            outs.append(o.rgb.view(idx.numel(), s, s, 3).permute(0, 3, 1, 2))
        return torch.cat(outs)

    # ------------------------------------------------------------------------------------------ checkpoints
    def checkpoint_dict(self, info: dict[str, Any], category_facts: dict[str, Any] | None = None) -> dict[str, Any]:
        codes = self.codes.detach().clone()
        white, prior = whiten(codes, self.config) if codes.shape[0] > 1 else (codes, {})
        raw = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        folded = fold_prior(raw, self.config, prior["shape_mean"], prior["shape_L"], prior["app_mean"],
                            prior["app_L"]) if prior else raw
        return {"format": FORMAT, "version": VERSION, "config": self.config.to_dict(), "objective": OBJECTIVE,
                "image_offset": [0.0, 0.0],  # trained on navpose_core.data.synth v2 renders (checkpoint.py)
                "generator": folded, "generator_test": folded, "it": self.step_index, "seed": self.seed,
                "code_prior": {**prior, "codes_whitened": white},
                "posed": {"net": raw, "codes": codes, "optimizer": self.opt.state_dict(), "step": self.step_index,
                          "steps": self.steps, "elapsed_s": self.elapsed_s, "posed_config": self.posed.to_dict()},
                "provenance": info, **({"category_facts": category_facts} if category_facts else {})}

    def load_checkpoint_dict(self, data: dict[str, Any], source: str) -> None:
        st = data.get("posed")
        if not isinstance(st, dict):
            raise CheckpointError(f"{source} is not a resumable posed GRAF checkpoint (no 'posed' training state); "
                                  "write to a new --out path")
        stored = GrafConfig.from_dict(data["config"])
        bad = stored.mismatches(self.config, ARCHITECTURE_FIELDS + SCENE_FIELDS)
        if bad:
            raise CheckpointError(f"cannot resume {source}: its config differs: " + "; ".join(bad)
                                  + ". Use the same preset/model options, or a new --out path.")
        if tuple(st["codes"].shape) != tuple(self.codes.shape):
            raise CheckpointError(f"cannot resume {source}: it has {st['codes'].shape[0]} instance codes, the data "
                                  f"has {self.codes.shape[0]}; use the same data, or a new --out path")
        self.net.load_state_dict(st["net"])
        with torch.no_grad():
            self.codes.copy_(st["codes"])
        self.opt.load_state_dict(st["optimizer"])
        self.step_index = int(st["step"])
        self.elapsed_s = float(st.get("elapsed_s", 0.0))


def masked_psnr(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """(N,) PSNR in dB of images in [0, 1] inside masks (N, S, S)."""
    se = (pred - target).pow(2).mean(1)
    mse = (se * mask).sum((1, 2)) / mask.sum((1, 2)).clamp_min(1)
    return 10 * torch.log10(1.0 / mse.clamp_min(1e-10))


def train_posed(data: str, out: str, config: GrafConfig, posed: PosedConfig | None = None, steps: int = 10000,
                split: str = "train", limit_instances: int | None = None, resume: bool = True,
                checkpoint_every: int = 500, seed: int = 0, progress: bool = True,
                log_every: int = 100) -> Path:
    """Fit the field and per-instance codes to the posed views of ``data``; write the checkpoint ``out``."""
    posed = posed or PosedConfig()
    out_path = Path(out)
    views = load_posed_views(data, config.image_size, split, posed.val_views, config, limit_instances)
    trainer = PosedTrainer(config, posed, len(views.instances), steps, seed)
    if resume and out_path.exists():
        trainer.load_checkpoint_dict(read_checkpoint(out_path), f"checkpoint {str(out_path)!r}")
    train_index = (~views.val).nonzero().squeeze(1)
    val_index = views.val.nonzero().squeeze(1)
    if val_index.numel() > 64:
        val_index = val_index[torch.linspace(0, val_index.numel() - 1, 64).long()]
    info = {"data": str(data), "split": split, "instances": len(views.instances), "train_views": int(train_index.numel()),
            "val_views": int(views.val.sum()), "steps": steps, "seed": seed}

    def validate() -> float:
        if val_index.numel() == 0:
            return float("nan")
        pred = trainer.render_views(views, val_index)
        return float(masked_psnr(pred, views.images[val_index], views.masks[val_index]).mean())

    def save() -> float:
        psnr = validate()
        info.update(val_masked_psnr_db=round(psnr, 2), wall_s=round(trainer.elapsed_s, 1))
        atomic_save(trainer.checkpoint_dict(info, views.category_facts), out_path)
        return psnr

    if trainer.step_index >= steps:
        return out_path
    bar = tqdm(total=steps, initial=trainer.step_index, desc="graf posed", disable=not progress, mininterval=10)
    running: dict[str, float] = {}
    t_last = time.perf_counter()
    while trainer.step_index < steps:
        losses = trainer.step(views, train_index)
        now = time.perf_counter()
        trainer.elapsed_s += now - t_last
        t_last = now
        for k, v in losses.items():
            running[k] = v if k not in running else 0.98 * running[k] + 0.02 * v
        bar.update(1)
        i = trainer.step_index
        if i % log_every == 0:
            bar.set_postfix(loss=f"{running['loss']:.4f}", photo_psnr=f"{-10 * math.log10(max(running['photo'], 1e-10)):.2f}")
        if posed.val_every and i % posed.val_every == 0 and i % checkpoint_every:
            bar.write(f"step {i}: val masked PSNR {validate():.2f} dB")
            t_last = time.perf_counter()
        if i % checkpoint_every == 0 or i >= steps:
            psnr = save()
            bar.write(f"step {i}: checkpoint {out_path} written, val masked PSNR {psnr:.2f} dB, "
                      f"train photo PSNR {-10 * math.log10(max(running['photo'], 1e-10)):.2f} dB, "
                      f"{trainer.elapsed_s:.0f} s of training")
            t_last = time.perf_counter()
    bar.close()
    return out_path
