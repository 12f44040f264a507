"""The policy network reproduces the released vnav GaussianPolicy and maps actions to NavState."""

from __future__ import annotations

import math

import pytest
import torch

from navpose_core.errors import CheckpointError, ImageError, InvalidInputError
from navpose_core.networks import ActionMapping, PolicyNetwork, pack_official_state
from navpose_core.state import NavState
from navpose_core.testing.fixtures import fixtures_dir

POLICY_DIR = fixtures_dir() / "official" / "vnav_policy"
needs_fixtures = pytest.mark.skipif(not (POLICY_DIR / "policy.pt").is_file(), reason="official fixtures not found")
ATOL = 1e-5


@pytest.fixture(scope="module")
def expected() -> dict:
    return torch.load(POLICY_DIR / "expected.pt", weights_only=True)


@needs_fixtures
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_reproduces_official_outputs(expected: dict, mode: str) -> None:
    net = PolicyNetwork.from_official_checkpoint(POLICY_DIR / "policy.pt")
    assert (net.latent_dim, net.image_size, net.hidden_dim) == (16, 64, 256)
    net.train(mode == "train")
    state = expected["state"]
    with torch.no_grad():
        rot_state, trans_state = net.encode(state[:, 0], state[:, 1])
        out = net.heads(rot_state, trans_state)
        sample = net.sample_from(out, noise=expected[f"{mode}_sample_eps"])
    checks = {
        "rot_state": rot_state, "trans_state": trans_state, "mean": out.mean, "log_std": out.log_std,
        "action_deterministic": out.deterministic(), "sample_action": sample.action,
        "sample_log_prob": sample.log_prob,
        "mean_rot": out.mean[:, 0:2], "mean_inplane": out.mean[:, 2:3], "mean_sxy": out.mean[:, 3:6],
        "mean_z": out.mean[:, 6:], "log_std_z": out.log_std[:, 6:],
    }
    for key, value in checks.items():
        torch.testing.assert_close(value, expected[f"{mode}_{key}"], atol=ATOL, rtol=0, msg=f"{mode}_{key}")
    assert out.log_std[:, 6].eq(2.0).all() and out.log_std[:, 7].eq(-20.0).all()  # the clamps


@needs_fixtures
def test_train_mode_updates_batchnorm_like_official(expected: dict) -> None:
    net = PolicyNetwork.from_official_checkpoint(POLICY_DIR / "policy.pt").train()
    with torch.no_grad():
        net.forward_official(expected["state"])
    sd = net.state_dict()
    for key, value in expected["train_updated_bn_buffers"].items():
        torch.testing.assert_close(sd[key], value, atol=ATOL, rtol=0, msg=key)


@needs_fixtures
def test_official_helpers_and_eval_differs_from_train(expected: dict) -> None:
    net = PolicyNetwork.from_official_checkpoint(POLICY_DIR / "policy.pt").eval()
    state = expected["state"]
    mean, log_std = net.forward_official(state)
    torch.testing.assert_close(mean, expected["eval_mean"], atol=ATOL, rtol=0)
    action, log_prob, mean_action = net.sample_official(state, noise=expected["eval_sample_eps"])
    torch.testing.assert_close(action, expected["eval_sample_action"], atol=ATOL, rtol=0)
    assert log_prob.shape == (4, 1)
    assert (expected["eval_mean"] - expected["train_mean"]).abs().max() > 0.1
    torch.testing.assert_close(pack_official_state(state[:, 0], state[:, 1]), state)


@needs_fixtures
def test_wrong_latent_size_is_a_clear_error() -> None:
    sd = torch.load(POLICY_DIR / "policy.pt", weights_only=True)
    net = PolicyNetwork(latent_dim=8)
    with pytest.raises(CheckpointError, match="latent_dim"):
        net.load_official_state_dict(sd)
    bad = dict(sd)
    bad.pop("conv1.weight")
    with pytest.raises(CheckpointError, match="missing"):
        PolicyNetwork().load_official_state_dict(bad)


def test_missing_checkpoint(tmp_path) -> None:
    with pytest.raises(CheckpointError, match="does not exist"):
        PolicyNetwork.from_official_checkpoint(tmp_path / "nope.pt")


