"""The navigation state, its action and the category prior.

Convention: a state is (rotation, translation, latent), batched along dim 0.

* ``rotation`` (B, 3), radians, order (azimuth, elevation, in-plane).
  Azimuth turns the object about its own up axis (NOCS y), elevation tilts the camera above the
  object's equator (about x), in-plane turns the image about the optical axis. The mapping to a
  camera-frame rotation matrix is :func:`navpose_core.geometry.state_rotation_matrix`.
* ``translation`` (B, 3), order (tx, ty, s): the 2D similarity warp applied to the generator's
  centred rendering (Chen et al. 2020). The output pixel ``p`` (normalised coordinates in [-1, 1],
  x right, y down, ``align_corners=True``) samples the centred rendering at ``s * (R(inplane) p + t)``,
  so ``s > 1`` shrinks the object and ``t`` moves it by ``-t / s`` in the image.
* ``latent`` (B, D): the generator's latent code z (shape and appearance), unitless.

An action has the same layout and units as a state: it is the increment
``state_{t+1} = clamp(state_t + action_t)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import torch
from torch import Tensor

from navpose_core.errors import InvalidInputError

POSE_DIM = 6
POSE_NAMES: tuple[str, ...] = ("azimuth", "elevation", "inplane", "tx", "ty", "scale")


@dataclass(frozen=True)
class NavState:
    """A batch of navigation states (or actions: same layout).

    Convention: rotation (B, 3) radians (azimuth, elevation, in-plane); translation (B, 3)
    (tx, ty, s) in normalised image coordinates / unitless scale; latent (B, D).
    """

    rotation: Tensor
    translation: Tensor
    latent: Tensor

    def __post_init__(self) -> None:
        for name in ("rotation", "translation", "latent"):
            value = getattr(self, name)
            if not isinstance(value, Tensor):
                raise InvalidInputError(f"NavState.{name} must be a torch.Tensor, got {type(value).__name__}")
        if self.rotation.ndim != 2 or self.rotation.shape[1] != 3:
            raise InvalidInputError(
                f"NavState.rotation must have shape (B, 3) (azimuth, elevation, in-plane), got {tuple(self.rotation.shape)}"
            )
        if self.translation.ndim != 2 or self.translation.shape[1] != 3:
            raise InvalidInputError(
                f"NavState.translation must have shape (B, 3) (tx, ty, s), got {tuple(self.translation.shape)}"
            )
        if self.latent.ndim != 2:
            raise InvalidInputError(f"NavState.latent must have shape (B, D), got {tuple(self.latent.shape)}")
        b = self.rotation.shape[0]
        if self.translation.shape[0] != b or self.latent.shape[0] != b:
            raise InvalidInputError(
                "NavState parts disagree on the batch size: rotation "
                f"{self.rotation.shape[0]}, translation {self.translation.shape[0]}, latent {self.latent.shape[0]}"
            )

    # ----------------------------------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return int(self.rotation.shape[0])

    @property
    def latent_dim(self) -> int:
        return int(self.latent.shape[1])

    @property
    def pose(self) -> Tensor:
        """(B, 6): azimuth, elevation, in-plane, tx, ty, s."""
        return torch.cat([self.rotation, self.translation], dim=1)

    def as_vector(self) -> Tensor:
        """(B, 6 + D): azimuth, elevation, in-plane, tx, ty, s, z..."""
        return torch.cat([self.rotation, self.translation, self.latent], dim=1)

    @classmethod
    def from_vector(cls, vector: Tensor) -> "NavState":
        if vector.ndim != 2 or vector.shape[1] < POSE_DIM:
            raise InvalidInputError(
                f"a state vector must have shape (B, 6 + D), got {tuple(vector.shape)}"
            )
        return cls(vector[:, 0:3], vector[:, 3:6], vector[:, 6:])

    @classmethod
    def zeros(cls, batch_size: int, latent_dim: int, device: torch.device | str | None = None,
              dtype: torch.dtype = torch.float32) -> "NavState":
        z = torch.zeros(batch_size, 3, device=device, dtype=dtype)
        return cls(z, z.clone(), torch.zeros(batch_size, latent_dim, device=device, dtype=dtype))

    def __add__(self, other: "NavState") -> "NavState":
        return NavState(self.rotation + other.rotation, self.translation + other.translation,
                        self.latent + other.latent)

    def __sub__(self, other: "NavState") -> "NavState":
        return NavState(self.rotation - other.rotation, self.translation - other.translation,
                        self.latent - other.latent)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "NavState":
        return NavState(self.rotation.to(device=device, dtype=dtype), self.translation.to(device=device, dtype=dtype),
                        self.latent.to(device=device, dtype=dtype))

    def detach(self) -> "NavState":
        return NavState(self.rotation.detach(), self.translation.detach(), self.latent.detach())

    def clone(self) -> "NavState":
        return NavState(self.rotation.clone(), self.translation.clone(), self.latent.clone())

    def index(self, idx: Tensor | slice | int) -> "NavState":
        if isinstance(idx, int):
            idx = slice(idx, idx + 1)
        return NavState(self.rotation[idx], self.translation[idx], self.latent[idx])

    def repeat_interleave(self, n: int) -> "NavState":
        return NavState(self.rotation.repeat_interleave(n, 0), self.translation.repeat_interleave(n, 0),
                        self.latent.repeat_interleave(n, 0))

    @staticmethod
    def cat(states: "list[NavState]") -> "NavState":
        return NavState(torch.cat([s.rotation for s in states]), torch.cat([s.translation for s in states]),
                        torch.cat([s.latent for s in states]))

    def is_finite(self) -> bool:
        return bool(torch.isfinite(self.as_vector()).all())

    def check_finite(self, what: str = "state") -> None:
        vec = self.as_vector()
        bad = ~torch.isfinite(vec)
        if bool(bad.any()):
            rows, cols = torch.nonzero(bad, as_tuple=True)
            names = [POSE_NAMES[c] if c < POSE_DIM else f"z[{c - POSE_DIM}]" for c in cols[:3].tolist()]
            raise InvalidInputError(
                f"{what} contains NaN or inf (sample {rows[0].item()}, component(s) {', '.join(names)}); "
                "states must be finite: check the inputs and the learning rates"
            )


Action = NavState
"""An action is a state increment with the same layout and units as :class:`NavState`."""


@dataclass(frozen=True)
class PoseRange:
    """Closed ranges for the six pose components.

    Convention: angles in radians, (tx, ty) in normalised image coordinates, s unitless;
    each field is (low, high) with low <= high.
    """

    azimuth: tuple[float, float]
    elevation: tuple[float, float]
    inplane: tuple[float, float]
    tx: tuple[float, float]
    ty: tuple[float, float]
    scale: tuple[float, float]

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = getattr(self, f.name)
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise InvalidInputError(f"PoseRange.{f.name} must be finite, got ({lo}, {hi})")
            if lo > hi:
                raise InvalidInputError(
                    f"PoseRange.{f.name} is impossible: min {lo} > max {hi}; give (min, max) with min <= max"
                )

    def low(self) -> list[float]:
        return [getattr(self, n)[0] for n in POSE_NAMES]

    def high(self) -> list[float]:
        return [getattr(self, n)[1] for n in POSE_NAMES]

    def contains(self, other: "PoseRange") -> bool:
        return all(getattr(self, n)[0] <= getattr(other, n)[0] + 1e-9 and getattr(other, n)[1] <= getattr(self, n)[1] + 1e-9
                   for n in POSE_NAMES)

    @classmethod
    def from_degrees(cls, azimuth: tuple[float, float], elevation: tuple[float, float],
                     inplane: tuple[float, float], tx: tuple[float, float], ty: tuple[float, float],
                     scale: tuple[float, float]) -> "PoseRange":
        r = math.radians
        return cls((r(azimuth[0]), r(azimuth[1])), (r(elevation[0]), r(elevation[1])),
                   (r(inplane[0]), r(inplane[1])), tx, ty, scale)


def _chen_limits() -> PoseRange:
    return PoseRange.from_degrees(azimuth=(-90.0, 90.0), elevation=(0.0, 90.0), inplane=(-50.0, 50.0),
                                  tx=(-0.2, 0.2), ty=(-0.2, 0.2), scale=(0.9, 1.2))


@dataclass(frozen=True)
class StatePrior:
    """What a generator declares about its category's navigation space.

    Convention: ``limits`` bound every reachable state (the transition clamps to them);
    ``targets`` is the range goal states are sampled from (inside ``limits``); ``initial`` is the
    mean pose (azimuth, elevation, in-plane, tx, ty, s) where navigation starts; latent targets are
    drawn from N(0, latent_std^2) clamped to [-latent_limit, latent_limit]. With
    ``periodic_azimuth`` the azimuth wraps to [-pi, pi) instead of being clamped, and the expert
    takes the short way round. ``symmetric``: rotation about the object's y axis is not observable
    and not penalised (bottle, bowl, can).
    """

    limits: PoseRange = field(default_factory=_chen_limits)
    targets: PoseRange = field(default_factory=_chen_limits)
    initial: tuple[float, float, float, float, float, float] = (0.0, math.pi / 4, 0.0, 0.0, 0.0, 1.0)
    latent_limit: float = 3.0
    latent_std: float = 1.0
    periodic_azimuth: bool = False
    symmetric: bool = False

    def __post_init__(self) -> None:
        if not self.limits.contains(self.targets):
            raise InvalidInputError("StatePrior.targets must lie inside StatePrior.limits")
        if len(self.initial) != POSE_DIM:
            raise InvalidInputError(f"StatePrior.initial needs {POSE_DIM} values, got {len(self.initial)}")
        if self.latent_limit <= 0 or self.latent_std < 0:
            raise InvalidInputError("StatePrior.latent_limit must be > 0 and latent_std >= 0")

    def with_full_azimuth(self) -> "StatePrior":
        """The same prior over the full azimuth circle (periodic)."""
        full = (-math.pi, math.pi)
        return replace(self, limits=replace(self.limits, azimuth=full), targets=replace(self.targets, azimuth=full),
                       periodic_azimuth=True)

    # ----------------------------------------------------------------------------------------------
    def _bounds(self, ref: Tensor) -> tuple[Tensor, Tensor]:
        low = torch.tensor(self.limits.low(), device=ref.device, dtype=ref.dtype)
        high = torch.tensor(self.limits.high(), device=ref.device, dtype=ref.dtype)
        return low, high

    def clamp(self, state: NavState) -> NavState:
        """Clamp (and wrap the azimuth, when periodic) a state into the limits."""
        pose = state.pose
        low, high = self._bounds(pose)
        clamped = torch.maximum(torch.minimum(pose, high), low)
        if self.periodic_azimuth:
            clamped = torch.cat([wrap_angle(pose[:, :1]), clamped[:, 1:]], dim=1)
        latent = state.latent.clamp(-self.latent_limit, self.latent_limit)
        return NavState(clamped[:, 0:3], clamped[:, 3:6], latent)

    def initial_state(self, batch_size: int, latent_dim: int, device: torch.device | str | None = None,
                      dtype: torch.dtype = torch.float32) -> NavState:
        pose = torch.tensor(self.initial, device=device, dtype=dtype).expand(batch_size, POSE_DIM).clone()
        return NavState(pose[:, 0:3], pose[:, 3:6], torch.zeros(batch_size, latent_dim, device=device, dtype=dtype))

    def sample(self, batch_size: int, latent_dim: int, generator: torch.Generator | None = None,
               device: torch.device | str | None = None, dtype: torch.dtype = torch.float32,
               pose_range: PoseRange | None = None) -> NavState:
        """Goal states drawn uniformly from ``targets`` (or ``pose_range``), z ~ clamped N(0, std^2).

        Sampling happens on the CPU with ``generator`` so the same seed gives the same states on
        every device.
        """
        rng = pose_range or self.targets
        low = torch.tensor(rng.low(), dtype=torch.float64)
        high = torch.tensor(rng.high(), dtype=torch.float64)
        u = torch.rand(batch_size, POSE_DIM, generator=generator, dtype=torch.float64)
        pose = (low + (high - low) * u).to(dtype)
        z = (torch.randn(batch_size, latent_dim, generator=generator) * self.latent_std)
        z = z.clamp(-self.latent_limit, self.latent_limit).to(dtype)
        state = NavState(pose[:, 0:3], pose[:, 3:6], z)
        return state.to(device=device)


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap radians to [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
