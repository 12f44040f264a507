"""Is the car's front/back ambiguity in the data or in the field? Image distance at azimuth a vs a + delta.

    OMP_NUM_THREADS=1 python benchmarks/graf_car_symmetry.py --threads 1

For a few procedural cars of the shipped field's training data (data seed 0, 100 instances, split 0.8/0.1/0.1 as
``navpose data synth --category car --instances 100 --views 24 --size 32 --purpose generator --seed 0`` made them:
training cars = the first ``--train-cars`` of the train split, held-out cars = the first ``--heldout-cars`` of the
test split) this renders, on a grid of azimuths (every 15 deg) and elevations:

* ``real``: the true render (pybullet, the synth's renderer, 32 px, supersample 2, the default light: the mean of
  the synth's random lights; the field was trained on randomly lit views);
* ``field, fitted z``: the shipped field ``G(a, e, z)`` with ONE z per car fitted to ``--fit-views`` of its real
  views at their known poses (Adam on the photometric MSE of random pixels + ``1e-3 |z|^2``, started at the mean
  encoder z of those views): the best code the field has for that car;
* ``field, encoder z``: ``G(a + delta, e, z_enc)`` with z from the checkpoint's encoder applied to the real view at
  the reference azimuth a (what one image tells the field).

For every reference (car, elevation, azimuth a) and delta in 0..180 deg (step 15) it reports the distance between
the image at a and at a + delta of the same source (mean abs difference of images in [-1, 1]; the SSIM+L1 loss of
the policies, ``ssim_l1``), and the cross distance ``loss(G(a + delta), real(a))`` (what GD on a real image sees).
The front/back contrast is ``D(180) / D(15)`` and ``D(180) / D(30)``; ``D(180) <= D(15)`` counts references where
the 180-degree view is as close as a 15-degree turn. Intervals: 95 % bootstrap over cars (the cars are the unit).

Writes ``graf_car_symmetry.{json,md}`` under ``--results``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _provenance import git_commit  # noqa: E402

DELTAS = list(range(0, 181, 15))


def real_grid(instances: list[int], azs: list[float], els: list[float], seed: int) -> torch.Tensor:
    """(cars, E, A, 3, S, S) pybullet renders in [-1, 1], the default light."""
    from navpose_core.data.categories import category_spec
    from navpose_core.data.render import PyBulletRenderer
    from navpose_core.data.shapes import make_instance
    from navpose_core.data.synth import instance_seed
    from navpose_core.data.synth_camera import Intrinsics

    out = []
    with PyBulletRenderer(Intrinsics.chen(32), category_spec("car").distance, 2) as r:
        for inst in instances:
            r.load(make_instance("car", instance_seed(seed, "car", inst).spawn(2)[0]))
            imgs = [[r.render_centred(math.radians(a), math.radians(e))[0] for a in azs] for e in els]
            out.append(torch.from_numpy(np.array(imgs)).permute(0, 1, 4, 2, 3).float() / 127.5 - 1)
    return torch.stack(out)


def centred(az: torch.Tensor, el: torch.Tensor, z: torch.Tensor) -> Any:
    from navpose_core.state import NavState

    n = az.shape[0]
    return NavState(torch.stack([az, el, torch.zeros(n)], 1), torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3).clone(), z)


def field(gen: Any, az_deg: torch.Tensor, el_deg: torch.Tensor, z: torch.Tensor, batch: int = 64) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat([gen.render(centred(torch.deg2rad(az_deg[i:i + batch]), torch.deg2rad(el_deg[i:i + batch]),
                                             z[i:i + batch])) for i in range(0, az_deg.shape[0], batch)])


def fit_car_code(gen: Any, images: torch.Tensor, az_deg: torch.Tensor, el_deg: torch.Tensor, z0: torch.Tensor,
                 steps: int, rays: int = 256, lr: float = 0.05, prior_weight: float = 1e-3, seed: int = 0) -> torch.Tensor:
    """One z (1, D) for all ``images`` of a car at their known poses (graf_quality's fit, shared over views)."""
    z = z0.clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr)
    g = torch.Generator().manual_seed(seed)
    n, s = images.shape[0], images.shape[-1]
    az, el = torch.deg2rad(az_deg), torch.deg2rad(el_deg)
    for _ in range(steps):
        pix = torch.randint(0, s * s, (n, rays), generator=g)
        pts = torch.stack([pix % s, pix // s], -1).float() * (2.0 / (s - 1)) - 1.0
        pred = gen.render_points(centred(az, el, z.expand(n, -1)), pts)
        target = images.flatten(2).gather(2, pix.unsqueeze(1).expand(n, 3, rays))
        loss = F.mse_loss(pred, target) + prior_weight * z.pow(2).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return z.detach().clamp(-3.0, 3.0)


def distances(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pair mean abs difference and SSIM+L1 loss of (N, 3, S, S) images in [-1, 1]."""
    from navpose_core.losses import loss_by_name

    loss = loss_by_name("ssim_l1")
    l1 = (a - b).abs().mean((1, 2, 3))
    sl = torch.cat([loss(a[i:i + 256], b[i:i + 256]).reshape(-1) for i in range(0, a.shape[0], 256)])
    return l1, sl


def boot_ci(per_car: np.ndarray, stat: Any, reps: int = 2000, seed: int = 0) -> list[float]:
    """95 % bootstrap interval of ``stat`` over cars (axis 0 of ``per_car``)."""
    rng = np.random.default_rng(seed)
    n = per_car.shape[0]
    vals = [stat(per_car[rng.integers(0, n, n)]) for _ in range(reps)]
    return [float(np.percentile(vals, 2.5)), float(np.percentile(vals, 97.5))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train-cars", type=int, default=4)
    ap.add_argument("--heldout-cars", type=int, default=4)
    ap.add_argument("--elevations", default="10,30,50,70")
    ap.add_argument("--fit-steps", type=int, default=200)
    ap.add_argument("--fit-every", type=int, default=45, help="fitted views: every N deg of azimuth, all elevations")
    ap.add_argument("--encoder-every", type=int, default=30, help="encoder reference views: every N deg of azimuth")
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--figure", action="store_true", help="also graf_car_symmetry.png (real vs field at a, a+15, a+180)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    commit = git_commit()
    w0, c0 = time.perf_counter(), time.process_time()
    from navpose_core.data.format import split_ids
    from navpose_graf.generator import GrafGenerator

    splits = split_ids(100, (0.8, 0.1, 0.1), args.data_seed)
    cars = [("train", i) for i in splits["train"][:args.train_cars]] + [("held-out", i) for i in splits["test"][:args.heldout_cars]]
    azs = [float(a) for a in range(-180, 180, 15)]
    els = [float(e) for e in args.elevations.split(",")]
    A, E, C = len(azs), len(els), len(cars)
    real = real_grid([i for _, i in cars], azs, els, args.data_seed)  # (C, E, A, 3, S, S)
    gen = GrafGenerator("car")
    fit_gen = GrafGenerator("car", grad_checkpoint=False)
    az_t = torch.tensor(azs).expand(E, A)
    el_t = torch.tensor(els).unsqueeze(1).expand(E, A)
    step = 15
    fit_idx = [k for k, a in enumerate(azs) if int(a) % args.fit_every == 0]
    enc_idx = [k for k, a in enumerate(azs) if int(a) % args.encoder_every == 0]
    sources = {"real": [], "field, fitted z": [], "field, encoder z": []}
    cross = {"field, fitted z": [], "field, encoder z": []}
    fit_quality = []
    g_fits: list[torch.Tensor] = []
    for c in range(C):
        imgs = real[c].reshape(E * A, *real.shape[-3:])
        azf, elf = az_t.reshape(-1), el_t.reshape(-1)
        z_enc_all = gen.encode(imgs).detach()
        sel = torch.tensor([e * A + k for e in range(E) for k in fit_idx])
        z_fit = fit_car_code(fit_gen, imgs[sel], azf[sel], elf[sel], z_enc_all[sel].mean(0, keepdim=True), args.fit_steps)
        g_fit = field(gen, azf, elf, z_fit.expand(E * A, -1)).reshape(E, A, *imgs.shape[-3:])
        g_fits.append(g_fit)
        fit_quality.append(float((g_fit.reshape(E * A, -1) - imgs.reshape(E * A, -1)).abs().mean()))
        per_src = {k: np.zeros((E, len(enc_idx), len(DELTAS), 2)) for k in sources}
        per_cross = {k: np.zeros((E, len(enc_idx), len(DELTAS), 2)) for k in cross}
        for e in range(E):
            for j, k in enumerate(enc_idx):
                ref_real = real[c, e, k:k + 1]
                others = [(k + d // step) % A for d in DELTAS]
                z_e = z_enc_all[e * A + k:e * A + k + 1]
                g_enc = field(gen, torch.tensor([azs[o] for o in others]), torch.full((len(DELTAS),), els[e]),
                              z_e.expand(len(DELTAS), -1))
                pairs = {"real": (real[c, e, others], ref_real), "field, fitted z": (g_fit[e, others], g_fit[e, k:k + 1]),
                         "field, encoder z": (g_enc, g_enc[:1])}
                for name, (x, ref) in pairs.items():
                    l1, sl = distances(x, ref.expand_as(x))
                    per_src[name][e, j, :, 0], per_src[name][e, j, :, 1] = l1.numpy(), sl.numpy()
                for name, x in (("field, fitted z", g_fit[e, others]), ("field, encoder z", g_enc)):
                    l1, sl = distances(x, ref_real.expand_as(x))
                    per_cross[name][e, j, :, 0], per_cross[name][e, j, :, 1] = l1.numpy(), sl.numpy()
        for k in sources:
            sources[k].append(per_src[k])
        for k in cross:
            cross[k].append(per_cross[k])
        print(f"[sym] car {cars[c]} done, fit mean abs err {fit_quality[-1]:.3f}, "
              f"{time.process_time() - c0:.0f} CPU s", flush=True)
    arr = {k: np.stack(v) for k, v in sources.items()}  # (C, E, R, D, 2)
    carr = {k: np.stack(v) for k, v in cross.items()}
    i15, i30, i180 = DELTAS.index(15), DELTAS.index(30), DELTAS.index(180)
    groups = {"all": list(range(C)), "train": [c for c in range(C) if cars[c][0] == "train"],
              "held-out": [c for c in range(C) if cars[c][0] == "held-out"]}
    summary: dict[str, Any] = {}
    for src, x in {**arr, **{f"cross: {k} vs real": v for k, v in carr.items()}}.items():
        summary[src] = {}
        for gname, idx in groups.items():
            if not idx:
                continue
            xs = x[idx]
            ent: dict[str, Any] = {}
            for m, mname in ((0, "mean_abs_diff"), (1, "ssim_l1")):
                curve = xs[..., m].mean((0, 1, 2))
                per_car = xs[..., m].reshape(len(idx), -1, len(DELTAS))  # (cars, refs, deltas)
                ratio15 = lambda pc: float(pc[..., i180].mean() / pc[..., i15].mean())  # noqa: E731
                ratio30 = lambda pc: float(pc[..., i180].mean() / pc[..., i30].mean())  # noqa: E731
                ent[mname] = {"curve": curve.tolist(),
                              "D180_over_D15": ratio15(per_car), "D180_over_D15_ci95": boot_ci(per_car, ratio15),
                              "D180_over_D30": ratio30(per_car), "D180_over_D30_ci95": boot_ci(per_car, ratio30),
                              "frac_D180_le_D15": float((per_car[..., i180] <= per_car[..., i15]).mean()),
                              "frac_D180_le_D30": float((per_car[..., i180] <= per_car[..., i30]).mean()),
                              "D180_ci95": boot_ci(per_car, lambda pc: float(pc[..., i180].mean())),
                              "D15_ci95": boot_ci(per_car, lambda pc: float(pc[..., i15].mean())),
                              "D30_ci95": boot_ci(per_car, lambda pc: float(pc[..., i30].mean()))}
                # by elevation (all cars of the group)
                ent[mname]["D180_over_D15_by_elevation"] = {
                    str(int(els[e])): float(xs[:, e, :, i180, m].mean() / xs[:, e, :, i15, m].mean()) for e in range(E)}
            summary[src][gname] = ent
    # field vs real, paired by car: (D180/D15 of the field) - (D180/D15 of the real renders)
    paired = {}
    for src in ("field, fitted z", "field, encoder z"):
        for m, mname in ((0, "mean_abs_diff"), (1, "ssim_l1")):
            both = np.stack([arr["real"][..., m].reshape(C, -1, len(DELTAS)), arr[src][..., m].reshape(C, -1, len(DELTAS))], 1)

            def diff(b: np.ndarray) -> float:
                return float(b[:, 1, :, i180].mean() / b[:, 1, :, i15].mean() - b[:, 0, :, i180].mean() / b[:, 0, :, i15].mean())

            paired[f"{src} - real, {mname}, D180/D15"] = {"difference": diff(both), "ci95": boot_ci(both, diff)}
    result = {"command": "OMP_NUM_THREADS=1 python benchmarks/graf_car_symmetry.py " + " ".join(sys.argv[1:]),
              "commit": commit, "cars": [{"group": g, "instance": i} for g, i in cars], "azimuths_deg": azs,
              "elevations_deg": els, "deltas_deg": DELTAS, "fit": {"steps": args.fit_steps, "views_per_car": E * len(fit_idx),
                                                                   "rays": 256, "lr": 0.05, "prior_weight": 1e-3},
              "fit_mean_abs_err_per_car": fit_quality, "reference_azimuths_deg": [azs[k] for k in enc_idx],
              "summary": summary, "paired_field_minus_real": paired,
              "wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0, "load_at_end": os.getloadavg()[0],
              "machine": "shared 2-core CPU, 1 torch thread"}
    args.results.mkdir(parents=True, exist_ok=True)
    if args.figure:
        picture(real, g_fits, cars, azs, els, args.results / "graf_car_symmetry.png")
        result["figure"] = "graf_car_symmetry.png"
    (args.results / "graf_car_symmetry.json").write_text(json.dumps(result, indent=1))
    (args.results / "graf_car_symmetry.md").write_text(markdown(result))
    print(markdown(result))


def picture(real: torch.Tensor, g_fits: list[torch.Tensor], cars: list[tuple[str, int]], azs: list[float],
            els: list[float], out: Path, az0: float = 30.0, el_index: int = 1) -> None:
    """Rows: cars (real, then field with fitted z); columns: azimuth a, a + 15, a + 30, a + 180 (a = az0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k0 = azs.index(az0)
    cols = [0, 15, 30, 180]
    rows = []
    for c, (grp, inst) in enumerate(cars):
        rows.append((f"{grp} {inst}: real", real[c, el_index]))
        rows.append((f"{grp} {inst}: G(fit z)", g_fits[c][el_index]))
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(1.3 * len(cols), 1.2 * len(rows)))
    for ri, (label, imgs) in enumerate(rows):
        for ci, d in enumerate(cols):
            ax = axes[ri, ci]
            img = imgs[(k0 + d // 15) % len(azs)]
            ax.imshow(((img.permute(1, 2, 0) + 1) / 2).clamp(0, 1).numpy(), interpolation="nearest")
            ax.set_xticks([]), ax.set_yticks([])
            if ri == 0:
                ax.set_title(f"a + {d}", fontsize=7)
        axes[ri, 0].set_ylabel(label, fontsize=5)
    fig.suptitle(f"a = {az0:.0f} deg, elevation {els[el_index]:.0f} deg, 32 px", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def markdown(r: dict[str, Any]) -> str:
    s = r["summary"]
    ncar = {g: sum(c["group"] == g for c in r["cars"]) for g in ("train", "held-out")}
    lines = ["# Car front/back ambiguity: in the data or in the field?", "",
             f"Command: `{r['command']}`", "", f"Commit: `{r['commit']}`. {ncar['train']} training + {ncar['held-out']} "
             f"held-out procedural cars (instances {', '.join(str(c['instance']) for c in r['cars'])}), elevations "
             f"{', '.join(str(int(e)) for e in r['elevations_deg'])} deg, reference azimuths every "
             f"{int(r['reference_azimuths_deg'][1] - r['reference_azimuths_deg'][0])} deg; 32 px, images in [-1, 1]. "
             f"Fitted z: one per car on {r['fit']['views_per_car']} real views ({r['fit']['steps']} Adam steps); mean abs "
             f"error of G(fitted z) vs the real grid per car: {', '.join(f'{x:.3f}' for x in r['fit_mean_abs_err_per_car'])}. "
             f"{r['cpu_s']:.0f} CPU s ({r['wall_s']:.0f} s wall, load {r['load_at_end']:.1f}). Intervals: 95 % bootstrap "
             "over cars.", "",
             "## Distance between the views at a and a + delta (same source; all cars)", "",
             "| source | metric | " + " | ".join(str(d) for d in r["deltas_deg"]) + " |",
             "|---|---|" + "---:|" * len(r["deltas_deg"])]
    for src in s:
        for m in ("mean_abs_diff", "ssim_l1"):
            lines.append(f"| {src} | {m} | " + " | ".join(f"{v:.3f}" for v in s[src]["all"][m]["curve"]) + " |")
    lines += ["", "## Front/back contrast: D(180) / D(15) and D(180) / D(30) (1 = a flip looks as different as a "
              "15 / 30 deg turn; < 1 = closer)", "",
              "| source | cars | metric | D(180)/D(15) | D(180)/D(30) | share D(180) <= D(15) | share D(180) <= D(30) | by elevation (D180/D15) |",
              "|---|---|---|---:|---:|---:|---:|---|"]
    for src in s:
        for g in (s[src] if not src.startswith("cross") else ["all"]):
            for m in ("mean_abs_diff", "ssim_l1"):
                e = s[src][g][m]
                lines.append(f"| {src} | {g} | {m} | {e['D180_over_D15']:.2f} [{e['D180_over_D15_ci95'][0]:.2f}, "
                             f"{e['D180_over_D15_ci95'][1]:.2f}] | {e['D180_over_D30']:.2f} [{e['D180_over_D30_ci95'][0]:.2f}, "
                             f"{e['D180_over_D30_ci95'][1]:.2f}] | {100 * e['frac_D180_le_D15']:.0f} % | "
                             f"{100 * e['frac_D180_le_D30']:.0f} % | "
                             + ", ".join(f"{k}: {v:.2f}" for k, v in e["D180_over_D15_by_elevation"].items()) + " |")
    lines += ["", "## Field minus real, D(180)/D(15), paired by car", ""]
    for k, v in r["paired_field_minus_real"].items():
        lines.append(f"- {k}: {v['difference']:+.2f} [{v['ci95'][0]:+.2f}, {v['ci95'][1]:+.2f}]")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
