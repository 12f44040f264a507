"""Pose ranges of a user's category (``navpose data synth --meshes``): options or a small YAML -> meta.json -> prior.

A procedural category takes its ranges from the table in :mod:`navpose_core.data.categories`; a category made from
the user's meshes takes them from :class:`PoseRanges`, which ``navpose data synth`` stores in the dataset's
``meta.json`` (key ``pose_ranges``, with ``symmetric``) and a generator trained on that dataset carries into its
prior (:meth:`PoseRanges.prior`), so that ``navpose fit`` / ``navpose test`` navigate and sample targets in the
ranges the data was made with.

Convention: angles in degrees (azimuth about the object's up axis, NOCS y; elevation of the camera above the
object's equator; in-plane about the optical axis), ``shift`` the range of both tx and ty in normalised image
coordinates of the 2D similarity warp (``navpose_core.warp``), ``scale`` unitless (s > 1 shrinks the object).
``azimuth`` is the navigation range (targets and limits), ``azimuth_generator`` the range of the centred
generator-training renders. The YAML file holds any subset of these keys, each a ``[min, max]`` pair::

    azimuth: [-90, 90]
    elevation: [0, 60]
    inplane: [-30, 30]
    shift: [-0.1, 0.1]
    scale: [0.9, 1.1]
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import yaml

from navpose_core.data.categories import CategorySpec
from navpose_core.errors import InvalidInputError
from navpose_core.state import PoseRange, StatePrior

Range = tuple[float, float]

RANGE_KEYS: tuple[str, ...] = ("azimuth", "elevation", "inplane", "shift", "scale", "azimuth_generator")


@dataclass(frozen=True)
class PoseRanges:
    """The sampling and navigation ranges of one category (defaults: the procedural categories' ranges).

    Convention: see the module docstring (degrees, normalised image units, unitless scale).
    """

    azimuth: Range = (-90.0, 90.0)
    elevation: Range = (0.0, 90.0)
    inplane: Range = (-50.0, 50.0)
    shift: Range = (-0.2, 0.2)
    scale: Range = (0.9, 1.2)
    azimuth_generator: Range = (-180.0, 180.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                lo, hi = (float(v) for v in value)
            except (TypeError, ValueError):
                raise InvalidInputError(f"pose range {f.name} must be two numbers [min, max], got {value!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise InvalidInputError(f"pose range {f.name} = [{lo}, {hi}] is impossible: give finite [min, max] "
                                        "with min <= max")
            object.__setattr__(self, f.name, (lo, hi))
        for name in ("azimuth", "azimuth_generator", "inplane"):
            lo, hi = getattr(self, name)
            if lo < -180.0 or hi > 180.0:
                raise InvalidInputError(f"pose range {name} = [{lo}, {hi}] degrees must lie in [-180, 180]")
        if self.elevation[0] < -90.0 or self.elevation[1] > 90.0:
            raise InvalidInputError(f"pose range elevation = {list(self.elevation)} degrees must lie in [-90, 90]")
        if self.scale[0] <= 0:
            raise InvalidInputError(f"pose range scale = {list(self.scale)} must be > 0 (s > 1 shrinks the object)")
        if self.shift[0] < -1.0 or self.shift[1] > 1.0:
            raise InvalidInputError(f"pose range shift = {list(self.shift)} must lie in [-1, 1] (normalised image units)")

    # ------------------------------------------------------------------------------------ conversions
    def to_dict(self) -> dict[str, list[float]]:
        """The meta.json / YAML form: ``{key: [min, max]}`` in degrees / normalised units."""
        return {k: [float(v[0]), float(v[1])] for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Any, where: str = "pose ranges") -> "PoseRanges":
        """Ranges from a mapping holding any subset of :data:`RANGE_KEYS` (the rest keeps the defaults)."""
        if data is None:
            return cls()
        if not isinstance(data, dict):
            raise InvalidInputError(f"{where} must be a mapping of {', '.join(RANGE_KEYS)} to [min, max], "
                                    f"got {type(data).__name__}")
        unknown = sorted(set(map(str, data)) - set(RANGE_KEYS))
        if unknown:
            raise InvalidInputError(f"{where}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(RANGE_KEYS)}")
        for key, value in data.items():
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                raise InvalidInputError(f"{where}: {key} must be a pair [min, max], got {value!r}")
        return cls(**{str(k): tuple(v) for k, v in data.items()})

    def updated(self, **ranges: Range | None) -> "PoseRanges":
        """A copy with the given (not None) ranges replaced (command-line options over a YAML file)."""
        return replace(self, **{k: v for k, v in ranges.items() if v is not None})

    def spec(self, name: str, symmetric: bool, distance: float = 1.25) -> CategorySpec:
        """The :class:`CategorySpec` the synthesis uses for a category with these ranges."""
        return CategorySpec(name, symmetric=symmetric, azimuth_generator=self.azimuth_generator,
                            azimuth_navigation=self.azimuth, elevation=self.elevation, inplane=self.inplane,
                            shift=self.shift, scale=self.scale, distance=distance)

    def prior(self, symmetric: bool) -> StatePrior:
        """The navigation prior of a generator trained on this category.

        Limits and targets are the navigation ranges; navigation starts at the middle of each range (scale 1 when
        1 lies in the range); a symmetric category, or an azimuth range of the whole circle, navigates the full
        circle periodically (as the voxel generator's bottle, bowl, can and car). The defaults give exactly the
        voxel generator's prior of the procedural categories.
        """
        limits = PoseRange.from_degrees(azimuth=self.azimuth, elevation=self.elevation, inplane=self.inplane,
                                        tx=self.shift, ty=self.shift, scale=self.scale)
        scale = 1.0 if self.scale[0] <= 1.0 <= self.scale[1] else sum(self.scale) / 2
        initial = (math.radians(sum(self.azimuth) / 2), math.radians(sum(self.elevation) / 2),
                   math.radians(sum(self.inplane) / 2), sum(self.shift) / 2, sum(self.shift) / 2, scale)
        prior = StatePrior(limits=limits, targets=limits, initial=initial, latent_limit=3.0, latent_std=1.0,
                           symmetric=bool(symmetric))
        if symmetric or (self.azimuth[0] <= -180.0 and self.azimuth[1] >= 180.0):
            prior = prior.with_full_azimuth()
        return prior


def read_pose_ranges(path: Path) -> PoseRanges:
    """Ranges from a small YAML file (module docstring); a bad file is one clear error."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InvalidInputError(f"cannot read the pose-range file {path}: {exc.strerror or exc}; check the path") from None
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"pose-range file {path} is not valid YAML ({str(exc).splitlines()[0]}); "
                                "write keys like 'elevation: [0, 60]'") from None
    return PoseRanges.from_dict(data, where=f"pose-range file {path}")


def prior_from_meta(meta: dict[str, Any]) -> StatePrior | None:
    """The prior recorded in a dataset's (or generator checkpoint's) category facts; None when they hold none."""
    if not isinstance(meta, dict) or meta.get("pose_ranges") is None:
        return None
    return PoseRanges.from_dict(meta["pose_ranges"], where="meta.json pose_ranges").prior(bool(meta.get("symmetric")))


__all__ = ["PoseRanges", "RANGE_KEYS", "read_pose_ranges", "prior_from_meta"]
