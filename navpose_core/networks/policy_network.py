"""The paper's navigation policy network (vnav ``sac_2/model.py`` ``GaussianPolicy``), official layout.

Two Siamese convolutional encoders look at the target and the current rendering (shared weights and
shared BatchNorm within an encoder): the *rotation* encoder (``conv1..3``/``bn1..3``/``head``) and the
*translation + latent* encoder (``conv1_1..3_1``/``bn*_1``/``head_1``). Four heads read the two
64-d states: elevation + azimuth, in-plane, (s, tx, ty) and z, each with a mean and a log-std
(clamped to [-20, 2]). The parameter names are exactly the official ones, so the released
``policy.pt`` loads with ``load_state_dict`` (see :meth:`PolicyNetwork.from_official_checkpoint`).

Convention: inputs are (B, 3, H, W) images in [-1, 1] (not normalised further), H = W =
``image_size``; the official packed input is (B, 2, 3, H, W) with index 0 = target, 1 = current
rendering. Outputs are (B, 6 + D) in the official action order (d_elev, d_azi, d_inplane, d_s,
d_tx, d_ty, d_z...), normalised units; :class:`~navpose_core.networks.action_mapping.ActionMapping`
turns them into a :class:`~navpose_core.state.NavState` increment.

BatchNorm: the official code never called ``.eval()`` (a known bug), so at test time its BatchNorm
used the statistics of the current batch (and of a batch of one on real images). navpose runs its
own inference in eval mode (stored running statistics); train mode is kept for training and for
reproducing the original outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navpose_core.errors import CheckpointError, ImageError, InvalidInputError
from navpose_core.networks.action_mapping import ActionMapping
from navpose_core.state import NavState

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
TANH_EPS = 1e-6
"""The official log-prob correction ``log(1 - tanh(x)^2 + 1e-6)``."""

OFFICIAL_IMAGE_SIZE = 64
OFFICIAL_LATENT_DIM = 16


def encoder_output_side(image_size: int) -> int:
    """Spatial side after the three 3x3 stride-2 unpadded convolutions (64 -> 31 -> 15 -> 7)."""
    side = image_size
    for _ in range(3):
        side = (side - 3) // 2 + 1
    return side


@dataclass(frozen=True)
class PolicyOutput:
    """Gaussian parameters of the (pre-tanh) action.

    Convention: (B, 6 + D), official action order (see :mod:`navpose_core.networks.action_mapping`);
    ``log_std`` is clamped to [-20, 2].
    """

    mean: Tensor
    log_std: Tensor

    @property
    def std(self) -> Tensor:
        return self.log_std.exp()

    def deterministic(self) -> Tensor:
        """``tanh(mean)``: the evaluation action in (-1, 1)."""
        return torch.tanh(self.mean)


@dataclass(frozen=True)
class PolicySample:
    """A reparameterised draw of the squashed Gaussian policy.

    Convention: ``action = tanh(mean + eps * std)`` in (-1, 1), (B, 6 + D); ``log_prob`` (B, 1) is the
    official ``sum_i [log N(x_i; mean_i, std_i) - log(1 - tanh(x_i)^2 + 1e-6)]``; ``mean_action`` is
    ``tanh(mean)``.
    """

    action: Tensor
    log_prob: Tensor
    mean_action: Tensor
    pre_tanh: Tensor


class PolicyNetwork(nn.Module):
    """Siamese Gaussian policy of Guo et al. (2022), parameter names as the released checkpoint.

    Args:
        latent_dim: D, size of the generator's z (16 for Chen's voxel generator, 256 for GRAF).
        image_size: side of the square input images (>= 15); 64 is the official size.
        hidden_dim: width of the heads' two hidden layers (official 256).
        feature_dim: output size of each encoder's ``head`` linear per image (official 32).
        action_mapping: how raw actions become NavState increments (default: one raw unit = one
            official state unit, see :class:`ActionMapping`).

    Convention: see the module docstring; navpose's inference uses ``.eval()`` BatchNorm.
    """

    def __init__(self, latent_dim: int = OFFICIAL_LATENT_DIM, image_size: int = OFFICIAL_IMAGE_SIZE,
                 hidden_dim: int = 256, feature_dim: int = 32, action_mapping: ActionMapping | None = None) -> None:
        super().__init__()
        if int(latent_dim) < 1:
            raise InvalidInputError(f"PolicyNetwork.latent_dim must be >= 1, got {latent_dim}")
        if int(image_size) < 15:
            raise InvalidInputError(
                f"PolicyNetwork.image_size must be >= 15 (three stride-2 3x3 convolutions), got {image_size}; "
                "use 32, 64 (official) or 128"
            )
        if int(hidden_dim) < 1 or int(feature_dim) < 1:
            raise InvalidInputError(
                f"PolicyNetwork.hidden_dim and feature_dim must be >= 1, got {hidden_dim}, {feature_dim}"
            )
        self.latent_dim = int(latent_dim)
        self.image_size = int(image_size)
        self.hidden_dim = int(hidden_dim)
        self.feature_dim = int(feature_dim)
        self.action_dim = 6 + self.latent_dim
        self.action_mapping = action_mapping or ActionMapping()
        side = encoder_output_side(self.image_size)
        self.flatten_dim = 32 * side * side
        state_dim = 2 * self.feature_dim
        h = self.hidden_dim

        # rotation encoder
        self.conv1 = nn.Conv2d(3, 16, kernel_size=3, stride=2)
        self.bn1 = nn.BatchNorm2d(16)
        self.conv2 = nn.Conv2d(16, 32, kernel_size=3, stride=2)
        self.bn2 = nn.BatchNorm2d(32)
        self.conv3 = nn.Conv2d(32, 32, kernel_size=3, stride=2)
        self.bn3 = nn.BatchNorm2d(32)
        self.head = nn.Linear(self.flatten_dim, self.feature_dim)
        # translation + latent encoder
        self.conv1_1 = nn.Conv2d(3, 16, kernel_size=3, stride=2)
        self.bn1_1 = nn.BatchNorm2d(16)
        self.conv2_1 = nn.Conv2d(16, 32, kernel_size=3, stride=2)
        self.bn2_1 = nn.BatchNorm2d(32)
        self.conv3_1 = nn.Conv2d(32, 32, kernel_size=3, stride=2)
        self.bn3_1 = nn.BatchNorm2d(32)
        self.head_1 = nn.Linear(self.flatten_dim, self.feature_dim)
        # head 1: elevation + azimuth (rotation state)
        self.linear1 = nn.Linear(state_dim, h)
        self.linear2 = nn.Linear(h, h)
        self.mean_linear = nn.Linear(h, 2)
        self.log_std_linear = nn.Linear(h, 2)
        # head 2: in-plane (rotation state)
        self.linear3 = nn.Linear(state_dim, h)
        self.linear4 = nn.Linear(h, h)
        self.mean_linear_1 = nn.Linear(h, 1)
        self.log_std_linear_1 = nn.Linear(h, 1)
        # head 3: s, tx, ty (translation state)
        self.linear5 = nn.Linear(state_dim, h)
        self.linear6 = nn.Linear(h, h)
        self.mean_linear_ = nn.Linear(h, 3)
        self.log_std_linear_ = nn.Linear(h, 3)
        # head 4: z (translation state)
        self.linear7 = nn.Linear(state_dim, h)
        self.linear8 = nn.Linear(h, h)
        self.mean_linear_2 = nn.Linear(h, self.latent_dim)
        self.log_std_linear_2 = nn.Linear(h, self.latent_dim)
        self.reset_linear_parameters()

    def reset_linear_parameters(self) -> None:
        """The official init: Xavier-uniform Linear weights, zero Linear biases (convs keep torch's default)."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight, gain=1.0)
                nn.init.zeros_(module.bias)

    # ----------------------------------------------------------------------------------------------
    def _check_image(self, image: Tensor, name: str) -> None:
        if not isinstance(image, Tensor) or image.ndim != 4 or image.shape[1] != 3:
            shape = tuple(image.shape) if isinstance(image, Tensor) else type(image).__name__
            raise ImageError(f"PolicyNetwork: {name} must be a (B, 3, H, W) image tensor, got {shape}")
        if image.shape[2] != self.image_size or image.shape[3] != self.image_size:
            raise ImageError(
                f"PolicyNetwork: {name} is {image.shape[2]}x{image.shape[3]} but the network was built for "
                f"{self.image_size}x{self.image_size}; resize the image or build the network with "
                f"image_size={image.shape[2]}"
            )

    def _encode_rotation(self, x: Tensor) -> Tensor:
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        return self.head(x.flatten(1))

    def _encode_translation(self, x: Tensor) -> Tensor:
        x = F.relu(self.bn1_1(self.conv1_1(x)))
        x = F.relu(self.bn2_1(self.conv2_1(x)))
        x = F.relu(self.bn3_1(self.conv3_1(x)))
        return self.head_1(x.flatten(1))

    def encode_target(self, target: Tensor) -> tuple[Tensor, Tensor]:
        """The target's 32-d features of the rotation and the translation encoder.

        They depend on the target alone (each encoder sees the target batch by itself), so a policy that
        navigates T steps towards the same target can compute them once and pass them to :meth:`encode`.
        """
        self._check_image(target, "target")
        return self._encode_rotation(target), self._encode_translation(target)

    def encode(self, target: Tensor, rendering: Tensor,
               target_features: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor]:
        """The two 64-d states ``[enc(target), enc(rendering)]`` of the rotation and translation encoders.

        Each encoder sees the target batch, then the rendering batch, separately (in train mode each
        BatchNorm normalises with the statistics of that batch, as the official code does).
        ``target_features``: :meth:`encode_target` of this ``target``, computed before (saves half the encoders).
        """
        self._check_image(target, "target")
        self._check_image(rendering, "rendering")
        if target.shape[0] != rendering.shape[0]:
            raise ImageError(
                f"PolicyNetwork: target batch {target.shape[0]} and rendering batch {rendering.shape[0]} differ"
            )
        rot_target, trans_target = self.encode_target(target) if target_features is None else target_features
        rot_state = torch.cat([rot_target, self._encode_rotation(rendering)], dim=1)
        trans_state = torch.cat([trans_target, self._encode_translation(rendering)], dim=1)
        return rot_state, trans_state

    def heads(self, rot_state: Tensor, trans_state: Tensor) -> PolicyOutput:
        """The four Gaussian heads on the encoder states."""
        x = F.relu(self.linear2(F.relu(self.linear1(rot_state))))
        mean_rot, log_std_rot = self.mean_linear(x), self.log_std_linear(x)
        x = F.relu(self.linear4(F.relu(self.linear3(rot_state))))
        mean_ip, log_std_ip = self.mean_linear_1(x), self.log_std_linear_1(x)
        x = F.relu(self.linear6(F.relu(self.linear5(trans_state))))
        mean_sxy, log_std_sxy = self.mean_linear_(x), self.log_std_linear_(x)
        x = F.relu(self.linear8(F.relu(self.linear7(trans_state))))
        mean_z, log_std_z = self.mean_linear_2(x), self.log_std_linear_2(x)
        mean = torch.cat([mean_rot, mean_ip, mean_sxy, mean_z], dim=1)
        log_std = torch.cat([log_std_rot, log_std_ip, log_std_sxy, log_std_z], dim=1)
        return PolicyOutput(mean=mean, log_std=log_std.clamp(LOG_STD_MIN, LOG_STD_MAX))

    def forward(self, target: Tensor, rendering: Tensor,
                target_features: tuple[Tensor, Tensor] | None = None) -> PolicyOutput:
        """Gaussian parameters (official action order) for a (target, current rendering) pair."""
        return self.heads(*self.encode(target, rendering, target_features))

    # ----------------------------------------------------------------------------------------------
    def sample(self, target: Tensor, rendering: Tensor, noise: Tensor | None = None,
               generator: torch.Generator | None = None) -> PolicySample:
        """Reparameterised squashed-Gaussian draw (SAC's actor), as the official ``sample``.

        ``noise`` (B, 6 + D) replaces the N(0, 1) draw (for reproducibility); otherwise it is drawn
        with ``generator`` (or the global RNG).
        """
        out = self(target, rendering)
        return self.sample_from(out, noise=noise, generator=generator)

    @staticmethod
    def sample_from(out: PolicyOutput, noise: Tensor | None = None,
                    generator: torch.Generator | None = None) -> PolicySample:
        if noise is None:
            noise = torch.randn(out.mean.shape, generator=generator, dtype=out.mean.dtype,
                                device=out.mean.device)
        elif noise.shape != out.mean.shape:
            raise InvalidInputError(
                f"PolicyNetwork.sample: noise must have the action shape {tuple(out.mean.shape)}, got {tuple(noise.shape)}"
            )
        std = out.std
        x_t = out.mean + noise * std
        y_t = torch.tanh(x_t)
        normal_log_prob = torch.distributions.Normal(out.mean, std).log_prob(x_t)
        log_prob = normal_log_prob - torch.log(1.0 - y_t.pow(2) + TANH_EPS)
        return PolicySample(action=y_t, log_prob=log_prob.sum(1, keepdim=True), mean_action=torch.tanh(out.mean),
                            pre_tanh=x_t)

    def raw_action(self, target: Tensor, rendering: Tensor, deterministic: bool = True,
                   target_features: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """(B, 6 + D) squashed action in (-1, 1): ``tanh(mean)`` or a stochastic draw."""
        out = self(target, rendering, target_features)
        return out.deterministic() if deterministic else self.sample_from(out).action

    def act(self, target: Tensor, rendering: Tensor, deterministic: bool = True,
            target_features: tuple[Tensor, Tensor] | None = None) -> NavState:
        """The NavState increment the network proposes (see :class:`ActionMapping`)."""
        return self.to_action(self.raw_action(target, rendering, deterministic, target_features))

    def to_action(self, raw: Tensor) -> NavState:
        """(B, 6 + D) raw action -> NavState increment (delegates to ``self.action_mapping``)."""
        if raw.ndim != 2 or raw.shape[1] != self.action_dim:
            raise InvalidInputError(
                f"PolicyNetwork.to_action: expected (B, {self.action_dim}) raw actions, got {tuple(raw.shape)}"
            )
        return self.action_mapping.to_action(raw)

    def from_action(self, action: NavState, clamp: bool = True) -> Tensor:
        """NavState increment (e.g. the expert's) -> (B, 6 + D) raw label (clamped to [-1, 1] by default)."""
        if action.latent_dim != self.latent_dim:
            raise InvalidInputError(
                f"PolicyNetwork.from_action: the action's z has {action.latent_dim} components, the network "
                f"{self.latent_dim}"
            )
        return self.action_mapping.from_action(action, clamp=clamp)

    # ----------------------------------------------------------------------------------------------
    # official-layout helpers
    def forward_official(self, state: Tensor) -> tuple[Tensor, Tensor]:
        """Official ``forward(state)``: (B, 2, 3, H, W) [target, current] -> (mean, log_std) (B, 6 + D)."""
        target, rendering = split_official_state(state)
        out = self(target, rendering)
        return out.mean, out.log_std

    def sample_official(self, state: Tensor, noise: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Official ``sample(state)``: (action, log_prob (B, 1), tanh(mean))."""
        target, rendering = split_official_state(state)
        s = self.sample(target, rendering, noise=noise)
        return s.action, s.log_prob, s.mean_action

    @staticmethod
    def infer_config(state_dict: dict[str, Tensor]) -> dict[str, int]:
        """latent_dim, hidden_dim, feature_dim and image_size implied by a state dict's shapes."""
        try:
            latent_dim = int(state_dict["mean_linear_2.weight"].shape[0])
            hidden_dim = int(state_dict["linear1.weight"].shape[0])
            feature_dim = int(state_dict["head.weight"].shape[0])
            flat = int(state_dict["head.weight"].shape[1])
        except KeyError as exc:
            raise CheckpointError(
                f"not a navigation policy state dict: key {exc.args[0]!r} is missing (expected the official "
                "GaussianPolicy keys conv1.weight ... mean_linear_2.weight)"
            ) from None
        side = math.isqrt(flat // 32)
        if flat % 32 or side * side * 32 != flat:
            raise CheckpointError(
                f"policy state dict: head.weight has {flat} inputs, which is not 32 * k * k for any image size"
            )
        # prefer the canonical sizes; otherwise the smallest size with that encoder output (8 k + 7)
        image_size = next((n for n in (64, 32, 128, 256) if encoder_output_side(n) == side), 8 * side + 7)
        return {"latent_dim": latent_dim, "hidden_dim": hidden_dim, "feature_dim": feature_dim,
                "image_size": image_size}

    def load_official_state_dict(self, state_dict: dict[str, Tensor]) -> None:
        """Load an official (or navpose) policy state dict, strictly, with a clear error on mismatch."""
        own = self.state_dict()
        missing = sorted(set(own) - set(state_dict))
        unexpected = sorted(set(state_dict) - set(own))
        if missing or unexpected:
            raise CheckpointError(
                f"policy state dict does not match the official layout: missing {missing[:5]}"
                f"{' ...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}"
                f"{' ...' if len(unexpected) > 5 else ''}"
            )
        wrong = [(k, tuple(state_dict[k].shape), tuple(v.shape)) for k, v in own.items()
                 if tuple(state_dict[k].shape) != tuple(v.shape)]
        if wrong:
            found = self.infer_config(state_dict)
            raise CheckpointError(
                f"policy state dict shapes differ from this network (latent_dim={self.latent_dim}, "
                f"image_size={self.image_size}, hidden_dim={self.hidden_dim}): e.g. {wrong[0][0]} is {wrong[0][1]}, "
                f"expected {wrong[0][2]}; the checkpoint looks like {found}: build the network with those values"
            )
        self.load_state_dict(state_dict, strict=True)

    @classmethod
    def from_official_checkpoint(cls, path: str | Path, action_mapping: ActionMapping | None = None,
                                 map_location: str | torch.device = "cpu") -> "PolicyNetwork":
        """Build a network from a released ``policy.pt`` (``torch.save(policy.state_dict())``).

        The sizes are inferred from the tensors' shapes; the file is read with ``weights_only=True``.
        """
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"policy checkpoint {str(path)!r} does not exist; give the path of a policy.pt")
        try:
            state_dict = torch.load(path, map_location=map_location, weights_only=True)
        except Exception as exc:  # noqa: BLE001 - report any unreadable file the same way
            raise CheckpointError(f"cannot read policy checkpoint {str(path)!r}: {exc}") from exc
        if not isinstance(state_dict, dict):
            raise CheckpointError(f"policy checkpoint {str(path)!r} holds a {type(state_dict).__name__}, not a state dict")
        net = cls(action_mapping=action_mapping, **cls.infer_config(state_dict))
        net.load_official_state_dict(state_dict)
        return net


def split_official_state(state: Tensor) -> tuple[Tensor, Tensor]:
    """(B, 2, 3, H, W) official packed input -> (target, rendering), each (B, 3, H, W)."""
    if not isinstance(state, Tensor) or state.ndim != 5 or state.shape[1] != 2 or state.shape[2] != 3:
        shape = tuple(state.shape) if isinstance(state, Tensor) else type(state).__name__
        raise ImageError(
            f"the official policy input must be (B, 2, 3, H, W) with index 0 = target, 1 = current rendering; got {shape}"
        )
    return state[:, 0], state[:, 1]


def pack_official_state(target: Tensor, rendering: Tensor) -> Tensor:
    """(target, rendering) (B, 3, H, W) each -> the official (B, 2, 3, H, W) input."""
    return torch.stack([target, rendering], dim=1)
