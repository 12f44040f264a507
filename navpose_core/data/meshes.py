"""A folder of the user's meshes as instances of a new category (``navpose data synth --meshes DIR``).

Layouts: every file with a mesh suffix (:data:`MESH_SUFFIXES`) under the folder, at any depth, is one object, in
sorted order of its path relative to the folder; this covers one object per file, ShapeNet's
``<id>/models/model_normalized.obj`` and NOCS's ``obj_models/<split>/<synset>/<id>/model.obj`` and
``obj_models/real_*/<name>.obj`` (a multi-part file, e.g. an OBJ with several materials, stays one object). Files
in hidden folders (``.name``) are ignored.

Appearance, per part of a file (trimesh's visuals): a texture with UV coordinates is kept as the texture; vertex or
face colours are kept as one colour per face (the mean of its vertex colours), rendered through a per-face colour
texture; a material without a texture gives its colour; anything else gets the default colour. Faces are drawn from
both sides (meshes from files are often not consistently wound) with flat shading.

Convention (the frame): ``p = align @ p_file`` takes a file's coordinates into the NOCS object frame (y up; +x the
object's front, the side a camera at azimuth 0, elevation 0 sees, as the procedural mug's handle or car's front);
then the object's bounding-box centre (in that frame) moves to the origin and its diagonal is scaled to 1 (units:
bounding-box diagonals), as :func:`navpose_core.data.shapes.normalise_parts`. ``align`` is a proper rotation; it is
made from ``--up`` (the file axis that becomes +y) and ``--front`` (the file axis that becomes +x), or given whole
(``--align``, 9 numbers, row-major). Colours are RGBA in [0, 1].

A file that cannot be loaded, holds no triangles, has non-finite vertices or collapses to a point is skipped with a
one-line reason (:class:`MeshScan` ``skipped``), never silently.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navpose_core.data.pose_ranges import PoseRanges
from navpose_core.data.shapes import Colour, Instance, Part
from navpose_core.errors import InvalidInputError

MESH_SUFFIXES: tuple[str, ...] = (".obj", ".glb", ".gltf", ".ply", ".off", ".stl")
AXES: dict[str, tuple[float, float, float]] = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0), "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}
DEFAULT_COLOUR: Colour = (0.62, 0.64, 0.70, 1.0)
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


class MeshSkipped(Exception):
    """A file that cannot be an instance; the message is the one-line reason."""


def check_category_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise InvalidInputError(f"category name {name!r} must be 1-64 letters, digits, '_', '-' or '.', starting with a "
                                "letter or digit (it names the dataset, the generator checkpoint and the reports)")
    return name


@dataclass(frozen=True)
class MeshFrame:
    """The rotation from a file's coordinates into the NOCS frame. Convention: see the module docstring."""

    align: tuple[tuple[float, float, float], ...] = _IDENTITY

    def __post_init__(self) -> None:
        m = np.asarray(self.align, dtype=np.float64)
        if m.shape != (3, 3) or not np.isfinite(m).all():
            raise InvalidInputError(f"--align needs 9 finite numbers (a 3x3 rotation, row-major), got {self.align!r}")
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-4) or np.linalg.det(m) < 0:
            raise InvalidInputError("--align must be a rotation (orthonormal rows, determinant +1), e.g. "
                                    "1,0,0,0,0,1,0,-1,0 for a z-up file; a mirror or a scale is not a frame change")
        object.__setattr__(self, "align", tuple(tuple(float(v) for v in row) for row in m))

    @classmethod
    def from_axes(cls, up: str = "+y", front: str = "+x") -> "MeshFrame":
        """The rotation that takes file axis ``up`` to +y and ``front`` to +x (axes like ``+z``, ``-x``)."""
        for what, axis in (("--up", up), ("--front", front)):
            if axis not in AXES:
                raise InvalidInputError(f"{what} {axis!r} is not an axis; give one of {', '.join(AXES)}")
        u, f = np.array(AXES[up]), np.array(AXES[front])
        if abs(float(u @ f)) > 0.5:
            raise InvalidInputError(f"--up {up} and --front {front} are parallel: give a front axis perpendicular to "
                                    "the up axis (e.g. --up +z --front +x)")
        return cls(tuple(map(tuple, np.stack([f, u, np.cross(f, u)]))))  # rows: f -> +x, u -> +y

    @classmethod
    def from_values(cls, values: list[float] | tuple[float, ...]) -> "MeshFrame":
        if len(values) != 9:
            raise InvalidInputError(f"--align needs 9 numbers (a 3x3 rotation, row-major), got {len(values)}")
        return cls(tuple(tuple(float(v) for v in values[r * 3:(r + 1) * 3]) for r in range(3)))

    def matrix(self) -> np.ndarray:
        return np.asarray(self.align, dtype=np.float64)


