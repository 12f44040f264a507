"""The plugin contract: the ``Generator`` protocol and the ``NavPolicy`` contract (contract version 1).

A generator plugin is a ``torch.nn.Module`` that provides the attributes and methods of
:class:`Generator` (subclassing the protocol is optional, structural typing). A policy plugin is a
subclass of :data:`POLICY_BASE` (``navpose_core.policies.base.NavPolicyModule``, a LightningModule)
that implements ``act``: that is what ``navpose fit|test|validate|predict`` run, so it is the one
policy contract; :class:`NavPolicy` lists the members the commands use. A plugin may declare the
contract version it was written for with a ``NAVPOSE_CONTRACT_VERSION`` attribute (on the class or
its module); navpose refuses a plugin or a checkpoint of another version when it loads it. Check a
plugin with :mod:`navpose_core.testing` (``check_generator``, ``check_policy``) or
``navpose plugins check NAME``.

Convention: images exchanged through the contract are float tensors (B, 3, H, W), RGB, values in
[-1, 1], square (H = W = ``image_size``). A generator that works in another colour order or range
converts at its boundary and documents it. States follow :mod:`navpose_core.state`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from torch import Tensor

from navpose_core.state import NavState, StatePrior

CONTRACT_VERSION = 1
"""Bumped on any incompatible change of the protocols below; checked when a plugin or a policy checkpoint is loaded."""

POLICY_BASE = "navpose_core.policies.base.NavPolicyModule"
"""The class every policy plugin subclasses (named, not imported: this module stays below Lightning)."""


@runtime_checkable
class Generator(Protocol):
    """A fixed, differentiable, pose-aware generator: the simulator.

    Attributes a generator declares:

    * ``latent_dim`` (int): size D of z.
    * ``image_size`` (int): side of the square images it renders.
    * ``category`` (str): the object category it models (``"mug"``, ``"car"``, ...).

    ``render`` must be differentiable with respect to the state's rotation, translation and latent,
    batch-agnostic and follow the module's device.
    """

    latent_dim: int
    image_size: int
    category: str

    def prior(self) -> StatePrior:
        """The category's navigation space: state limits, target ranges, mean initial pose."""
        ...

    def render(self, state: NavState) -> Tensor:
        """Images (B, 3, image_size, image_size), RGB in [-1, 1], of the states."""
        ...


@runtime_checkable
class LatentEncoder(Protocol):
    """Optional generator capability: a deterministic estimate of z from an image (used for z0)."""

    def encode(self, image: Tensor) -> Tensor:
        """(B, 3, H, W) RGB in [-1, 1] -> (B, latent_dim)."""
        ...


@runtime_checkable
class PointRenderer(Protocol):
    """Optional generator capability: render only some pixels (patch sampling for ray-based models).

    Convention: ``points`` (B, N, 2) are (x, y) in normalised image coordinates [-1, 1]
    (x right, y down, ``align_corners=True``), on the final (warped) image; returns (B, 3, N).
    """

    def render_points(self, state: NavState, points: Tensor) -> Tensor:
        ...


@dataclass(frozen=True)
class Observation:
    """What a policy sees at one step.

    Convention: ``target`` and ``rendering`` are (B, 3, H, W) RGB in [-1, 1]; ``rendering`` is the
    generator's image of ``state``; ``step`` counts from 0 within an episode.
    """

    target: Tensor
    rendering: Tensor
    state: NavState
    step: int


@runtime_checkable
class NavPolicy(Protocol):
    """The policy contract: a :data:`POLICY_BASE` subclass whose ``act`` maps an observation to an action.

    A plugin implements ``act`` (and, if it learns, ``training_step``/``configure_optimizers``);
    :data:`POLICY_BASE` provides the rest of what the commands call: the episode loop
    (``navigate``, ``predict_states``), the test loop and report, checkpoint identity, and the
    options ``steps``, ``refine_steps`` (the ``NAME+gdN`` hybrid) and ``allow_untrained``. Its
    constructor takes the generator as ``generator`` and has defaults for every other argument.

    ``generator`` is passed to ``act`` so that strategies that differentiate through it (gradient
    descent) can; learned policies may ignore it.
    """

    policy_name: str
    steps: int
    refine_steps: int

    def act(self, observation: Observation, generator: Generator) -> NavState:
        """The action (a state increment, the generator's latent size) for each sample of the batch."""
        ...

    def predict_states(self, target: Tensor) -> NavState:
        """Final states for target images (B, 3, H, W) RGB in [-1, 1]."""
        ...
