"""Conformance kit for plugin authors: ``check_generator`` and ``check_policy``.

Use in a plugin's own tests::

    from navpose_core.testing import check_generator
    check_generator(MyGenerator())          # raises ConformanceError listing every problem

``navpose plugins check NAME`` runs the same checks on installed plugins.
"""

from __future__ import annotations

import inspect
from typing import Any

import torch
from torch import Tensor

from navpose_core.errors import NavposeError
from navpose_core.protocols import POLICY_BASE, Generator, NavPolicy, Observation
from navpose_core.state import NavState, StatePrior


class ConformanceError(NavposeError, AssertionError):
    """A plugin does not satisfy the navpose contract; the message lists every problem."""


def _signature_problems(cls: type, method: str, params: list[str]) -> list[str]:
    fn = getattr(cls, method, None)
    if fn is None or not callable(fn):
        return [f"missing method {method}({', '.join(params)})"]
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return []
    names = [p for p in sig.parameters if p != "self"]
    required = [p.name for p in sig.parameters.values()
                if p.name != "self" and p.default is inspect.Parameter.empty
                and p.kind in (p.POSITIONAL_OR_KEYWORD, p.POSITIONAL_ONLY, p.KEYWORD_ONLY)]
    problems = []
    if names[: len(params)] != params:
        problems.append(f"{method} must take parameters ({', '.join(params)}), found ({', '.join(names)})")
    extra = [r for r in required if r not in params]
    if extra:
        problems.append(f"{method} has extra required parameters {extra}; give them defaults")
    return problems


def generator_problems(generator: Any, batch_size: int = 2, seed: int = 0) -> list[str]:
    """Every way ``generator`` breaks the Generator contract (empty list: conforms)."""
    problems: list[str] = []
    for attr, typ in (("latent_dim", int), ("image_size", int), ("category", str)):
        value = getattr(generator, attr, None)
        if not isinstance(value, typ) or isinstance(value, bool):
            problems.append(f"attribute {attr} must be {typ.__name__}, got {value!r}")
    problems += _signature_problems(type(generator), "render", ["state"])
    problems += _signature_problems(type(generator), "prior", [])
    if problems:
        return problems
    if generator.latent_dim < 0 or generator.image_size <= 0:
        return [f"latent_dim ({generator.latent_dim}) must be >= 0 and image_size ({generator.image_size}) > 0"]
    try:
        prior = generator.prior()
    except Exception as exc:
        return [f"prior() raised {type(exc).__name__}: {exc}"]
    if not isinstance(prior, StatePrior):
        return [f"prior() must return navpose_core.state.StatePrior, got {type(prior).__name__}"]
    g = torch.Generator().manual_seed(seed)
    state = prior.sample(batch_size, generator.latent_dim, generator=g)
    device = _device_of(generator)
    state = state.to(device)
    leaf = NavState(state.rotation.clone().requires_grad_(True), state.translation.clone().requires_grad_(True),
                    state.latent.clone().requires_grad_(True))
    try:
        image = generator.render(leaf)
    except Exception as exc:
        return [f"render(state) raised {type(exc).__name__}: {exc}"]
    size = generator.image_size
    if not isinstance(image, Tensor):
        return [f"render must return a torch.Tensor, got {type(image).__name__}"]
    if tuple(image.shape) != (batch_size, 3, size, size):
        problems.append(f"render returned shape {tuple(image.shape)}, expected {(batch_size, 3, size, size)}")
        return problems
    if not image.is_floating_point():
        problems.append(f"render returned dtype {image.dtype}, expected a float dtype")
    if not bool(torch.isfinite(image).all()):
        problems.append("render returned NaN/inf values")
        return problems
    lo, hi = float(image.detach().min()), float(image.detach().max())
    if lo < -1.0 - 1e-4 or hi > 1.0 + 1e-4:
        problems.append(f"render values span [{lo:.3g}, {hi:.3g}], expected [-1, 1]")
    if image.device != device:
        problems.append(f"render output is on {image.device}, the generator on {device}")
    if not image.requires_grad:  # rendered under no_grad, detached, or through numpy: backward would crash
        problems.append("render output does not require grad: it is detached from the state (no_grad, .detach(), "
                        "numpy?); no gradient reaches rotation, translation or z")
    else:
        weights = torch.linspace(0.5, 1.5, image.numel(), device=image.device).view_as(image)
        (image * weights).sum().backward()
    for name, t, cols in (("azimuth", leaf.rotation, [0]), ("elevation", leaf.rotation, [1]),
                          ("in-plane rotation", leaf.rotation, [2]), ("translation", leaf.translation, [0, 1, 2]),
                          ("latent z", leaf.latent, list(range(generator.latent_dim)))):
        if not cols or (name == "azimuth" and prior.symmetric) or not image.requires_grad:
            continue  # a symmetric object does not change under azimuth; a detached output is reported above
        grad = t.grad
        if grad is None or not bool(torch.isfinite(grad).all()) or float(grad[:, cols].abs().sum()) == 0.0:
            problems.append(f"no (finite) gradient reaches the {name} of the state")
    with torch.no_grad():
        again = generator.render(state)
        first = generator.render(state)
    if not torch.equal(again, first):
        problems.append("render is not deterministic: the same state gave two different images")
    bad_latent = NavState(state.rotation, state.translation,
                          torch.zeros(batch_size, generator.latent_dim + 1, device=device))
    try:
        with torch.no_grad():
            generator.render(bad_latent)
        problems.append(f"render accepted z of length {generator.latent_dim + 1} (expected {generator.latent_dim}); "
                        "it must raise a clear error")
    except NavposeError:
        pass
    except Exception as exc:
        problems.append(f"z of the wrong length must raise a navpose error (InvalidInputError), got "
                        f"{type(exc).__name__}: {exc}")
    if isinstance(generator, torch.nn.Module) and torch.cuda.is_available():
        try:
            gpu = generator.to("cuda")
            out = gpu.render(state.to("cuda"))
            if out.device.type != "cuda":
                problems.append("after .to('cuda') render does not return CUDA tensors")
            generator.to(device)
        except Exception as exc:
            problems.append(f"device move to CUDA failed: {type(exc).__name__}: {exc}")
    return problems