@dataclass(frozen=True)
class MeshInfo:
    """One usable file. Convention: ``file`` relative to the folder (POSIX); ``diagonal`` / ``centre`` the
    bounding box in the file's units after the frame's rotation (what the NOCS normalisation divided / removed)."""

    file: str
    sha256: str
    faces: int
    appearance: str
    diagonal: float
    centre: tuple[float, float, float]

    def to_dict(self) -> dict[str, Any]:
        return {"file": self.file, "sha256": self.sha256, "faces": self.faces, "appearance": self.appearance,
                "diagonal": self.diagonal, "centre": list(self.centre)}


@dataclass(frozen=True)
class MeshSource:
    """What a mesh category's synthesis needs: the folder, its usable files, and the user's category facts.

    Convention: instance ``i`` of the dataset is ``files[i]``; ``skipped`` holds ``(file, reason)`` pairs.
    """

    root: Path
    files: tuple[MeshInfo, ...]
    skipped: tuple[tuple[str, str], ...] = ()
    frame: MeshFrame = field(default_factory=MeshFrame)
    symmetric: bool = False
    colour: Colour = DEFAULT_COLOUR
    ranges: PoseRanges = field(default_factory=PoseRanges)

    def meta(self) -> dict[str, Any]:
        """The dataset meta entries of a mesh category (compared on resume: a changed mesh is another dataset)."""
        return {"source": "meshes", "meshes": [m.to_dict() for m in self.files],
                "skipped": [{"file": f, "reason": r} for f, r in self.skipped],
                "frame": {"align": [list(row) for row in self.frame.align], "convention": "p_nocs = align @ p_file"},
                "default_colour": list(self.colour), "pose_ranges": self.ranges.to_dict()}

    def instance(self, category: str, index: int) -> Instance:
        """Instance ``index`` (its file loaded and normalised); a file changed since the scan is an error."""
        info = self.files[index]
        path = self.root / info.file
        try:
            digest = file_sha256(path)
        except OSError as exc:
            raise InvalidInputError(f"mesh {info.file} can no longer be read ({exc.strerror or exc}); "
                                    "restore it or synthesize into a new --out") from None
        if digest != info.sha256:
            raise InvalidInputError(f"mesh {info.file} changed since the dataset was started; "
                                    "restore it or synthesize into a new --out")
        parts, _, _, _ = load_parts(path, self.frame, self.colour)
        return Instance(category=category, seed=index, parts=parts, params={"file": info.file})


# ------------------------------------------------------------------------------------------- discovery
def find_mesh_files(root: Path) -> list[Path]:
    """Mesh files under ``root`` (any depth, hidden folders left out), sorted by relative path."""
    root = Path(root)
    if not root.is_dir():
        raise InvalidInputError(f"--meshes {root} is not a folder; give the folder that holds the mesh files")
    out = []
    for path in root.rglob("*"):
        rel = path.relative_to(root)
        if any(p.startswith(".") for p in rel.parts) or not path.is_file():
            continue
        if path.suffix.lower() in MESH_SUFFIXES:
            out.append(path)
    return sorted(out, key=lambda p: p.relative_to(root).as_posix())


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def scan_meshes(root: Path, frame: MeshFrame = MeshFrame(), colour: Colour = DEFAULT_COLOUR,
                symmetric: bool = False, ranges: PoseRanges = PoseRanges(), limit: int | None = None) -> MeshSource:
    """Load every file once: the usable ones (the first ``limit``), and a reason for each skipped one.

    Raises:
        InvalidInputError: the folder holds no mesh file, or none of them is usable.
    """
    root = Path(root)
    paths = find_mesh_files(root)
    if not paths:
        raise InvalidInputError(f"--meshes {root} holds no mesh file ({', '.join(MESH_SUFFIXES)}); "
                                "point it at the folder of your OBJ / GLB / PLY files")
    files: list[MeshInfo] = []
    skipped: list[tuple[str, str]] = []
    for path in paths:
        if limit is not None and len(files) >= limit:
            break
        rel = path.relative_to(root).as_posix()
        try:
            parts, appearance, diag, centre = load_parts(path, frame, colour)
        except MeshSkipped as exc:
            skipped.append((rel, str(exc)))
            continue
        files.append(MeshInfo(rel, file_sha256(path), sum(len(p.faces) for p in parts), appearance, diag,
                              (float(centre[0]), float(centre[1]), float(centre[2]))))
    if not files:
        first = f" (first: {skipped[0][0]}: {skipped[0][1]})" if skipped else ""
        raise InvalidInputError(f"none of the {len(paths)} mesh files under {root} is usable{first}")
    return MeshSource(root, tuple(files), tuple(skipped), frame, bool(symmetric), colour, ranges)


