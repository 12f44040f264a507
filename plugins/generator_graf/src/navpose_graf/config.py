"""The GRAF model configuration: network size, latent split, camera and sampling.

Convention: angles of the pose distribution follow GRAF's ``(u, v)`` parametrisation
(``graf/utils.py`` ``sample_on_sphere``): azimuth ``theta = 2 pi u``, polar angle from world +z
``phi = arccos(1 - 2 v)``; ``radius``, ``near`` and ``far`` are in GRAF world units; ``fov_deg`` is
the full horizontal field of view in degrees; ``image_size`` is the side of the square image in
pixels (the field itself is resolution-free: only the focal length in pixels changes with it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from navpose_core.errors import ConfigError

# Fields that fix the weights' shapes or meaning: a checkpoint refuses another value for them.
ARCHITECTURE_FIELDS: tuple[str, ...] = (
    "netdepth", "netwidth", "skips", "multires", "multires_views", "dim_shape", "dim_appearance", "use_viewdirs",
)
# Fields of the scene the field was trained in (camera distance, lens, pose distribution).
SCENE_FIELDS: tuple[str, ...] = (
    "radius", "fov_deg", "near", "far", "white_bkgd", "u_range", "v_range", "centred_principal", "bound_radius",
)
# Fields that may change freely at render time.
RENDER_FIELDS: tuple[str, ...] = ("image_size", "n_samples", "chunk")


@dataclass(frozen=True)
class GrafConfig:
    """Everything that defines a GRAF generator.

    Convention: ``z = [z_shape (dim_shape) | z_app (dim_appearance)]``; camera on the sphere of
    ``radius`` around the world origin, world z up (= object y, NOCS); ``near < far`` along the
    camera's -z axis (the unnormalised ray direction has z = -1, so depths are camera-z distances).

    Args:
        netdepth: trunk layers (GRAF: 8).
        netwidth: trunk width (GRAF: 256).
        skips: trunk layer indices after which the point input is re-concatenated (GRAF: (4,)).
        multires: frequency bands of the point encoding (GRAF: 10 -> 63 dims).
        multires_views: frequency bands of the view-direction encoding (GRAF: 4 -> 27 dims).
        dim_shape: size of z_shape, concatenated to the point encoding (GRAF: 128).
        dim_appearance: size of z_app, concatenated to the view encoding (GRAF: 128).
        use_viewdirs: colour depends on the view direction and z_app (GRAF: True).
        image_size: default render side, pixels.
        fov_deg: horizontal field of view, degrees (CARLA: 30).
        radius: camera distance from the origin (CARLA: 10).
        near: first sample depth (CARLA: 7.5).
        far: last sample depth (CARLA: 12.5).
        n_samples: samples per ray, linear in depth (GRAF: 64).
        white_bkgd: composite onto white (CARLA: True).
        u_range: azimuth range as u (theta = 2 pi u); (0, 1) is the full circle.
        v_range: polar range as v (phi = arccos(1 - 2 v)); GRAF default (0, 0.45642) = polar 0..85 deg.
        inplane_deg: half-range of the in-plane rotation the navigation prior allows (2D warp).
        chunk: rays evaluated per chunk (bounds memory; no effect on values).
        category: object category reported to navpose.
        centred_principal: principal point at ((W-1)/2, (H-1)/2), the navpose dataset convention
            (``docs/dataset_format.md``); False = GRAF's (W/2, H/2) (no half-pixel offset).
        bound_radius: > 0: the object lies inside the sphere of this radius around the world origin; rays are
            sampled only inside it (``n_samples`` over the chord, within [near, far]) and rays that miss it see the
            background. 0: GRAF's samples over [near, far].
    """

    netdepth: int = 8
    netwidth: int = 256
    skips: tuple[int, ...] = (4,)
    multires: int = 10
    multires_views: int = 4
    dim_shape: int = 128
    dim_appearance: int = 128
    use_viewdirs: bool = True
    image_size: int = 64
    fov_deg: float = 30.0
    radius: float = 10.0
    near: float = 7.5
    far: float = 12.5
    n_samples: int = 64
    white_bkgd: bool = True
    u_range: tuple[float, float] = (0.0, 1.0)
    v_range: tuple[float, float] = (0.0, 0.45642)
    inplane_deg: float = 50.0
    chunk: int = 1024
    category: str = "car"
    centred_principal: bool = False
    bound_radius: float = 0.0

    def __post_init__(self) -> None:
        for name in ("netdepth", "netwidth", "n_samples", "image_size", "chunk"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"GrafConfig.{name} must be a positive integer, got {value!r}")
        if self.n_samples < 2:
            raise ConfigError(f"GrafConfig.n_samples must be >= 2 (samples per ray), got {self.n_samples}")
        for name in ("multires", "multires_views", "dim_shape", "dim_appearance"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ConfigError(f"GrafConfig.{name} must be an integer >= 0, got {value!r}")
        if any(s < 0 or s >= self.netdepth - 1 for s in self.skips):
            raise ConfigError(
                f"GrafConfig.skips {self.skips} must be layer indices in [0, netdepth - 2] = [0, {self.netdepth - 2}]"
            )
        if not (0.0 < self.fov_deg < 180.0):
            raise ConfigError(f"GrafConfig.fov_deg must be in (0, 180) degrees, got {self.fov_deg}")
        if not (self.radius > 0):
            raise ConfigError(f"GrafConfig.radius must be > 0, got {self.radius}")
        if not (0.0 <= self.near < self.far):
            raise ConfigError(
                f"GrafConfig needs 0 <= near < far, got near={self.near}, far={self.far}; "
                "put near in front of the object and far behind it (CARLA: 7.5 and 12.5 at radius 10)"
            )
        u0, u1 = self.u_range
        v0, v1 = self.v_range
        if not (u0 <= u1 and u1 - u0 <= 1.0):
            raise ConfigError(f"GrafConfig.u_range must be (low, high) with low <= high <= low + 1, got {self.u_range}")
        if not (0.0 <= v0 <= v1 <= 1.0):
            raise ConfigError(f"GrafConfig.v_range must satisfy 0 <= low <= high <= 1, got {self.v_range}")
        if not (self.bound_radius >= 0.0):
            raise ConfigError(f"GrafConfig.bound_radius must be >= 0 (0 = no bounding sphere), got {self.bound_radius}")
        if 0.0 < self.radius <= self.bound_radius:
            raise ConfigError(f"GrafConfig.bound_radius ({self.bound_radius}) must be smaller than the camera radius "
                              f"({self.radius}): the camera cannot sit inside the object's bounding sphere")
        if not (0.0 <= self.inplane_deg <= 180.0):
            raise ConfigError(f"GrafConfig.inplane_deg must be in [0, 180], got {self.inplane_deg}")

    # ----------------------------------------------------------------------------------------------
    @property
    def latent_dim(self) -> int:
        return self.dim_shape + self.dim_appearance

    @property
    def input_ch(self) -> int:
        """Point-embedding size without z (3 + 6 * multires)."""
        return 3 + 6 * self.multires

    @property
    def input_ch_views(self) -> int:
        """View-embedding size without z (3 + 6 * multires_views)."""
        return 3 + 6 * self.multires_views

    def focal(self, image_size: int | None = None) -> float:
        """Focal length in pixels: ``W / 2 / tan(fov / 2)`` (GRAF ``config.py``)."""
        w = image_size or self.image_size
        return w / 2.0 / math.tan(math.radians(self.fov_deg) / 2.0)

    def principal(self, image_size: int | None = None) -> float:
        """Principal point coordinate (same for x and y) in pixels: ``(W - 1) / 2`` or GRAF's ``W / 2``."""
        w = image_size or self.image_size
        return (w - 1) / 2.0 if self.centred_principal else w / 2.0

    def elevation_range(self) -> tuple[float, float]:
        """(min, max) elevation in radians of the pose distribution: ``pi/2 - arccos(1 - 2 v)``."""
        v0, v1 = self.v_range
        return (math.pi / 2 - math.acos(1 - 2 * v1), math.pi / 2 - math.acos(1 - 2 * v0))

    def with_render(self, **overrides: Any) -> "GrafConfig":
        """A copy with render-time fields changed (``image_size``, ``n_samples``, ``chunk``)."""
        bad = sorted(set(overrides) - set(RENDER_FIELDS))
        if bad:
            raise ConfigError(f"only render fields {RENDER_FIELDS} may be overridden at load time, not {bad}")
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["skips"] = list(self.skips)
        d["u_range"] = list(self.u_range)
        d["v_range"] = list(self.v_range)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "GrafConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown GrafConfig field(s) {unknown}; known fields: {sorted(known)}")
        d = dict(data)
        for key in ("skips", "u_range", "v_range"):
            if key in d:
                d[key] = tuple(d[key])
        return cls(**d)

    def mismatches(self, other: "GrafConfig", names: tuple[str, ...]) -> list[str]:
        """Human-readable differences of ``names`` between self (stored) and other (requested)."""
        out = []
        for n in names:
            a, b = getattr(self, n), getattr(other, n)
            if a != b:
                out.append(f"{n}: checkpoint has {a!r}, requested {b!r}")
        return out