def check_generator(generator: Any, batch_size: int = 2, seed: int = 0) -> None:
    """Raise :class:`ConformanceError` listing every problem of ``generator`` (no problem: returns)."""
    problems = generator_problems(generator, batch_size, seed)
    if problems:
        raise ConformanceError(f"{type(generator).__name__} does not conform to Generator:\n- " + "\n- ".join(problems))


def _base_problems(cls: type) -> list[str]:
    """The policy contract's first clause: the commands run only subclasses of :data:`POLICY_BASE`."""
    from navpose_core.policies.base import NavPolicyModule

    if isinstance(cls, type) and issubclass(cls, NavPolicyModule):
        return []
    return [f"{cls.__name__} is not a subclass of {POLICY_BASE}: navpose fit/test/predict cannot run it; "
            "subclass NavPolicyModule and implement act(observation, generator)"]


def policy_problems(policy: Any, generator: Generator, batch_size: int = 2, seed: int = 0) -> list[str]:
    """Every way ``policy`` breaks the NavPolicy contract when driving ``generator``."""
    problems = _base_problems(type(policy)) + _signature_problems(type(policy), "act", ["observation", "generator"])
    if any(p.startswith("act ") or p.startswith("missing method act") for p in problems):
        return problems
    prior = generator.prior()
    g = torch.Generator().manual_seed(seed)
    goal = prior.sample(batch_size, generator.latent_dim, generator=g)
    state = prior.initial_state(batch_size, generator.latent_dim)
    with torch.no_grad():
        target, rendering = generator.render(goal), generator.render(state)
    obs = Observation(target, rendering, state, 0)
    try:
        action = policy.act(obs, generator)
    except Exception as exc:
        return [f"act(observation, generator) raised {type(exc).__name__}: {exc}"]
    if not isinstance(action, NavState):
        return [f"act must return a NavState (the state increment), got {type(action).__name__}"]
    if action.batch_size != batch_size or action.latent_dim != generator.latent_dim:
        problems.append(f"act returned batch {action.batch_size} / latent {action.latent_dim}, expected "
                        f"{batch_size} / {generator.latent_dim}")
    if not action.is_finite():
        problems.append("act returned NaN/inf")
    return problems


