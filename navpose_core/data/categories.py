"""The per-category table of synthetic-data facts: symmetry, pose ranges, canonical distance.

This is the ONE place where the synthetic pose ranges live.

Convention: angles in degrees in the table (converted to radians by :meth:`CategorySpec.pose_range`);
azimuth about the object's up axis (NOCS y), elevation of the camera above the object's equator,
in-plane about the optical axis; (tx, ty) in normalised image coordinates of the 2D similarity warp
(``navpose_core.warp``); s unitless (s > 1 shrinks the object). ``distance`` is the depth of the
object's origin in the centred render, in units of the object's bounding-box diagonal (NOCS
normalisation: diagonal = 1). The default 1.25 guarantees that no object is clipped in a centred
render (s = 1): the bounding sphere (radius 0.5) projects to at most 70 * 0.5 / sqrt(d^2 - 0.25)
<= 31.5 px of a 64 px image for d >= 1.22 (Chen's focal, 70 px at 64 px).

Purposes: ``generator`` sets are centred renders (ip = tx = ty = 0, s = 1, azimuth over the full
circle) as Chen et al.'s training hdf5; ``navigation`` sets sample the full state (in-plane ±50°,
s in [0.9, 1.2], t in ±0.2) with azimuth ±90° (the voxel navigation prior), full circle for the car.
"""

from __future__ import annotations

from dataclasses import dataclass

from navpose_core.errors import InvalidInputError
from navpose_core.state import PoseRange

PURPOSES: tuple[str, ...] = ("generator", "navigation")

Range = tuple[float, float]


@dataclass(frozen=True)
class CategorySpec:
    """Facts about one synthetic category.

    Convention: ranges in degrees / normalised image units / unitless scale; ``distance`` in
    bounding-box diagonals; ``symmetric`` means rotation about the object's y axis is unobservable.
    """

    name: str
    symmetric: bool
    azimuth_generator: Range = (-180.0, 180.0)
    azimuth_navigation: Range = (-90.0, 90.0)
    elevation: Range = (0.0, 90.0)
    inplane: Range = (-50.0, 50.0)
    shift: Range = (-0.2, 0.2)
    scale: Range = (0.9, 1.2)
    distance: float = 1.25

    def __post_init__(self) -> None:
        for fname in ("azimuth_generator", "azimuth_navigation", "elevation", "inplane", "shift", "scale"):
            lo, hi = getattr(self, fname)
            if lo > hi:
                raise InvalidInputError(
                    f"category {self.name!r}: range {fname} is impossible: min {lo} > max {hi}; give (min, max) with min <= max"
                )
        if self.scale[0] <= 0:
            raise InvalidInputError(f"category {self.name!r}: scale range {self.scale} must be > 0")
        if self.distance <= 0.5:
            raise InvalidInputError(
                f"category {self.name!r}: distance {self.distance} must exceed 0.5 (the object's bounding radius)"
            )

    def pose_range(self, purpose: str) -> PoseRange:
        """The sampling range of the six state components for a purpose, radians / normalised units."""
        check_purpose(purpose)
        if purpose == "generator":
            return PoseRange.from_degrees(azimuth=self.azimuth_generator, elevation=self.elevation,
                                          inplane=(0.0, 0.0), tx=(0.0, 0.0), ty=(0.0, 0.0), scale=(1.0, 1.0))
        return PoseRange.from_degrees(azimuth=self.azimuth_navigation, elevation=self.elevation,
                                      inplane=self.inplane, tx=self.shift, ty=self.shift, scale=self.scale)


CATEGORY_TABLE: dict[str, CategorySpec] = {
    "bottle": CategorySpec("bottle", symmetric=True),
    "bowl": CategorySpec("bowl", symmetric=True),
    "camera": CategorySpec("camera", symmetric=False),
    "can": CategorySpec("can", symmetric=True),
    "laptop": CategorySpec("laptop", symmetric=False),
    "mug": CategorySpec("mug", symmetric=False),
    "car": CategorySpec("car", symmetric=False, azimuth_navigation=(-180.0, 180.0)),
}

CATEGORIES: tuple[str, ...] = tuple(CATEGORY_TABLE)


def check_purpose(purpose: str) -> str:
    if purpose not in PURPOSES:
        raise InvalidInputError(f"unknown purpose {purpose!r}; valid purposes: {', '.join(PURPOSES)}")
    return purpose


def category_spec(name: str) -> CategorySpec:
    """The table entry of a category; an unknown name lists the valid ones."""
    try:
        return CATEGORY_TABLE[name]
    except KeyError:
        raise InvalidInputError(
            f"unknown category {name!r}; valid categories: {', '.join(CATEGORIES)}"
        ) from None