PRESETS: dict[str, GrafConfig] = {
    # GRAF's configs/default.yaml + configs/carla.yaml, the original network size.
    "carla": GrafConfig(),
    # A CPU-sized field: 4 x 128 MLP, 32 samples per ray, 32 x 32 images, z = 32 + 32.
    "cpu": GrafConfig(netdepth=4, netwidth=128, skips=(2,), multires=6, multires_views=2, dim_shape=32,
                      dim_appearance=32, image_size=32, n_samples=32, chunk=2048),
    # The car model trained here on posed navpose data (`navpose-graf-train --objective posed`): the camera of
    # `navpose data synth` (distance 1.25 bounding-box diagonals, focal 70 px at 64 px = 35 px at 32 px, principal
    # point at the pixel centre); the object (unit diagonal) lies inside the sphere of radius 0.5, rays are sampled
    # only there. Elevation 0..90 deg (v in [0, 0.5]) as the generator dataset.
    "car": GrafConfig(netdepth=4, netwidth=64, skips=(2,), multires=6, multires_views=2, dim_shape=16,
                      dim_appearance=16, image_size=32, n_samples=24, radius=1.25,
                      fov_deg=2.0 * math.degrees(math.atan(32.0 / 70.0)), near=0.7, far=1.8, v_range=(0.0, 0.5),
                      chunk=4096, centred_principal=True, bound_radius=0.5),
}


def preset(name: str) -> GrafConfig:
    """A named configuration (``carla``: the original; ``cpu``: small, trains on a CPU)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown GRAF preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]
