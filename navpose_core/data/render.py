"""Headless CPU rendering of procedural instances (and the user's meshes) with pybullet's TinyRenderer.

Why this renderer: pybullet ``ER_TINY_RENDERER`` in ``p.DIRECT`` mode needs no GL context or
display, is a pip wheel already required by navpose, renders a mesh with RGB and a segmentation
mask in one call, and is deterministic (same inputs -> same pixels). A probe of the candidates on a
2-core CPU (raw render calls at 64x64) measured TinyRenderer at ~400 img/s, pyrender/EGL at ~200
(and broken under numpy 2), mitsuba 3 at ~67; moderngl reached ~1000 but is not installed and needs
hand-written shaders. Measured in navpose: 113 img/s render only at 64x64, 51 with 2x supersampling
(``benchmarks/results/synth_render.md``). TinyRenderer has no anti-aliasing, so images are rendered ``supersample`` times larger and
area-averaged down (the mask becomes a coverage alpha).

Convention: the pybullet world frame IS the OpenCV camera frame (x right, y down, z forward); the
view matrix flips it to OpenGL's eye frame (diag(1, -1, -1)); the projection is built from
:class:`~navpose_core.data.synth_camera.Intrinsics` (principal point at the image centre). The object
sits at (0, 0, distance) with rotation ``state_rotation_matrix(az, el, 0)``. Output RGB is uint8
HxWx3 in RGB order, alpha float32 HxW in [0, 1]. A part with a texture is drawn with it (pybullet
samples ``uv`` in OBJ's convention, v = 0 at the image's bottom row; the texture goes through a private
temporary PNG, since pybullet loads textures from files); a double-sided part gets a reversed copy of
its faces (TinyRenderer culls back faces).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb
import torch
from scipy.spatial.transform import Rotation

from navpose_core.data.synth_camera import Intrinsics
from navpose_core.data.shapes import Instance, Part
from navpose_core.errors import InvalidInputError
from navpose_core.geometry import state_rotation_matrix
from navpose_core.io import tensor_to_image, uint8_to_signed
from navpose_core.warp import similarity_warp

NEAR, FAR = 0.05, 20.0
MAX_VERTICES = 131072
"""pybullet's limit on the vertices of one visual shape (``B3_MAX_NUM_VERTICES``): larger parts are split."""


@dataclass(frozen=True)
class Lighting:
    """A directional light. Convention: ``direction`` points from the object toward the light, in
    the camera frame (x right, y down, z forward); coefficients unitless in [0, 1]."""

    direction: tuple[float, float, float] = (0.3, -0.6, -1.0)
    ambient: float = 0.6
    diffuse: float = 0.45
    specular: float = 0.1

    @classmethod
    def sample(cls, rng: np.random.Generator, strength: float = 1.0) -> "Lighting":
        """Random light around the default: ``strength`` 0 gives the default, 1 the full variation."""
        if not 0.0 <= strength <= 1.0:
            raise InvalidInputError(f"lighting strength {strength} must lie in [0, 1]")
        base = cls()
        d = np.array(base.direction) + strength * rng.uniform(-0.8, 0.8, size=3) * np.array([1.0, 1.0, 0.4])
        return cls(direction=(float(d[0]), float(d[1]), float(d[2])),
                   ambient=float(base.ambient + strength * rng.uniform(-0.15, 0.15)),
                   diffuse=float(base.diffuse + strength * rng.uniform(-0.15, 0.15)),
                   specular=float(base.specular + strength * rng.uniform(-0.1, 0.2)))


