"""Write a folder of toy "kettle" meshes, as a user's own category would arrive (docs/own_category.md).

Each kettle is a body (a cylinder or a slightly tapered solid of revolution), a torus handle at the back (-x), a
cone spout at the front (+x) and a knob on the lid, in a z-up frame with millimetre units (so ``--up +z`` and the
NOCS normalisation have something to do). The files mix what ``navpose data synth --meshes`` reads: OBJ without
colours, PLY with vertex colours, GLB with a texture, and one ShapeNet-style ``<id>/models/model_normalized.obj``;
one broken file shows the skip rule.

    python examples/own_category/make_meshes.py --out data/kettle_meshes --count 16
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image


def kettle(rng: np.random.Generator) -> trimesh.Trimesh:
    """One kettle, z up, millimetres; the spout points to +x."""
    radius = rng.uniform(60, 90)
    height = rng.uniform(110, 170)
    taper = rng.uniform(0.7, 1.0)
    profile = np.array([[0, 0], [radius, 0], [radius * (0.5 + taper / 2), height * 0.6], [radius * taper, height],
                        [0, height]])
    body = trimesh.creation.revolve(profile, sections=32)  # about z
    handle = trimesh.creation.torus(major_radius=height * 0.3, minor_radius=rng.uniform(6, 10), major_sections=24,
                                    minor_sections=8)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([-radius * 0.95, 0, height * 0.55])
    spout = trimesh.creation.cone(radius=rng.uniform(10, 16), height=radius * rng.uniform(0.7, 1.1), sections=16)
    spout.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2 - rng.uniform(0.3, 0.7), [0, 1, 0]))
    spout.apply_translation([radius * 0.8, 0, height * 0.35])
    knob = trimesh.creation.icosphere(subdivisions=1, radius=rng.uniform(8, 14))
    knob.apply_translation([0, 0, height + 5])
    return trimesh.util.concatenate([body, handle, spout, knob])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--count", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    for i in range(args.count):
        mesh = kettle(rng)
        kind = i % 4
        if kind == 0:  # no colours: --colour (or the default) fills it
            mesh.export(args.out / f"kettle_{i:02d}.obj")
        elif kind == 1:  # vertex colours: a body colour, darker towards the base
            base = rng.uniform(40, 230, 3)
            shade = 0.6 + 0.4 * (mesh.vertices[:, 2:3] - mesh.vertices[:, 2].min()) / np.ptp(mesh.vertices[:, 2])
            mesh.visual.vertex_colors = np.concatenate([np.clip(base * shade, 0, 255), np.full((len(mesh.vertices), 1), 255)],
                                                       axis=1).astype(np.uint8)
            mesh.export(args.out / f"kettle_{i:02d}.ply")
        elif kind == 2:  # a texture: two-tone stripes mapped by height and angle
            tex = np.zeros((64, 64, 3), np.uint8)
            a, b = rng.uniform(30, 240, 3), rng.uniform(30, 240, 3)
            tex[:] = a
            tex[::16] = b
            tex[1::16] = b
            angle = np.arctan2(mesh.vertices[:, 1], mesh.vertices[:, 0]) / (2 * np.pi) + 0.5
            z = (mesh.vertices[:, 2] - mesh.vertices[:, 2].min()) / np.ptp(mesh.vertices[:, 2])
            mesh.visual = trimesh.visual.TextureVisuals(uv=np.stack([angle, z], 1), image=Image.fromarray(tex))
            mesh.export(args.out / f"kettle_{i:02d}.glb")
        else:  # ShapeNet-style folder, face colours
            mesh.visual.face_colors = np.append(rng.uniform(40, 230, 3), 255).astype(np.uint8)
            folder = args.out / f"shapenet_{i:02d}" / "models"
            folder.mkdir(parents=True, exist_ok=True)
            mesh.export(folder / "model_normalized.obj")
    (args.out / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
    print(f"wrote {args.count} kettles and one broken file to {args.out}")


if __name__ == "__main__":
    main()
