"""Procedural category instances: meshes with per-part colours, sampled per instance.

Convention (the NOCS canonical object frame): y up, the object's bounding-box centre at the
origin, scaled so the bounding-box diagonal is 1 (units: bounding-box diagonals). Bottle, bowl and
can are solids of revolution about y (symmetry axis y). The mug's handle points toward +x. The
laptop's hinge runs along x, at the back (-z) of the base; the screen faces +z. The camera's lens
and the car's front point toward +x; the car's wheels turn about the z axis. Colours are linear
RGBA in [0, 1].

Every instance is a list of :class:`Part` (one colour each, flat or smooth shading); its shape
parameters (proportions, handle, lid, screen angle, lens, wheels, cabin, ...) are drawn from a
``numpy.random.Generator`` so an instance is a pure function of its seed.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import trimesh

from navpose_core.data.categories import category_spec

Colour = tuple[float, float, float, float]


@dataclass
class Part:
    """One coloured mesh of an instance. Convention: vertices (N, 3) in the object frame, faces (M, 3);
    ``uv`` (N, 2) texture coordinates of the vertices (OBJ convention: v = 0 at the image's bottom row) and
    ``texture`` uint8 RGB (H, W, 3), both or neither (then ``colour`` fills the part); ``double_sided`` draws
    every face from both sides (meshes from files with inconsistent winding)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    colour: Colour
    smooth: bool = False
    double_sided: bool = False
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None


@dataclass
class Instance:
    """A procedural object: its parts (normalised to the NOCS frame) and the parameters that made it."""

    category: str
    seed: int
    parts: list[Part]
    params: dict[str, float | int | str] = field(default_factory=dict)

    def vertices(self) -> np.ndarray:
        return np.concatenate([p.vertices for p in self.parts], axis=0)

    def bounds(self) -> np.ndarray:
        v = self.vertices()
        return np.stack([v.min(0), v.max(0)])

    def to_trimesh(self) -> trimesh.Trimesh:
        """One mesh with per-vertex colours (uint8 RGBA), e.g. for export or inspection."""
        meshes = []
        for p in self.parts:
            m = trimesh.Trimesh(p.vertices, p.faces, process=False)
            m.visual.vertex_colors = np.tile((np.array(p.colour) * 255).round().astype(np.uint8), (len(p.vertices), 1))
            meshes.append(m)
        return trimesh.util.concatenate(meshes)


# --------------------------------------------------------------------------------------------------
# mesh helpers (built in an un-normalised frame, y up)

_Z_TO_Y = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=float)  # (x, y, z) -> (x, z, -y)


def _mesh_part(name: str, mesh: trimesh.Trimesh, colour: Colour, smooth: bool = False) -> Part:
    return Part(name, np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), colour, smooth)


def _revolve(name: str, profile: list[tuple[float, float]], colour: Colour, sections: int = 40) -> Part:
    """Solid of revolution about y of a (radius, height) polyline (closed by its ends on the axis)."""
    pts = np.asarray(profile, dtype=float)
    mesh = trimesh.creation.revolve(pts, sections=sections)
    mesh.apply_transform(_Z_TO_Y)
    return _mesh_part(name, mesh, colour, smooth=True)


def _band(name: str, radius: Callable[[float], float], y0: float, y1: float, colour: Colour,
          thickness: float = 0.004, steps: int = 4) -> Part:
    """A thin ring hugging a surface of revolution r(y) between heights y0 < y1 (a label or stripe)."""
    ys = np.linspace(y0, y1, steps)
    outer = [(radius(y) + thickness, y) for y in ys]
    inner = [(radius(y) + thickness * 0.25, y) for y in ys[::-1]]
    return _revolve(name, outer + inner + [outer[0]], colour)