def projection_matrix(intr: Intrinsics, supersample: int = 1) -> list[float]:
    """OpenGL projection (column-major, 16 floats) of the intrinsics at ``supersample`` x the size.

    Convention: the principal point lands at pixel ((R - 1) / 2, (R - 1) / 2) of the R = size * supersample raster
    (pixel centres at integers), hence at ((S - 1) / 2, (S - 1) / 2) of the area-averaged S-pixel image.
    TinyRenderer's viewport is not OpenGL's: it samples pixel centres at integer window coordinates in x, and its
    row flip puts window y at row R - y (not R - 1 - y). With the OpenGL pixel-edge principal point R / 2 it drew
    everything +0.5 raster px right and 0.5 px up (+0.25 / -0.25 px of a 2x-supersampled image; measured on a
    sphere, ``tests/data/test_render.py``), so the principal point is given in TinyRenderer's coordinates:
    (R - 1) / 2 in x, (R - 1) / 2 + 1 in y.
    """
    size = intr.size * supersample
    f = intr.focal * supersample
    cx = (size - 1) / 2.0  # TinyRenderer: pixel centres at integer window x
    cy = (size - 1) / 2.0 + 1.0  # TinyRenderer: row = R - window y
    m = np.array([
        [2 * f / size, 0.0, 1.0 - 2 * cx / size, 0.0],
        [0.0, 2 * f / size, 2 * cy / size - 1.0, 0.0],
        [0.0, 0.0, -(FAR + NEAR) / (FAR - NEAR), -2 * FAR * NEAR / (FAR - NEAR)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return m.T.reshape(-1).tolist()


VIEW_MATRIX: list[float] = np.diag([1.0, -1.0, -1.0, 1.0]).T.reshape(-1).tolist()


class PyBulletRenderer:
    """Renders one instance at a time in a private pybullet DIRECT client (use as a context manager)."""

    def __init__(self, intrinsics: Intrinsics, distance: float, supersample: int = 2) -> None:
        if supersample < 1:
            raise InvalidInputError(f"supersample {supersample} must be >= 1")
        self.intrinsics = intrinsics
        self.distance = float(distance)
        self.supersample = int(supersample)
        self._client = pb.connect(pb.DIRECT)
        self._bodies: list[int] = []
        self._proj = projection_matrix(intrinsics, supersample)
        self._texture_dir: tempfile.TemporaryDirectory[str] | None = None
        self._textures = 0

    def close(self) -> None:
        if self._client >= 0:
            pb.disconnect(self._client)
            self._client = -1
        if self._texture_dir is not None:
            self._texture_dir.cleanup()
            self._texture_dir = None

    def __enter__(self) -> "PyBulletRenderer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def load(self, instance: Instance) -> None:
        """Replace the scene by ``instance`` (one body per part, or per chunk of a part over pybullet's vertex
        limit; a textured part gets its texture)."""
        pb.resetSimulation(physicsClientId=self._client)
        self._bodies = []
        for part in instance.parts:
            verts, faces, uv = part.vertices, part.faces, part.uv
            textured = part.texture is not None and uv is not None
            if not part.smooth:  # flat shading: one vertex per face corner
                corners = faces.reshape(-1)
                verts = verts[corners]
                uv = uv[corners] if textured else None
                faces = np.arange(len(verts)).reshape(-1, 3)
            texture = self._texture(part.texture) if textured else None
            per_body = MAX_VERTICES // (6 if part.double_sided else 3)  # faces whose vertices surely fit one body
            if len(faces) <= per_body and len(verts) * (2 if part.double_sided else 1) <= MAX_VERTICES:
                self._add_body(part, verts, faces, uv, texture)
                continue
            for start in range(0, len(faces), per_body):
                chunk = faces[start:start + per_body]
                used, local = np.unique(chunk, return_inverse=True)
                self._add_body(part, verts[used], local.reshape(-1, 3), uv[used] if uv is not None else None, texture)

    def _add_body(self, part: Part, verts: np.ndarray, faces: np.ndarray, uv: np.ndarray | None,
                  texture: int | None) -> None:
        if part.double_sided:  # a reversed copy with its own (opposite) normals
            n = len(verts)
            verts = np.concatenate([verts, verts])
            faces = np.concatenate([faces, faces[:, ::-1] + n])
            uv = np.concatenate([uv, uv]) if uv is not None else None
        normals = _vertex_normals(verts, faces)
        extra = {"uvs": np.asarray(uv, dtype=np.float64).tolist()} if texture is not None else {}
        try:
            vis = pb.createVisualShape(pb.GEOM_MESH, vertices=verts.tolist(), indices=faces.reshape(-1).tolist(),
                                       normals=normals.tolist(), rgbaColor=list(part.colour),
                                       specularColor=[0.4, 0.4, 0.4], physicsClientId=self._client, **extra)
        except (pb.error, SystemError) as exc:
            raise InvalidInputError(f"pybullet refused the mesh of part {part.name!r} ({len(verts)} vertices, "
                                    f"{len(faces)} faces): {str(exc).strip() or type(exc).__name__}") from None
        if vis < 0:
            raise InvalidInputError(f"pybullet refused the mesh of part {part.name!r} ({len(verts)} vertices)")
        body = pb.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=self._client)
        if texture is not None:
            pb.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=self._client)
        self._bodies.append(body)

    def _texture(self, image: np.ndarray) -> int:
        """Load an RGB uint8 texture into pybullet (which reads textures from files: a private temporary folder)."""
        if self._texture_dir is None:
            self._texture_dir = tempfile.TemporaryDirectory(prefix="navpose_tex_")
        self._textures += 1
        path = Path(self._texture_dir.name) / f"{self._textures}.png"
        if not cv2.imwrite(str(path), np.ascontiguousarray(image[..., :3][..., ::-1])):
            raise InvalidInputError(f"cannot write a texture to {path}; check the temporary folder's free space")
        tex = pb.loadTexture(str(path), physicsClientId=self._client)
        path.unlink(missing_ok=True)
        if tex < 0:
            raise InvalidInputError(f"pybullet could not load a {image.shape[1]}x{image.shape[0]} texture")
        return tex

    def render_centred(self, azimuth: float, elevation: float, lighting: Lighting | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The centred view at (azimuth, elevation) radians: RGB uint8 (S, S, 3) on white, alpha (S, S)."""
        if not self._bodies:
            raise InvalidInputError("no instance loaded: call load(instance) before rendering")
        light = lighting or Lighting()
        rot = state_rotation_matrix(torch.tensor([[azimuth, elevation, 0.0]], dtype=torch.float64))[0].numpy()
        quat = Rotation.from_matrix(rot).as_quat().tolist()  # (x, y, z, w), pybullet's order
        for body in self._bodies:
            pb.resetBasePositionAndOrientation(body, [0.0, 0.0, self.distance], quat, physicsClientId=self._client)
        size = self.intrinsics.size * self.supersample
        _, _, rgba, _, seg = pb.getCameraImage(
            size, size, viewMatrix=VIEW_MATRIX, projectionMatrix=self._proj, lightDirection=list(light.direction),
            lightColor=[1.0, 1.0, 1.0], lightDistance=4.0, shadow=0, lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular, renderer=pb.ER_TINY_RENDERER,
            physicsClientId=self._client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[..., :3].astype(np.float32) / 255.0
        mask = (np.asarray(seg).reshape(size, size) >= 0).astype(np.float32)
        rgb = rgb * mask[..., None] + (1.0 - mask[..., None])  # white background
        if self.supersample > 1:
            s = self.intrinsics.size
            rgb = cv2.resize(rgb, (s, s), interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask, (s, s), interpolation=cv2.INTER_AREA)
        return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8), np.clip(mask, 0.0, 1.0)


def _vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = verts[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(verts)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(norm, 1e-12)


def is_identity_warp(pose: np.ndarray | list[float]) -> bool:
    return bool(pose[2] == 0.0 and pose[3] == 0.0 and pose[4] == 0.0 and pose[5] == 1.0)


def warp_view(rgb: np.ndarray, alpha: np.ndarray, pose: np.ndarray | list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Apply the state's similarity warp (ip, tx, ty, s) to a centred view, exactly as the simulator.

    Convention: RGB uint8 (S, S, 3) mapped to [-1, 1] and warped by
    :func:`navpose_core.warp.similarity_warp` (white outside); alpha warped the same way (0 outside).
    """
    if is_identity_warp(pose):
        return rgb, alpha
    ip = torch.tensor([float(pose[2])], dtype=torch.float32)
    tr = torch.tensor([[float(pose[3]), float(pose[4]), float(pose[5])]], dtype=torch.float32)
    img = uint8_to_signed(torch.from_numpy(rgb).permute(2, 0, 1)[None])
    out_rgb = tensor_to_image(similarity_warp(img, ip, tr, fill=1.0)[0])
    a = similarity_warp(torch.from_numpy(alpha)[None, None].float(), ip, tr, fill=0.0)[0, 0].numpy()
    return out_rgb, np.clip(a, 0.0, 1.0)


__all__ = ["Lighting", "PyBulletRenderer", "projection_matrix", "warp_view", "is_identity_warp"]
