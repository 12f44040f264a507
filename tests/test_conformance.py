"""The conformance kit: it passes a good generator/policy and names each way a bad one breaks the contract."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor

from navpose_core.errors import NavposeError
from navpose_core.policies.gd import GDPolicy
from navpose_core.protocols import Generator, Observation
from navpose_core.state import NavState
from navpose_core.testing import (
    ConformanceError,
    TinyGenerator,
    check_generator,
    check_policy,
    generator_problems,
    policy_problems,
)
from navpose_core.testing.conformance import check_generator_class, check_policy_class


def _tiny(cls: type[TinyGenerator] = TinyGenerator, **kwargs: object) -> TinyGenerator:
    return cls(image_size=16, latent_dim=3, **kwargs)


# ------------------------------------------------------------------------------------ bad generators
class WrongShape(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        return super().render(state)[:, :, :-1]


class ReturnsNaN(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        image = super().render(state)
        return torch.where(torch.arange(image.shape[-1]) == 3, torch.nan, image)


class OutOfRange(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        return (super().render(state) + 1.0) * 127.5  # [0, 255]


class CutsLatentGradient(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        return super().render(NavState(state.rotation, state.translation, state.latent.detach()))


class CutsRotationGradient(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        return super().render(NavState(state.rotation.detach(), state.translation, state.latent))


class CutsTranslationGradient(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        return super().render(NavState(state.rotation, state.translation.detach(), state.latent))


class Detached(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        with torch.no_grad():
            return super().render(state)


class NonDeterministic(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        image = super().render(state)
        return (image + 0.01 * torch.randn_like(image)).clamp(-1, 1)


class SilentOnWrongLatent(TinyGenerator):
    def render(self, state: NavState) -> Tensor:  # truncates any longer z instead of refusing it
        return super().render(NavState(state.rotation, state.translation, state.latent[:, : self.latent_dim]))


class PlainErrorOnWrongLatent(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        if state.latent_dim != self.latent_dim:
            raise ValueError("bad z")
        return super().render(state)


class IntegerImage(TinyGenerator):
    def render(self, state: NavState) -> Tensor:
        return super().render(state).round().to(torch.int64)


class MissingAttributes:
    def prior(self):  # type: ignore[no-untyped-def]
        return TinyGenerator().prior()

    def render(self, state: NavState) -> Tensor:
        return torch.zeros(state.batch_size, 3, 8, 8)


@pytest.mark.parametrize("symmetric", [False, True], ids=["asymmetric", "symmetric"])
def test_tiny_generator_conforms(symmetric):
    gen = _tiny(symmetric=symmetric)
    assert generator_problems(gen) == []
    check_generator(gen)  # does not raise
    assert isinstance(gen, Generator)


@pytest.mark.parametrize(("cls", "expected"), [
    (WrongShape, "render returned shape (2, 3, 15, 16), expected (2, 3, 16, 16)"),
    (ReturnsNaN, "render returned NaN/inf values"),
    (OutOfRange, "expected [-1, 1]"),
    (CutsLatentGradient, "no (finite) gradient reaches the latent z of the state"),
    (CutsRotationGradient, "no (finite) gradient reaches the elevation of the state"),
    (CutsTranslationGradient, "no (finite) gradient reaches the translation of the state"),
    (Detached, "render output does not require grad"),
    (NonDeterministic, "render is not deterministic"),
    (SilentOnWrongLatent, "render accepted z of length 4 (expected 3)"),
    (PlainErrorOnWrongLatent, "must raise a navpose error (InvalidInputError), got ValueError: bad z"),
    (IntegerImage, "render returned dtype torch.int64, expected a float dtype"),
], ids=lambda v: v.__name__ if isinstance(v, type) else None)
def test_check_generator_names_the_problem(cls, expected):
    gen = _tiny(cls)
    problems = generator_problems(gen)
    assert any(expected in p for p in problems), problems
    with pytest.raises(ConformanceError) as info:
        check_generator(gen)
    assert f"{cls.__name__} does not conform to Generator" in str(info.value) and expected in str(info.value)
    assert isinstance(info.value, NavposeError) and isinstance(info.value, AssertionError)


def test_rotation_gradient_cut_reports_every_angle():
    problems = generator_problems(_tiny(CutsRotationGradient))
    assert [p for p in problems if "gradient" in p] == [
        f"no (finite) gradient reaches the {name} of the state" for name in ("azimuth", "elevation", "in-plane rotation")
    ]


def test_symmetric_generator_is_not_asked_for_an_azimuth_gradient():
    problems = generator_problems(_tiny(CutsRotationGradient, symmetric=True))
    assert not any("azimuth" in p for p in problems) and any("elevation" in p for p in problems)


def test_missing_attributes_and_signatures_are_reported():
    problems = generator_problems(MissingAttributes())
    assert "attribute latent_dim must be int, got None" in problems
    assert "attribute category must be str, got None" in problems


def test_class_check_builds_with_defaults_and_skips_generators_that_need_arguments():
    problems, notes = check_generator_class(TinyGenerator)
    assert problems == [] and notes == ["category=tiny latent_dim=4 image_size=32"]

    class NeedsCheckpoint(TinyGenerator):
        def __init__(self, checkpoint: str | None = None) -> None:
            if checkpoint is None:
                from navpose_core.errors import CheckpointError
                raise CheckpointError("NeedsCheckpoint has no checkpoint; pass checkpoint=PATH")
            super().__init__()

    problems, notes = check_generator_class(NeedsCheckpoint)
    assert problems == [] and "the full kit was not run" in notes[0] and "pass checkpoint=PATH" in notes[0]

    class CrashesOnBuild(TinyGenerator):
        def __init__(self) -> None:
            raise ZeroDivisionError("bug in the plugin")

    problems, _ = check_generator_class(CrashesOnBuild)
    assert problems == ["cannot be built with its default arguments: ZeroDivisionError: bug in the plugin"]


# -------------------------------------------------------------------------------------------- policies
class ReturnsTensor:
    def act(self, observation: Observation, generator: Generator) -> Tensor:
        return torch.zeros(observation.state.batch_size, 6 + generator.latent_dim)


class ReturnsNaNAction:
    def act(self, observation: Observation, generator: Generator) -> NavState:
        s = observation.state
        return NavState(torch.full_like(s.rotation, torch.nan), s.translation * 0, s.latent * 0)


class WrongLatentAction:
    def act(self, observation: Observation, generator: Generator) -> NavState:
        return NavState.zeros(observation.state.batch_size, generator.latent_dim + 2)


class Raises:
    def act(self, observation: Observation, generator: Generator) -> NavState:
        raise RuntimeError("policy exploded")


class WrongSignature:
    def act(self, target: Tensor) -> NavState:  # the contract is act(observation, generator)
        raise NotImplementedError


def test_check_policy_passes_gd():
    gen = _tiny()
    policy = GDPolicy(gen, steps=2, loss="l1")
    assert policy_problems(policy, gen) == []
    check_policy(policy, gen)
    problems, _ = check_policy_class(GDPolicy)
    assert problems == []


@pytest.mark.parametrize(("policy", "expected"), [
    (ReturnsTensor(), "act must return a NavState (the state increment), got Tensor"),
    (ReturnsNaNAction(), "act returned NaN/inf"),
    (WrongLatentAction(), "act returned batch 2 / latent 5, expected 2 / 3"),
    (Raises(), "act(observation, generator) raised RuntimeError: policy exploded"),
    (WrongSignature(), "act must take parameters (observation, generator), found (target)"),
], ids=["returns-tensor", "nan-action", "wrong-latent", "raises", "wrong-signature"])
def test_check_policy_names_the_problem(policy, expected):
    gen = _tiny()
    assert any(expected in p for p in policy_problems(policy, gen)), policy_problems(policy, gen)
    with pytest.raises(ConformanceError, match="does not conform to NavPolicy"):
        check_policy(policy, gen)