@pytest.mark.parametrize(("size", "latent"), [(32, 4), (128, 256), (64, 16)])
def test_sizes_and_round_trip_through_a_checkpoint(tmp_path, size: int, latent: int) -> None:
    torch.manual_seed(0)
    net = PolicyNetwork(latent_dim=latent, image_size=size).eval()
    x = torch.rand(2, 3, size, size) * 2 - 1
    out = net(x, x.flip(0))
    assert out.mean.shape == (2, 6 + latent) and out.log_std.shape == (2, 6 + latent)
    path = tmp_path / "p.pt"
    torch.save(net.state_dict(), path)
    again = PolicyNetwork.from_official_checkpoint(path).eval()
    assert (again.latent_dim, again.image_size) == (latent, size)
    torch.testing.assert_close(again(x, x.flip(0)).mean, out.mean)


def test_sample_is_reparameterised_and_bounded() -> None:
    torch.manual_seed(0)
    net = PolicyNetwork(latent_dim=4, image_size=32)
    x = torch.rand(3, 3, 32, 32, requires_grad=True)
    s = net.sample(x, torch.zeros(3, 3, 32, 32), generator=torch.Generator().manual_seed(1))
    assert s.action.abs().max() < 1 and s.log_prob.shape == (3, 1)
    (s.action.sum() + s.log_prob.sum()).backward()
    assert x.grad is not None and net.log_std_linear_2.weight.grad.abs().sum() > 0


def test_bad_images() -> None:
    net = PolicyNetwork(latent_dim=4, image_size=32)
    with pytest.raises(ImageError, match="built for 32x32"):
        net(torch.zeros(1, 3, 64, 64), torch.zeros(1, 3, 64, 64))
    with pytest.raises(ImageError, match=r"\(B, 3, H, W\)"):
        net(torch.zeros(1, 32, 32), torch.zeros(1, 32, 32))
    with pytest.raises(ImageError, match="batch"):
        net(torch.zeros(2, 3, 32, 32), torch.zeros(1, 3, 32, 32))
    with pytest.raises(ImageError, match="official"):
        net.forward_official(torch.zeros(1, 3, 3, 32, 32))
    with pytest.raises(InvalidInputError):
        PolicyNetwork(image_size=8)
    with pytest.raises(InvalidInputError):
        PolicyNetwork(latent_dim=0)


def test_action_mapping_order_units_and_inverse() -> None:
    mapping = ActionMapping(latent_scale=0.5)
    raw = torch.tensor([[0.1, -0.2, 0.3, 0.04, 0.05, -0.06, 0.5, -0.7]])
    act = mapping.to_action(raw)
    torch.testing.assert_close(act.rotation, torch.tensor([[-0.2, 0.1, 0.3]]) * math.pi)  # azi, elev, in-plane
    torch.testing.assert_close(act.translation, torch.tensor([[0.05, -0.06, 0.04]]))  # tx, ty, s
    torch.testing.assert_close(act.latent, torch.tensor([[0.25, -0.35]]))
    torch.testing.assert_close(mapping.from_action(act), raw)
    big = NavState(torch.tensor([[4.0, 0.0, 0.0]]), torch.zeros(1, 3), torch.zeros(1, 2))
    assert mapping.from_action(big)[0, 1] == 1.0 and mapping.from_action(big, clamp=False)[0, 1] > 1.0
    with pytest.raises(InvalidInputError):
        ActionMapping(angle_scale=0.0)
    with pytest.raises(InvalidInputError):
        mapping.to_action(torch.zeros(2, 5))
    clipped = mapping.clip(NavState(torch.tensor([[4.0, -0.1, -5.0]]), torch.tensor([[0.3, -2.0, 1.5]]),
                                    torch.tensor([[0.2, -9.0]])))
    torch.testing.assert_close(clipped.rotation, torch.tensor([[math.pi, -0.1, -math.pi]]))
    torch.testing.assert_close(clipped.translation, torch.tensor([[0.3, -1.0, 1.0]]))
    torch.testing.assert_close(clipped.latent, torch.tensor([[0.2, -0.5]]))
    net = PolicyNetwork(latent_dim=2, image_size=32, action_mapping=mapping)
    torch.testing.assert_close(net.from_action(net.to_action(raw)), raw)
    with pytest.raises(InvalidInputError):
        net.to_action(torch.zeros(1, 9))