# ---------------------------------------------------------------------------------------------- loading
def load_parts(path: Path, frame: MeshFrame, colour: Colour) -> tuple[list[Part], str, float, np.ndarray]:
    """One file -> (parts in the NOCS frame, appearance kind, bbox diagonal and centre before normalising).

    Raises:
        MeshSkipped: with the one-line reason the file cannot be used.
    """
    import trimesh

    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        geometries = scene.dump(concatenate=False) if isinstance(scene, trimesh.Scene) else [scene]
    except Exception as exc:  # trimesh raises anything from its many loaders: the file is unusable
        message = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else ""
        raise MeshSkipped(f"trimesh cannot read it ({type(exc).__name__}{': ' + message if message else ''})") from None
    meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0 and len(g.vertices) > 0]
    if not meshes:
        kinds = sorted({type(g).__name__ for g in geometries})
        raise MeshSkipped("it holds no triangles" + (f" (only {', '.join(kinds)})" if kinds else " (empty)"))
    rot = frame.matrix()
    parts: list[Part] = []
    kinds: list[str] = []
    for k, mesh in enumerate(meshes):
        verts = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        if not np.isfinite(verts).all():
            raise MeshSkipped("it has non-finite (NaN or inf) vertex coordinates")
        if faces.min() < 0 or faces.max() >= len(verts):
            raise MeshSkipped("a face refers to a vertex that does not exist")
        part, kind = _part(f"part{k}", verts @ rot.T, faces, mesh.visual, colour)
        parts.append(part)
        kinds.append(kind)
    allv = np.concatenate([p.vertices for p in parts])
    lo, hi = allv.min(0), allv.max(0)
    centre, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    if not diag > 1e-9 or not np.isfinite(diag):
        raise MeshSkipped("all its vertices lie at one point (zero-size bounding box)")
    for p in parts:
        p.vertices = (p.vertices - centre) / diag
    appearance = kinds[0] if len(set(kinds)) == 1 else "mixed: " + ", ".join(sorted(set(kinds)))
    return parts, appearance, diag, centre


def _part(name: str, verts: np.ndarray, faces: np.ndarray, visual: Any, colour: Colour) -> tuple[Part, str]:
    """One trimesh geometry -> a flat-shaded, double-sided :class:`Part` and its appearance kind."""
    kind = getattr(visual, "kind", None)
    if kind == "texture":
        material = getattr(visual, "material", None)
        image = _material_image(material)
        uv = getattr(visual, "uv", None)
        if image is not None and uv is not None and len(uv) == len(verts) and np.isfinite(uv).all():
            return Part(name, verts, faces, (1.0, 1.0, 1.0, 1.0), double_sided=True,
                        uv=np.asarray(uv, dtype=np.float64), texture=image), "texture"
        main = getattr(material, "main_color", None)
        if main is not None:
            return Part(name, verts, faces, _rgba(main), double_sided=True), "material colour"
    if kind in ("vertex", "face"):
        if kind == "vertex":
            vc = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :4] / 255.0
            face_rgba = vc[faces].mean(axis=1)
        else:
            face_rgba = np.asarray(visual.face_colors, dtype=np.float64)[:, :4] / 255.0
        if len(np.unique(np.round(face_rgba[:, :3] * 255), axis=0)) == 1:
            return Part(name, verts, faces, _rgba(face_rgba[0] * 255), double_sided=True), f"{kind} colours"
        uv, texture = face_colour_atlas(face_rgba[:, :3])
        flat = verts[faces.reshape(-1)]
        return Part(name, flat, np.arange(len(flat)).reshape(-1, 3), (1.0, 1.0, 1.0, 1.0), double_sided=True,
                    uv=uv, texture=texture), f"{kind} colours"
    return Part(name, verts, faces, colour, double_sided=True), "default colour"


def _rgba(values: Any) -> Colour:
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    v = np.concatenate([v, [255.0] * (4 - len(v))]) if len(v) < 4 else v[:4]
    r, g, b, _ = (np.clip(v / 255.0, 0.0, 1.0)).tolist()
    return (r, g, b, 1.0)


def _material_image(material: Any) -> np.ndarray | None:
    """The material's colour texture as uint8 RGB (H, W, 3), or None."""
    if material is None:
        return None
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)
    if image is None:
        return None
    try:
        arr = np.asarray(image.convert("RGB"), dtype=np.uint8)
    except Exception:  # an image trimesh could not decode: fall back to the material's colour
        return None
    return arr if arr.ndim == 3 and arr.shape[0] > 0 and arr.shape[1] > 0 else None


def face_colour_atlas(face_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-face colours (F, 3) in [0, 1] -> (uv per face corner (3F, 2), texture uint8 (H, W, 3)).

    Convention: face k owns texel (row k // W, column k % W) of a W x H texture; its three corners sample that
    texel's centre (OBJ convention: v = 0 at the bottom row), so the face is drawn in exactly its colour.
    """
    n = len(face_rgb)
    width = int(np.ceil(np.sqrt(n)))
    height = int(np.ceil(n / width))
    texture = np.full((height * width, 3), 255, np.uint8)
    texture[:n] = np.clip(np.rint(face_rgb * 255.0), 0, 255).astype(np.uint8)
    k = np.arange(n)
    u = (k % width + 0.5) / width
    v = 1.0 - (k // width + 0.5) / height
    uv = np.repeat(np.stack([u, v], axis=1), 3, axis=0)
    return uv, texture.reshape(height, width, 3)


__all__ = ["MESH_SUFFIXES", "MeshFrame", "MeshInfo", "MeshSource", "MeshSkipped", "find_mesh_files",
           "scan_meshes", "load_parts", "face_colour_atlas", "check_category_name"]
