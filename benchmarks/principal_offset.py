"""Where renders and generators put the principal point (issue 16 item 5): the offsets behind the held-out bias.

For each shipped voxel generator, on 16 centred training views (made like its training data by
``plugins/generator_voxel/tests/test_voxel_scale.py``'s ``centred_renders``: 64 px renders resized to 32, and the
same view rendered at 32 px directly as ``navpose data synth`` does), the mean and median soft-centroid offset
(darkness (1 - mean colour) / 2, normalised units, x right, y down; 1 px at 32 px = 0.0645) of: the direct render
vs the resized one (the dataset camera against the generator's training camera), the generator at the true
rotation and z = E(render) vs each. ``--before`` runs the pre-fix renderer (principal point at OpenGL's pixel edge)
and the generators without their ``image_offset``, for comparison.

    OMP_NUM_THREADS=1 python benchmarks/principal_offset.py
    OMP_NUM_THREADS=1 python benchmarks/principal_offset.py --before

Results: ``benchmarks/results/principal_offset[_before].{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "plugins" / "generator_voxel" / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import git_commit  # noqa: E402

import navpose_core.data.render as render_mod  # noqa: E402


def old_projection(intr, supersample: int = 1) -> list[float]:
    """The pre-fix projection: principal point at OpenGL's pixel-edge centre R / 2 (TinyRenderer: +0.5 / -0.5 px)."""
    size = intr.size * supersample
    f = intr.focal * supersample
    c = (size - 1) / 2.0 + 0.5
    far, near = render_mod.FAR, render_mod.NEAR
    m = np.array([[2 * f / size, 0, 1 - 2 * c / size, 0], [0, 2 * f / size, 2 * c / size - 1, 0],
                  [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)], [0, 0, -1, 0]])
    return m.T.reshape(-1).tolist()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--before", action="store_true", help="the pre-fix renderer and generators without image_offset")
    p.add_argument("--views", type=int, default=16)
    p.add_argument("--results", default="benchmarks/results")
    args = p.parse_args(argv)
    commit = git_commit()
    torch.set_num_threads(1)
    if args.before:
        render_mod.projection_matrix = old_projection  # PyBulletRenderer looks it up at construction
    import test_voxel_scale as scale_test  # noqa: E402  (after the patch: it builds renderers lazily)
    from navpose_core.state import NavState
    from navpose_voxel.generator import VoxelGenerator

    rows = []
    for name in ("mug", "laptop", "bottle"):
        gen = VoxelGenerator(name)
        if args.before:
            gen.image_offset = (0.0, 0.0)
        pairs = {"direct - resized": [], "G - resized": [], "G - direct": []}
        for rotation, resized, direct in scale_test.centred_renders(name, gen.image_size, scale_test.DATA_SEEDS[name],
                                                                    count=args.views):
            with torch.no_grad():
                image = gen.render(NavState(rotation, torch.tensor([[0.0, 0.0, 1.0]]), gen.encode(resized[None])))[0]
            c_g, c_r, c_d = (scale_test.soft_centroid(x) for x in (image, resized, direct))
            pairs["direct - resized"].append(c_d - c_r)
            pairs["G - resized"].append(c_g - c_r)
            pairs["G - direct"].append(c_g - c_d)
        rows.append({"checkpoint": name, **{k: {"mean": np.mean(v, 0).round(4).tolist(),
                                                 "median": np.median(v, 0).round(4).tolist()} for k, v in pairs.items()}})
    command = "OMP_NUM_THREADS=1 python benchmarks/principal_offset.py" + (" --before" if args.before else "")
    stem = "principal_offset" + ("_before" if args.before else "")
    res = Path(args.results)
    (res / f"{stem}.json").write_text(json.dumps({"command": command, "commit": commit, "rows": rows}, indent=1))
    lines = [f"# Principal-point offsets{' (before the fix)' if args.before else ''}", "",
             f"Command: `{command}` on commit {commit} (1 thread, shared 2-core CPU). Soft-centroid offsets (x, y) in "
             f"normalised units (1 px at 32 px = 0.0645), {args.views} centred training views per generator.", "",
             "| checkpoint | direct - resized: mean / median | G - resized: mean / median | G - direct: mean / median |",
             "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['checkpoint']} | " + " | ".join(f"{r[k]['mean']} / {r[k]['median']}" for k in
                                                            ("direct - resized", "G - resized", "G - direct")) + " |")
    lines.append("")
    (res / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
