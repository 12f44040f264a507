"""Tiny meshes written by trimesh for the mesh-category tests (``navpose data synth --meshes``)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import pytest


def write_tiny_meshes(root: Path, bad: bool = True) -> Path:
    """A folder of z-up meshes in the layouts ``--meshes`` reads, and (``bad``) files it must skip.

    Good: two boxes (OBJ, default colour; PLY with vertex colours), a textured box (GLB), a cylinder (STL), and a
    mug (a cylinder with a torus handle toward +x, face colours) in ShapeNet's ``<id>/models/model_normalized.obj``.
    Bad: an unreadable OBJ, an empty PLY, a point cloud, a mesh with a NaN vertex, one collapsed to a point.
    """
    import trimesh
    from PIL import Image

    root.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(0.6, 0.4, 1.0)).export(root / "box_a.obj")
    box = trimesh.creation.box(extents=(0.8, 0.5, 0.5))
    box.visual.vertex_colors = np.where(box.vertices[:, 2:3] > 0, [220, 30, 30, 255], [30, 30, 220, 255]).astype(np.uint8)
    box.export(root / "box_b.ply")
    tex_box = trimesh.creation.box(extents=(0.5, 0.5, 0.8))
    tex_box = tex_box.subdivide()  # its own vertices per face corner are not needed: a planar UV map will do
    texture = np.zeros((16, 16, 3), np.uint8)
    texture[:8] = (250, 200, 0)  # top half of the image (v > 0.5): yellow
    texture[8:] = (0, 120, 250)  # bottom half: blue
    uv = np.stack([tex_box.vertices[:, 0] / 0.5 + 0.5, tex_box.vertices[:, 2] / 0.8 + 0.5], axis=1)
    tex_box.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(texture))
    tex_box.export(root / "textured.glb")
    trimesh.creation.cylinder(radius=0.3, height=1.0, sections=16).export(root / "can.stl")
    body = trimesh.creation.cylinder(radius=0.35, height=0.9, sections=16)
    handle = trimesh.creation.torus(major_radius=0.22, minor_radius=0.05, major_sections=12, minor_sections=6)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([0.4, 0.0, 0.0])
    mug = trimesh.util.concatenate([body, handle])
    mug.visual.face_colors = [30, 160, 60, 255]
    (root / "mug1" / "models").mkdir(parents=True, exist_ok=True)
    mug.export(root / "mug1" / "models" / "model_normalized.obj")
    if bad:
        (root / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
        (root / "empty.ply").write_bytes(b"")
        trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(root / "points.ply")
        (root / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
        (root / "point.obj").write_text("v 0.5 0.5 0.5\nv 0.5 0.5 0.5\nv 0.5 0.5 0.5\nf 1 2 3\n")
    return root


@pytest.fixture(scope="session")
def tiny_meshes(tmp_path_factory) -> Path:
    return write_tiny_meshes(tmp_path_factory.mktemp("meshes") / "meshes")


@pytest.fixture
def mesh_writer() -> Callable[..., Path]:
    return write_tiny_meshes
