"""Where the shipped GRAF car draws the principal point, against the fixed renderer (issue 15 / issue 16 item 5).

The car field (``car.pt``) was trained on ``navpose data synth`` renders made before ``navpose_core.data.synth`` v2,
whose pybullet viewport drew everything +0.5 raster px right and 0.5 px up of its labels (32 px images, 2x
supersampling: 1/4 px). This script re-makes views of the car's *training* instances (same data command and seed)
with the fixed renderer (v2) and with the pre-fix projection (v1), renders the field at each view's known pose with
that instance's learned code, and reports the soft-centroid offsets (x right, y down, normalised units,
``align_corners=True``; 1 px at 32 px = 0.0645): field - v2, field - v1 and v1 - v2, each with and without the
generator's ``image_offset`` (the vertical part of the renderer's offset), with none and with the renderer's whole offset, plus the masked L1 of the field against each render.

    OMP_NUM_THREADS=1 python benchmarks/graf_principal_offset.py

Results: ``benchmarks/results/graf_principal_offset.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import git_commit  # noqa: E402

import navpose_core.data.render as render_mod  # noqa: E402


def soft_centroid(image: torch.Tensor) -> np.ndarray:
    """(x, y) centroid of the darkness (1 - mean colour) / 2 of a (3, S, S) image in [-1, 1] on white, normalised."""
    w = ((1.0 - image.mean(0)) / 2.0).clamp_min(0.0)
    g = torch.linspace(-1.0, 1.0, image.shape[-1])
    return np.array([float((w * g[None, :]).sum() / w.sum()), float((w * g[:, None]).sum() / w.sum())])


def synth(out: Path, instances: int, views: int, old: bool) -> Path:
    """The car's generator-data command at a few views per instance, with the fixed (v2) or pre-fix projection."""
    from navpose_core.data.synth import SynthConfig, synthesize
    from principal_offset import old_projection

    saved = render_mod.projection_matrix
    if old:
        render_mod.projection_matrix = old_projection  # PyBulletRenderer looks it up at construction
    try:
        return synthesize(SynthConfig(category="car", out=out, instances=instances, views=views, size=32, seed=0,
                                      purpose="generator"), progress=False)
    finally:
        render_mod.projection_matrix = saved


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--instances", type=int, default=100, help="the car data command's instance count (its split)")
    p.add_argument("--views", type=int, default=2, help="views per instance to compare")
    p.add_argument("--max-instances", type=int, default=40, help="training instances compared")
    p.add_argument("--results", default=str(ROOT / "benchmarks" / "results"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    commit = git_commit()
    from navpose_core.state import NavState
    from navpose_graf.generator import GrafGenerator
    from navpose_graf.train_posed import load_posed_views

    gen = GrafGenerator("car")
    from navpose_graf.generator import shipped_checkpoint
    codes = torch.load(shipped_checkpoint("car"), weights_only=True)["code_prior"]["codes_whitened"]
    from navpose_graf.checkpoint import legacy_render_offset

    legacy = tuple(gen.image_offset)
    settings = {"the generator's image_offset": legacy, "no offset": (0.0, 0.0),
                "the renderer's whole offset": legacy_render_offset(32)}
    rows: dict[str, list[np.ndarray]] = {}
    l1: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        data = {name: load_posed_views(synth(Path(tmp) / name, args.instances, args.views, old), 32, "train",
                                       config=gen.config, limit_instances=args.max_instances)
                for name, old in (("v2", False), ("v1", True))}
        v2, v1 = data["v2"], data["v1"]
        assert torch.equal(v2.code, v1.code) and torch.equal(v2.azimuth, v1.azimuth)
        for offset_name, offset in settings.items():
            gen.image_offset = offset
            for i in range(len(v2.code)):
                state = NavState(torch.tensor([[float(v2.azimuth[i]), float(v2.elevation[i]), 0.0]]),
                                 torch.tensor([[0.0, 0.0, 1.0]]), codes[int(v2.code[i])][None])
                with torch.no_grad():
                    field = gen.render(state)[0]
                img2, img1 = v2.images[i] * 2 - 1, v1.images[i] * 2 - 1
                c_f, c_2, c_1 = soft_centroid(field), soft_centroid(img2), soft_centroid(img1)
                rows.setdefault(f"field - v2 ({offset_name})", []).append(c_f - c_2)
                rows.setdefault(f"field - v1 ({offset_name})", []).append(c_f - c_1)
                mask = ((v2.masks[i] + v1.masks[i]) > 0).float()
                for name, img in (("v2", img2), ("v1", img1)):
                    l1.setdefault(f"field vs {name} ({offset_name})", []).append(
                        float(((field - img).abs().mean(0) * mask).sum() / mask.sum().clamp_min(1.0)))
                if offset_name == "no offset":
                    rows.setdefault("v1 - v2", []).append(c_1 - c_2)
    summary = {k: {"mean": np.mean(v, 0).round(4).tolist(), "median": np.median(v, 0).round(4).tolist(),
                   "ci95_mean": (1.96 * np.std(v, 0, ddof=1) / np.sqrt(len(v))).round(4).tolist()} for k, v in rows.items()}
    l1_summary = {k: {"mean": round(float(np.mean(v)), 4), "n": len(v)} for k, v in l1.items()}
    command = "OMP_NUM_THREADS=1 python benchmarks/graf_principal_offset.py" + "".join(
        f" --{k.replace('_', '-')} {getattr(args, k)}" for k in ("instances", "views", "max_instances")
        if getattr(args, k) != p.get_default(k))
    out = {"command": command, "commit": commit, "views": len(v2.code), "image_offset_legacy": list(legacy),
           "centroid_offsets": summary, "masked_l1": l1_summary}
    res = Path(args.results)
    (res / "graf_principal_offset.json").write_text(json.dumps(out, indent=1))
    lines = ["# GRAF car: principal-point offset against the fixed renderer", "",
             f"Command: `{command}` on commit {commit} (1 thread). {len(v2.code)} training views (the car's data "
             f"command, seed 0, first {args.views} views of {args.max_instances} training instances), the field at "
             f"the known pose with each instance's learned code. Soft-centroid offsets (x right, y down) in normalised "
             f"units (1 px at 32 px = 0.0645; the pre-fix renderer's offset = +0.0161, -0.0161); mean [+- 95 % "
             f"half-width] / median. `image_offset` = {[round(x, 4) for x in legacy]} (what the generator undoes).", "",
             "| pair | mean | +- 95 % | median |", "|---|---|---|---|"]
    for k, v in summary.items():
        lines.append(f"| {k} | {v['mean']} | {v['ci95_mean']} | {v['median']} |")
    lines += ["", "| masked L1 (mean over the union of both masks) | mean | views |", "|---|---:|---:|"]
    lines += [f"| {k} | {v['mean']} | {v['n']} |" for k, v in l1_summary.items()]
    lines.append("")
    (res / "graf_principal_offset.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