def check_policy(policy: Any, generator: Generator, batch_size: int = 2, seed: int = 0) -> None:
    problems = policy_problems(policy, generator, batch_size, seed)
    if problems:
        raise ConformanceError(f"{type(policy).__name__} does not conform to NavPolicy:\n- " + "\n- ".join(problems))


def check_generator_class(cls: type, run: bool = True) -> tuple[list[str], list[str]]:
    """Static checks of a generator class, then (``run``) an instance and the full kit.

    The instance is ``cls.conformance_example()`` when the class defines that classmethod (for
    generators that need a checkpoint they do not ship), else ``cls()``.
    """
    problems: list[str] = []
    notes: list[str] = []
    problems += _signature_problems(cls, "render", ["state"])
    problems += _signature_problems(cls, "prior", [])
    if problems or not run:
        return problems, notes
    example = getattr(cls, "conformance_example", None)
    if callable(example):  # a plugin that needs data it does not ship says how to build a small instance
        try:
            instance = example()
        except Exception as exc:
            return [f"conformance_example() failed: {type(exc).__name__}: {exc}"], notes
        notes.append("built with its conformance_example()")
        problems += generator_problems(instance)
        if not isinstance(instance, Generator):
            problems.append("instances do not satisfy isinstance(x, navpose_core.Generator)")
        return problems, notes
    try:
        instance = cls()
    except NavposeError as exc:  # a deliberate "configure me" (e.g. no checkpoint given): not a broken plugin
        notes.append(f"imports and signatures conform; the full kit was not run: it needs arguments to be "
                     f"built ({type(exc).__name__}: {exc})")
        return problems, notes
    except Exception as exc:
        return [f"cannot be built with its default arguments: {type(exc).__name__}: {exc}"], notes
    problems += generator_problems(instance)
    if not isinstance(instance, Generator):
        problems.append("instances do not satisfy isinstance(x, navpose_core.Generator)")
    notes.append(f"category={instance.category} latent_dim={instance.latent_dim} image_size={instance.image_size}")
    return problems, notes


def check_policy_class(cls: type, run: bool = True) -> tuple[list[str], list[str]]:
    """Static checks of a policy class, then (``run``) a policy built on the TinyGenerator is exercised.

    A class that ``navpose fit``/``test`` would refuse fails here too: it must subclass
    :data:`navpose_core.protocols.POLICY_BASE`, implement ``act(observation, generator)`` and be
    constructible from a generator alone.
    """
    problems = _base_problems(cls) + _signature_problems(cls, "act", ["observation", "generator"])
    notes: list[str] = []
    if problems or not run:
        return problems, notes
    params = inspect.signature(cls).parameters
    if "refine_steps" not in params and not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        notes.append("its constructor has no refine_steps: the hybrid NAME+gd is not available for it")
    from navpose_core.testing.tiny_generator import TinyGenerator

    gen = TinyGenerator(image_size=32, latent_dim=4)
    try:
        params = inspect.signature(cls).parameters
        instance = cls(generator=gen) if "generator" in params else cls()
    except Exception as exc:
        return [f"cannot be built with default arguments on the test generator: {type(exc).__name__}: {exc}"], notes
    if hasattr(instance, "eval"):
        instance.eval()
    problems += [p for p in policy_problems(instance, gen) if p not in problems]
    if not isinstance(instance, NavPolicy):
        problems.append("instances do not satisfy isinstance(x, navpose_core.NavPolicy)")
    return problems, notes


def _device_of(module: Any) -> torch.device:
    if isinstance(module, torch.nn.Module):
        for t in list(module.parameters()) + list(module.buffers()):
            return t.device
    return torch.device("cpu")