def _box(name: str, centre: tuple[float, float, float], extents: tuple[float, float, float], colour: Colour,
         rotation: np.ndarray | None = None) -> Part:
    tf = np.eye(4)
    if rotation is not None:
        tf[:3, :3] = rotation
    tf[:3, 3] = centre
    return _mesh_part(name, trimesh.creation.box(extents=extents, transform=tf), colour)


def _cylinder(name: str, radius: float, length: float, centre: tuple[float, float, float], axis: str,
              colour: Colour, sections: int = 32) -> Part:
    mesh = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)  # along z
    if axis == "x":
        mesh.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    elif axis == "y":
        mesh.apply_transform(_Z_TO_Y)
    mesh.apply_translation(centre)
    return _mesh_part(name, mesh, colour)


def _hull(name: str, points: np.ndarray, colour: Colour) -> Part:
    return _mesh_part(name, trimesh.convex.convex_hull(np.asarray(points, dtype=float)), colour)


def _tube(name: str, path: np.ndarray, radius: float, colour: Colour, sections: int = 16) -> Part:
    """A capped tube of circular section along a polyline in the x-y plane (a mug handle)."""
    k = len(path)
    tang = np.gradient(path, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    binormal = np.array([0.0, 0.0, 1.0])
    normal = np.cross(tang, binormal)
    ang = np.linspace(0, 2 * math.pi, sections, endpoint=False)
    rings = path[:, None, :] + radius * (np.cos(ang)[None, :, None] * normal[:, None, :]
                                         + np.sin(ang)[None, :, None] * binormal[None, None, :])
    verts = rings.reshape(-1, 3)
    faces = []
    for i in range(k - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [(a, b, d), (a, d, c)]
    start, end = len(verts), len(verts) + 1
    verts = np.concatenate([verts, path[:1], path[-1:]])
    for j in range(sections):
        faces.append((start, (j + 1) % sections, j))
        faces.append((end, (k - 1) * sections + j, (k - 1) * sections + (j + 1) % sections))
    return Part(name, verts, np.asarray(faces, dtype=np.int64), colour, smooth=True)


def _hsv(rng: np.random.Generator, hue: tuple[float, float] = (0.0, 1.0), sat: tuple[float, float] = (0.0, 1.0),
         val: tuple[float, float] = (0.2, 1.0)) -> Colour:
    h = rng.uniform(*hue) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, rng.uniform(*sat), rng.uniform(*val))
    return (float(r), float(g), float(b), 1.0)


def _grey(rng: np.random.Generator, lo: float, hi: float) -> Colour:
    v = float(rng.uniform(lo, hi))
    return (v, v, v, 1.0)


def _body_colour(rng: np.random.Generator) -> Colour:
    """Everyday object colours: often white / grey / black, otherwise a random hue."""
    u = rng.uniform()
    if u < 0.2:
        return _grey(rng, 0.85, 0.97)
    if u < 0.35:
        return _grey(rng, 0.08, 0.5)
    return _hsv(rng, sat=(0.35, 0.95), val=(0.35, 0.95))


# --------------------------------------------------------------------------------------------------
# categories (each returns parts in an un-normalised frame and its parameters)

def _bottle(rng: np.random.Generator) -> tuple[list[Part], dict]:
    kind = str(rng.choice(["wine", "water", "squat", "flask"]))
    rb = rng.uniform(0.25, 0.45) if kind != "squat" else rng.uniform(0.4, 0.6)
    hb = {"wine": rng.uniform(1.0, 1.5), "water": rng.uniform(1.2, 1.8), "squat": rng.uniform(0.5, 0.9),
          "flask": rng.uniform(0.8, 1.2)}[kind]
    rn = rb * rng.uniform(0.22, 0.45)
    hs = rng.uniform(0.15, 0.5) * (1.6 if kind == "wine" else 1.0)
    hn = rng.uniform(0.15, 0.5)
    top_taper = rng.uniform(0.85, 1.0)
    prof: list[tuple[float, float]] = [(0.0, 0.0), (rb * 0.92, 0.0), (rb, 0.04)]
    prof += [(rb * (1 - (1 - top_taper) * y / hb), y) for y in np.linspace(0.1, hb, 4)]
    r_top = rb * top_taper
    for a in np.linspace(0, 1, 7)[1:]:
        prof.append((rn + (r_top - rn) * 0.5 * (1 + math.cos(math.pi * a)), hb + hs * a))
    prof += [(rn, hb + hs + hn), (0.0, hb + hs + hn)]
    glass = str(rng.choice(["green", "brown", "clear", "plastic"]))
    colour = {"green": _hsv(rng, (0.25, 0.4), (0.5, 0.9), (0.2, 0.5)), "brown": _hsv(rng, (0.05, 0.1), (0.6, 0.9), (0.2, 0.45)),
              "clear": _hsv(rng, (0.5, 0.6), (0.05, 0.25), (0.7, 0.9)), "plastic": _body_colour(rng)}[glass]
    parts = [_revolve("body", prof, colour)]
    hc = rng.uniform(0.06, 0.25)
    parts.append(_cylinder("cap", rn * rng.uniform(1.05, 1.3), hc, (0, hb + hs + hn + hc / 2 - 0.02, 0), "y",
                           _body_colour(rng)))
    has_label = rng.uniform() < 0.8
    if has_label:
        y0 = hb * rng.uniform(0.1, 0.4)
        y1 = min(hb * 0.98, y0 + hb * rng.uniform(0.25, 0.6))
        parts.append(_band("label", lambda y: rb * (1 - (1 - top_taper) * y / hb), y0, y1, _hsv(rng, val=(0.5, 1.0))))
    return parts, {"kind": kind, "body_radius": rb, "body_height": hb, "neck_radius": rn, "shoulder": hs,
                   "neck": hn, "cap_height": hc, "glass": glass, "label": int(has_label)}


def _bowl(rng: np.random.Generator) -> tuple[list[Part], dict]:
    rr = 1.0
    rb = rng.uniform(0.3, 0.6)
    h = rng.uniform(0.35, 0.8)
    p = rng.uniform(0.35, 0.9)
    w = rng.uniform(0.03, 0.07)
    foot = rng.uniform(0.0, 0.08)
    ys = np.linspace(0, 1, 10)
    outer = [(rb + (rr - rb) * y ** p, foot + h * y) for y in ys]
    inner = [(max(rb - w, 0.05) + (rr - w - max(rb - w, 0.05)) * y ** p, foot + w + (h - w) * y) for y in ys[::-1]]
    prof = [(0.0, 0.0), (rb * 0.9, 0.0), (rb * 0.9, foot)] + outer + [(rr - w / 2, foot + h + w * 0.3)] + inner + [(0.0, foot + w)]
    out_c = _body_colour(rng)
    parts = [_revolve("body", prof, out_c)]
    two_tone = rng.uniform() < 0.4
    if two_tone:  # a differently coloured inside: a liner on the inner wall and a disc on the bottom
        rbi = max(rb - w, 0.05)

        def inner_radius(y: float) -> float:
            return rbi + (rr - w - rbi) * max((y - foot - w) / (h - w), 0.0) ** p

        in_c = _body_colour(rng)
        parts.append(_band("inside", inner_radius, foot + w + 0.01, foot + h, in_c, thickness=-0.004, steps=8))
        parts.append(_cylinder("inside_bottom", rbi + 0.01, 0.004, (0, foot + w + 0.002, 0), "y", in_c))
    stripe = rng.uniform() < 0.4
    if stripe:
        y1 = foot + h * rng.uniform(0.8, 0.97)
        y0 = y1 - h * rng.uniform(0.05, 0.15)
        parts.append(_band("stripe", lambda y: rb + (rr - rb) * max((y - foot) / h, 0.0) ** p, y0, y1, _body_colour(rng), steps=5))
    return parts, {"base_radius": rb, "height": h, "curve": p, "wall": w, "foot": foot, "two_tone": int(two_tone),
                   "stripe": int(stripe)}


def _can(rng: np.random.Generator) -> tuple[list[Part], dict]:
    r = 0.5
    kind = str(rng.choice(["soda", "food", "tall"]))
    h = r * {"soda": rng.uniform(3.2, 3.9), "food": rng.uniform(1.4, 2.4), "tall": rng.uniform(4.0, 5.0)}[kind]
    taper = rng.uniform(0.75, 0.9)
    ht = rng.uniform(0.03, 0.1) * h
    prof = [(0.0, 0.0), (r * taper, 0.0), (r, ht), (r, h - ht), (r * taper, h), (r * taper * 0.95, h - 0.02),
            (0.0, h - 0.02)]
    metal = _grey(rng, 0.55, 0.85)
    parts = [_revolve("body", prof, metal)]
    label = _body_colour(rng)
    parts.append(_band("label", lambda y: r, ht * 1.3, h - ht * 1.3, label, steps=2))
    n_stripes = int(rng.integers(0, 4))
    for i in range(n_stripes):
        y0 = rng.uniform(ht * 1.3, h - ht * 1.3 - 0.1 * h)
        parts.append(_band(f"stripe{i}", lambda y: r + 0.004, y0, y0 + rng.uniform(0.03, 0.12) * h, _hsv(rng, val=(0.3, 1.0)), steps=2))
    return parts, {"kind": kind, "radius": r, "height": h, "taper": taper, "stripes": n_stripes}


def _mug(rng: np.random.Generator) -> tuple[list[Part], dict]:
    r_bot = rng.uniform(0.35, 0.5)
    r_top = r_bot * rng.uniform(0.9, 1.2)
    h = rng.uniform(0.8, 1.4)
    w = rng.uniform(0.03, 0.06)
    base = rng.uniform(0.05, 0.12)
    prof = [(0.0, 0.0), (r_bot, 0.0), (r_top, h), (r_top - w, h), (r_bot - w, base), (0.0, base)]
    body_c = _body_colour(rng)
    parts = [_revolve("body", prof, body_c, sections=48)]

    def radius(y: float) -> float:
        return r_bot + (r_top - r_bot) * y / h

    yc = h * rng.uniform(0.45, 0.58)
    b = h * rng.uniform(0.22, 0.36)
    a = rng.uniform(0.18, 0.4)
    n = rng.uniform(2.0, 5.0)  # superellipse exponent: 2 round, larger squarer
    tube_r = rng.uniform(0.035, 0.07)
    phi = np.linspace(-math.pi / 2, math.pi / 2, 24)
    cx = np.sign(np.cos(phi)) * np.abs(np.cos(phi)) ** (2 / n)
    cy = np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** (2 / n)
    ys = yc + b * cy
    xs = np.array([radius(y) - w / 2 for y in ys]) + a * cx
    path = np.stack([xs, ys, np.zeros_like(xs)], axis=1)
    handle_c = body_c if rng.uniform() < 0.75 else _body_colour(rng)
    parts.append(_tube("handle", path, tube_r, handle_c))
    stripe = rng.uniform() < 0.35
    if stripe:
        y0 = h * rng.uniform(0.1, 0.7)
        parts.append(_band("stripe", radius, y0, min(h * 0.97, y0 + h * rng.uniform(0.05, 0.25)), _body_colour(rng), steps=2))
    return parts, {"bottom_radius": r_bot, "top_radius": r_top, "height": h, "wall": w, "handle_reach": a,
                   "handle_half_height": b, "handle_exponent": n, "handle_tube": tube_r, "stripe": int(stripe)}


def _laptop(rng: np.random.Generator) -> tuple[list[Part], dict]:
    wd = 1.0
    dp = wd * rng.uniform(0.62, 0.78)
    th = wd * rng.uniform(0.025, 0.06)
    st = wd * rng.uniform(0.015, 0.035)
    sh = dp * rng.uniform(0.88, 1.0)
    angle = rng.uniform(95.0, 135.0)
    shell = _grey(rng, 0.12, 0.85) if rng.uniform() < 0.8 else _hsv(rng, sat=(0.3, 0.7), val=(0.4, 0.9))
    keys = _grey(rng, 0.05, 0.3) if rng.uniform() < 0.8 else _grey(rng, 0.6, 0.9)
    display = _hsv(rng, hue=(0.5, 0.7), sat=(0.0, 0.6), val=(0.05, 0.45))
    parts = [_box("base", (0, th / 2, 0), (wd, th, dp), shell)]
    parts.append(_box("keyboard", (0, th + 0.002, -dp * 0.12), (wd * 0.85, 0.006, dp * 0.42), keys))
    parts.append(_box("touchpad", (0, th + 0.002, dp * 0.3), (wd * 0.3, 0.005, dp * 0.22), _grey(rng, 0.2, 0.8)))
    lean = math.radians(angle - 90.0)
    rot = trimesh.transformations.rotation_matrix(-lean, [1, 0, 0])[:3, :3]
    hinge = np.array([0.0, th, -dp / 2 + st])

    def on_screen(local: tuple[float, float, float]) -> tuple[float, float, float]:
        return tuple(hinge + rot @ np.asarray(local))  # type: ignore[return-value]

    parts.append(_box("lid", on_screen((0, sh / 2, -st / 2)), (wd, sh, st), shell, rotation=rot))
    margin = wd * rng.uniform(0.03, 0.07)
    parts.append(_box("display", on_screen((0, sh / 2 + margin * 0.2, 0.002)), (wd - 2 * margin, sh - 2 * margin, 0.006),
                      display, rotation=rot))
    return parts, {"width": wd, "depth": dp, "thickness": th, "screen_height": sh, "screen_angle_deg": angle}


def _camera(rng: np.random.Generator) -> tuple[list[Part], dict]:
    kind = str(rng.choice(["compact", "dslr", "mirrorless"]))
    bw = 1.0  # width along z
    bh = bw * rng.uniform(0.55, 0.75)
    bd = bw * {"compact": rng.uniform(0.2, 0.3), "dslr": rng.uniform(0.45, 0.6), "mirrorless": rng.uniform(0.3, 0.42)}[kind]
    body_c = _grey(rng, 0.05, 0.25) if rng.uniform() < 0.6 else (_grey(rng, 0.6, 0.85) if rng.uniform() < 0.5 else _body_colour(rng))
    lens_c = _grey(rng, 0.03, 0.2)
    parts = [_box("body", (0, bh / 2, 0), (bd, bh, bw), body_c)]
    lr = bh * {"compact": rng.uniform(0.22, 0.32), "dslr": rng.uniform(0.3, 0.42), "mirrorless": rng.uniform(0.28, 0.4)}[kind]
    ll = bh * {"compact": rng.uniform(0.1, 0.35), "dslr": rng.uniform(0.5, 1.0), "mirrorless": rng.uniform(0.35, 0.8)}[kind]
    lz = rng.uniform(-0.12, 0.05) * bw
    ly = bh * rng.uniform(0.42, 0.5)
    n_seg = int(rng.integers(1, 4))
    x = bd / 2
    for i in range(n_seg):
        seg = ll / n_seg
        r = lr * (1.0 - 0.08 * i) if rng.uniform() < 0.5 else lr
        parts.append(_cylinder(f"lens{i}", r, seg, (x + seg / 2, ly, lz), "x", lens_c if i % 2 == 0 else _grey(rng, 0.1, 0.5)))
        x += seg
    parts.append(_cylinder("glass", lr * 0.75, 0.01, (x + 0.004, ly, lz), "x", _hsv(rng, (0.55, 0.75), (0.3, 0.8), (0.15, 0.4))))
    if kind == "dslr":
        prism = np.array([[-bd * 0.3, bh, -0.15], [bd * 0.3, bh, -0.15], [-bd * 0.3, bh, 0.15], [bd * 0.3, bh, 0.15],
                          [-bd * 0.15, bh * 1.25, -0.08], [bd * 0.15, bh * 1.25, -0.08], [-bd * 0.15, bh * 1.25, 0.08],
                          [bd * 0.15, bh * 1.25, 0.08]])
        prism[:, 2] += lz
        parts.append(_hull("prism", prism, body_c))
        parts.append(_box("grip", (bd * 0.25, bh * 0.45, -bw * 0.4), (bd * 0.9, bh * 0.9, bw * 0.2), _grey(rng, 0.03, 0.15)))
    else:
        parts.append(_box("flash", (0, bh * 0.8, bw * rng.uniform(0.15, 0.35)), (bd * 0.02 + 0.02, bh * 0.12, bw * 0.18),
                          _grey(rng, 0.75, 0.95)))
    parts.append(_cylinder("button", bh * 0.06, bh * 0.05, (0, bh + bh * 0.02, -bw * 0.35), "y", _grey(rng, 0.2, 0.9)))
    return parts, {"kind": kind, "body_height": bh, "body_depth": bd, "lens_radius": lr, "lens_length": ll,
                   "lens_segments": n_seg}


def _car(rng: np.random.Generator) -> tuple[list[Part], dict]:
    kind = str(rng.choice(["sedan", "hatchback", "suv", "sports"]))
    length = 1.0
    width = length * rng.uniform(0.38, 0.46)
    rw = length * rng.uniform(0.085, 0.12) * (1.15 if kind == "suv" else 1.0)
    gc = rw * rng.uniform(0.5, 0.8)
    hb = length * {"sedan": rng.uniform(0.14, 0.18), "hatchback": rng.uniform(0.15, 0.19), "suv": rng.uniform(0.2, 0.26),
                   "sports": rng.uniform(0.1, 0.13)}[kind]
    hc = length * {"sedan": rng.uniform(0.12, 0.16), "hatchback": rng.uniform(0.13, 0.17), "suv": rng.uniform(0.15, 0.2),
                   "sports": rng.uniform(0.08, 0.11)}[kind]
    nose = length * rng.uniform(0.03, 0.08)
    body_c = _body_colour(rng)
    x0, x1 = -length / 2, length / 2
    y0, y1 = gc, gc + hb
    hw = width / 2
    body = np.array([[x, y, z] for x in (x0, x1) for y in (y0,) for z in (-hw, hw)]
                    + [[x, y0 + hb * 0.55, z] for x in (x0, x1) for z in (-hw, hw)]
                    + [[x, y1, z] for x in (x0 + nose * 0.6, x1 - nose) for z in (-hw * 0.97, hw * 0.97)])
    parts = [_hull("body", body, body_c)]
    # cabin: from rear (c0) to front (c1) at the bottom, narrower at the top (windshield and rear window slopes)
    c0 = x0 + length * {"sedan": rng.uniform(0.18, 0.26), "hatchback": rng.uniform(0.04, 0.1), "suv": rng.uniform(0.03, 0.07),
                        "sports": rng.uniform(0.2, 0.3)}[kind]
    c1 = x1 - length * {"sedan": rng.uniform(0.3, 0.38), "hatchback": rng.uniform(0.3, 0.38), "suv": rng.uniform(0.25, 0.32),
                        "sports": rng.uniform(0.32, 0.42)}[kind]
    front_slope = length * rng.uniform(0.1, 0.18)
    rear_slope = length * (rng.uniform(0.0, 0.05) if kind in ("hatchback", "suv") else rng.uniform(0.08, 0.16))
    cw = hw * rng.uniform(0.82, 0.92)
    cabin = np.array([[x, y1 - 0.005, z] for x in (c0, c1) for z in (-hw * 0.95, hw * 0.95)]
                     + [[x, y1 + hc, z] for x in (c0 + rear_slope, c1 - front_slope) for z in (-cw, cw)])
    glass = _hsv(rng, (0.55, 0.65), (0.1, 0.5), (0.08, 0.3))
    parts.append(_hull("windows", cabin, glass))
    roof = np.array([[x, y1 + hc + dy, z] for x in (c0 + rear_slope * 1.05 - 0.005, c1 - front_slope * 1.05 + 0.005)
                     for z in (-cw - 0.004, cw + 0.004) for dy in (-0.012, 0.004)])
    parts.append(_hull("roof", roof, body_c))
    wb = length * rng.uniform(0.58, 0.66)
    tw = length * rng.uniform(0.06, 0.09)
    off = rng.uniform(-0.03, 0.03) * length
    tyre = _grey(rng, 0.03, 0.12)
    hub = _grey(rng, 0.45, 0.9)
    for i, xw in enumerate((off - wb / 2, off + wb / 2)):
        for j, zs in enumerate((-1.0, 1.0)):
            zc = zs * (hw - tw / 2 + 0.01)
            parts.append(_cylinder(f"wheel{i}{j}", rw, tw, (xw, rw, zc), "z", tyre, sections=24))
            parts.append(_cylinder(f"hub{i}{j}", rw * 0.55, tw * 0.3, (xw, rw, zc + zs * tw * 0.4), "z", hub, sections=16))
    light_y = y0 + hb * 0.75
    for zs in (-1.0, 1.0):
        parts.append(_box(f"headlight{int(zs > 0)}", (x1 - nose * 0.35, light_y, zs * hw * 0.7), (nose * 0.7 + 0.01, hb * 0.18, width * 0.18),
                          _hsv(rng, (0.1, 0.16), (0.0, 0.3), (0.9, 1.0))))
        parts.append(_box(f"taillight{int(zs > 0)}", (x0 + 0.004, light_y, zs * hw * 0.75), (0.012, hb * 0.15, width * 0.16),
                          _hsv(rng, (0.97, 1.02), (0.8, 1.0), (0.6, 0.9))))
    return parts, {"kind": kind, "width": width, "wheel_radius": rw, "clearance": gc, "body_height": hb,
                   "cabin_height": hc, "wheelbase": wb, "cabin_rear": c0, "cabin_front": c1}


_BUILDERS: dict[str, Callable[[np.random.Generator], tuple[list[Part], dict]]] = {
    "bottle": _bottle, "bowl": _bowl, "camera": _camera, "can": _can, "laptop": _laptop, "mug": _mug, "car": _car,
}


def normalise_parts(parts: list[Part]) -> tuple[list[Part], np.ndarray, float]:
    """Centre the parts on their joint bounding-box centre and scale the box diagonal to 1 (NOCS)."""
    v = np.concatenate([p.vertices for p in parts])
    lo, hi = v.min(0), v.max(0)
    centre = (lo + hi) / 2
    diag = float(np.linalg.norm(hi - lo))
    out = [Part(p.name, (p.vertices - centre) / diag, p.faces, p.colour, p.smooth) for p in parts]
    return out, centre, diag


def make_instance(category: str, seed: int | np.random.SeedSequence) -> Instance:
    """A procedural instance of ``category``, a pure function of ``seed``, in the NOCS frame."""
    category_spec(category)  # validates the name
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    rng = np.random.default_rng(ss)
    parts, params = _BUILDERS[category](rng)
    parts, _, _ = normalise_parts(parts)
    entropy = ss.entropy if isinstance(ss.entropy, int) else 0
    params = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in params.items()}
    return Instance(category=category, seed=int(entropy), parts=parts, params=params)
