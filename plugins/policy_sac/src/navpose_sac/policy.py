"""Soft actor-critic navigation policy (the paper's SAC), on torchrl's ``SACLoss`` inside Lightning.

* Actor: the core's :class:`~navpose_core.networks.PolicyNetwork` (squashed Gaussian, the paper's
  network), wrapped as a torchrl ``ProbabilisticActor`` with a ``TanhNormal``.
* Critic: twin soft Q-functions :class:`~navpose_sac.critic.QNetwork` with target copies updated by
  Polyak averaging (torchrl ``SoftUpdate``, tau), automatic entropy tuning (target entropy -(6 + D)
  by default, as the official code's -22).
* Environment: the core's batched :class:`~navpose_core.env.NavSimulator` (``num_envs`` episodes of
  ``horizon`` steps from the prior's mean pose towards goals sampled from the prior), reward eq. (3)
  (:func:`navpose_core.expert.reward`, λ = 10, 5, 1), discount ``gamma``.
* Training efficiency (both switchable): hindsight relabelling of failed trials
  (:func:`navpose_sac.transitions.hindsight_relabel`) and "manually sampled successful trials":
  a fraction ``demo_fraction`` of the parallel episodes is driven by the expert (the residual to
  the goal, plus ``demo_noise``) and stored like any other episode.

One Lightning training step = one environment step of all ``num_envs`` episodes, then
``updates_per_step`` SAC updates (manual optimisation: actor, critic and temperature optimisers)
once the buffer holds ``learning_starts`` transitions. Episodes reach the buffer when they end
(relabelling needs the final state).

Checkpoints hold the networks, the target networks, log-alpha, the optimisers, the counters and
(with ``save_replay``, default) the replay buffer, so ``--ckpt_path`` resumes training with the same
data. The episodes in progress at save time are not saved: a resumed run starts new episodes.

Under DDP (``--trainer.strategy ddp``, ``ddp_spawn``; any process count, CPU gloo or GPU NCCL):

* every rank runs its own ``num_envs`` episodes with its own replay buffer; rank 0 keeps the
  single-process random stream of ``seed``, rank r > 0 draws goals and exploration noise from
  :func:`rank_seed` (``seed``, r);
* gradients are averaged by Lightning's DDP at every ``manual_backward`` (the effective minibatch is
  world size x ``batch_size``); all ranks decide together whether to update (the smallest buffer
  counts) and a non-finite loss on any rank stops all of them; after each step the ranks average
  the actor's BatchNorm running statistics, so parameters *and* buffers are the same on every rank;
* every rank runs an epoch's ``steps_per_epoch`` steps of its own ``num_envs`` episodes (navpose's
  CLI sets ``use_distributed_sampler`` false; with Lightning's distributed sampler on, the ranks
  share the steps, ceil(steps / world) each);
* training logs are reduced across ranks (mean; ``train/env_steps`` is the sum); validation uses
  the base class's torchmetrics (every rank scores its share of the targets, reduced);
* Lightning writes checkpoints on rank 0 only; they hold every rank's counters, random state and
  replay (gathered to rank 0), and a run resumed on the same process count gives each rank its own
  (:func:`rank_state`).

Convention: raw actions in the network's official order, mapped to NavState increments by
:class:`~navpose_core.networks.ActionMapping` (angles x pi, translation x 1, z x
``latent_action_scale``); inference is deterministic (``tanh(mean)``) with eval-mode BatchNorm.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset
from torchrl.data import Bounded
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from navpose_core.policies.imitation import ANGLE_ACTION_SCALE  # +-90 deg per step (see there)
from navpose_core.descent import GDConfig
from navpose_core.env import NavSimulator
import numpy as np
import torch.distributed as dist

from navpose_core.errors import CheckpointError, ConfigError, InvalidInputError
from navpose_core.expert import LossWeights, expert_action
from navpose_core.networks import ActionMapping, PolicyNetwork
from navpose_core.policies.base import NavPolicyModule
from navpose_core.policies.target_features import TargetFeatureCache
from navpose_core.protocols import Generator, Observation
from navpose_core.state import NavState
from navpose_sac.critic import QNetwork, StateQNetwork
from navpose_sac.replay import NavReplayBuffer
from navpose_sac.transitions import EpisodeBatch, hindsight_relabel, to_transitions


def rank_seed(seed: int, rank: int) -> int:
    """The seed of rank ``rank``'s goals and exploration noise: ``seed`` itself on rank 0 (a one-process run's
    stream), a SeedSequence child of (seed, rank) on the others."""
    if rank == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(rank)]).generate_state(1, dtype=np.uint64)[0] >> 1)


def rank_state(info: dict[str, Any], rank: int, world: int) -> tuple[dict[str, Any], bool]:
    """The training state rank ``rank`` of ``world`` resumes from a checkpoint's ``navpose_sac`` section, and
    whether its random stream must be re-derived (it would repeat another rank's).

    Convention: a one-process checkpoint is the flat state; a DDP checkpoint holds ``per_rank`` (rank order).
    The same process count gives each rank its own state; another count gives rank r the state of saved rank
    r mod N, re-seeded where r >= N.
    """
    per_rank = info.get("per_rank")
    if per_rank is None:
        return info, rank > 0
    if not isinstance(per_rank, list) or not per_rank:
        raise CheckpointError("the checkpoint's navpose_sac.per_rank is malformed (expected a list of rank states); "
                              "use another checkpoint")
    n = len(per_rank)
    return per_rank[rank % n], (world != n and rank >= n)


class _ActorParams(nn.Module):
    """(target, rendering) -> (loc, scale) of the pre-tanh Gaussian, for torchrl."""

    def __init__(self, network: PolicyNetwork) -> None:
        super().__init__()
        self.network = network

    def forward(self, target: Tensor, rendering: Tensor) -> tuple[Tensor, Tensor]:
        out = self.network(target, rendering)
        return out.mean, out.log_std.exp()


class _SACLoss(SACLoss):
    """torchrl's ``SACLoss``, picklable (for ``--trainer.strategy ddp_spawn``, which pickles the module to its
    processes): the vmapped Q-function closures are left out of the pickle and rebuilt on loading."""

    _VMAPPED = ("_vmap_qnetworkN0", "_vmap_qnetwork00")

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        for key in self._VMAPPED:
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_vmap()


class _Steps(Dataset):
    """``length`` placeholder items: a training step draws its own data from the simulator (the Lightning DQN
    example's shape: the replay buffer is filled and sampled inside ``training_step``)."""

    def __init__(self, length: int) -> None:
        self.length = length

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> Tensor:
        return torch.tensor(index)

    def dataloader(self, epoch: int) -> DataLoader:
        """The same ``length`` steps every epoch (navpose_core.data.simulator.TrainingData)."""
        return DataLoader(self, batch_size=None, shuffle=False)


def _policy_state_dict(path: str | Path) -> dict[str, Tensor]:
    """A policy-network state dict from an official ``policy.pt`` or a navpose Lightning checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"actor checkpoint {str(path)!r} does not exist; give an official policy.pt or a "
                              "navpose bc/dagger/sac checkpoint")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
        raise CheckpointError(f"cannot read actor checkpoint {str(path)!r}: {exc}") from exc
    if isinstance(data, dict) and "state_dict" in data and isinstance(data["state_dict"], dict):
        sd = data["state_dict"]
        prefixes = sorted({k[: -len("conv1.weight")] for k in sd if k.endswith("conv1.weight")
                           and k[: -len("conv1.weight")] + "mean_linear_2.weight" in sd}, key=len)
        if not prefixes:
            raise CheckpointError(f"checkpoint {str(path)!r} holds no policy network (no '*conv1.weight' and "
                                  "'*mean_linear_2.weight' keys)")
        p = prefixes[0]
        return {k[len(p):]: v for k, v in sd.items() if k.startswith(p)}
    if not isinstance(data, dict):
        raise CheckpointError(f"actor checkpoint {str(path)!r} holds a {type(data).__name__}, not a state dict")
    return data


class SACPolicy(TargetFeatureCache, NavPolicyModule):
    """Soft actor-critic navigation policy (entry point ``sac``).

    Args:
        generator: the simulator.
        steps: navigation steps T at inference.
        refine_steps: GD steps after the policy (the hybrid ``sac+gd``).
        refine_loss: image loss of the refinement.
        refine: every GD option of the refinement (``navpose_core.descent.GDConfig``; see ``NavPolicyModule``).
        horizon: training episode length (official ``max_step`` 5); > 0.
        num_envs: parallel training episodes; > 0.
        buffer_size: replay capacity in transitions; > 0.
        batch_size: SAC minibatch; > 0.
        gamma: discount in (0, 1] (official 0.8).
        tau: Polyak rate of the target critics in (0, 1] (official 0.005).
        actor_lr, critic_lr, alpha_lr: Adam learning rates (the defaults are the ones measured in
            ``benchmarks/sac_compare.py``; the official code used 3e-5 for all three).
        alpha_init: initial entropy temperature (official: 1, i.e. log-alpha 0).
        target_entropy: entropy target; None = -(6 + D).
        updates_per_step: SAC updates per parallel environment step (of all ``num_envs`` episodes); 4 by
            default: on the shipped voxel mug, 12000 steps gave AP30 66 % with 4 vs 17 % with 1 (gamma 0.8)
            (``benchmarks/results/sac_learning_curve_mug.md``).
        learning_starts: transitions in the buffer before updates begin.
        actor_delay: SAC updates that train only the critics and the temperature before the actor
            starts (so the actor does not climb an untrained critic).
        critic_loss: ``"l2"`` or ``"smooth_l1"`` TD-error loss of the critics.
        hindsight: relabel failed trials (final rotation error > ``success_threshold_deg``).
        success_threshold_deg: what counts as a successful trial, degrees.
        demo_fraction: fraction of the parallel episodes driven by the expert, in [0, 1).
        demo_noise: std of the Gaussian noise on the expert's raw action.
        latent_action_scale: z increment per raw action unit.
        hidden_dim: width of the actor heads and critic branches.
        critic: ``"state"`` (default): privileged critic over (state, goal, action), an MLP
            (asymmetric actor-critic; the goal is known in the simulator); ``"image"``: the official
            QNetwork layout over (target, rendering, action).
        steps_per_epoch: environment steps per Lightning epoch.
        actor_checkpoint: start the actor from this policy (official ``policy.pt`` or a navpose
            checkpoint); its latent size and image size must match the generator's.
        save_replay: keep the replay buffer in checkpoints (resume with the same data).
        seed: seed of goal sampling and exploration noise (rank r > 0 of a DDP run: :func:`rank_seed`).
        allow_untrained: run without trained weights (see :class:`NavPolicyModule`).
    """

    policy_name = "sac"
    #: the shipped SAC policies (``sac_<name>.ckpt``, package data of this plugin: ``--policy.checkpoint mug``)
    shipped_checkpoints = Path(__file__).resolve().parent / "checkpoints"

    def __init__(self, generator: Generator, steps: int = 5, refine_steps: int = 0, refine_loss: str = "ssim_l1",
                 use_encoder: bool = False, full_azimuth: bool = False, report_dir: str | None = None,
                 grid_samples: int = 4, horizon: int = 5, num_envs: int = 16, buffer_size: int = 20000,
                 batch_size: int = 64, gamma: float = 0.8, tau: float = 0.005, actor_lr: float = 3e-4,
                 critic_lr: float = 1e-3, alpha_lr: float = 3e-3, alpha_init: float = 0.1,
                 target_entropy: float | None = None, updates_per_step: int = 4, learning_starts: int = 256,
                 actor_delay: int = 100, critic_loss: str = "l2",
                 hindsight: bool = True, success_threshold_deg: float = 10.0, demo_fraction: float = 0.125,
                 demo_noise: float = 0.05, latent_action_scale: float = 3.0, hidden_dim: int = 256,
                 critic: str = "state", steps_per_epoch: int = 200, actor_checkpoint: str | None = None,
                 save_replay: bool = True, seed: int = 0, allow_untrained: bool = False,
                 refine: GDConfig | None = None) -> None:
        super().__init__(generator, steps=steps, refine_steps=refine_steps, refine_loss=refine_loss,
                         use_encoder=use_encoder, full_azimuth=full_azimuth, report_dir=report_dir,
                         grid_samples=grid_samples, allow_untrained=allow_untrained, refine=refine)
        for name, value in (("horizon", horizon), ("num_envs", num_envs), ("buffer_size", buffer_size),
                            ("batch_size", batch_size), ("updates_per_step", updates_per_step),
                            ("steps_per_epoch", steps_per_epoch)):
            if int(value) <= 0:
                raise ConfigError(f"SACPolicy.{name} must be > 0, got {value}; e.g. --policy.{name} "
                                  f"{ {'horizon': 5, 'num_envs': 16, 'buffer_size': 20000}.get(name, 64)}")
        if not (0.0 < gamma <= 1.0):
            raise ConfigError(f"SACPolicy.gamma must be in (0, 1], got {gamma}")
        if not (0.0 < tau <= 1.0):
            raise ConfigError(f"SACPolicy.tau must be in (0, 1], got {tau}")
        if not (0.0 <= demo_fraction < 1.0):
            raise ConfigError(f"SACPolicy.demo_fraction must be in [0, 1), got {demo_fraction}")
        if actor_delay < 0:
            raise ConfigError(f"SACPolicy.actor_delay must be >= 0, got {actor_delay}")
        if critic_loss not in ("l2", "smooth_l1"):
            raise ConfigError(f"SACPolicy.critic_loss must be 'l2' or 'smooth_l1', got {critic_loss!r}")
        if learning_starts < 0 or demo_noise < 0 or success_threshold_deg <= 0:
            raise ConfigError("SACPolicy.learning_starts and demo_noise must be >= 0, success_threshold_deg > 0; got "
                              f"{learning_starts}, {demo_noise}, {success_threshold_deg}")
        for name, value in (("actor_lr", actor_lr), ("critic_lr", critic_lr), ("alpha_lr", alpha_lr),
                            ("alpha_init", alpha_init)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"SACPolicy.{name} must be a finite number > 0, got {value}")
        self.save_hyperparameters(ignore=["generator"])
        self.automatic_optimization = False
        self.horizon = int(horizon)
        self.num_envs = int(num_envs)
        self.batch_size = int(batch_size)
        self.updates_per_step = int(updates_per_step)
        self.learning_starts = int(learning_starts)
        self.actor_delay = int(actor_delay)
        self.hindsight = bool(hindsight)
        self.success_threshold_deg = float(success_threshold_deg)
        self.demo_fraction = float(demo_fraction)
        self.demo_noise = float(demo_noise)
        self.steps_per_epoch = int(steps_per_epoch)
        self.save_replay = bool(save_replay)
        self.lrs = (float(actor_lr), float(critic_lr), float(alpha_lr))
        self.weights = LossWeights()

        latent, size = generator.latent_dim, generator.image_size
        self.action_dim = 6 + latent
        self.network = PolicyNetwork(latent_dim=latent, image_size=size, hidden_dim=hidden_dim,
                                     action_mapping=ActionMapping(angle_scale=ANGLE_ACTION_SCALE,
                                                                  latent_scale=latent_action_scale))
        if actor_checkpoint is not None:
            self.load_actor(actor_checkpoint)
        spec = Bounded(-torch.ones(self.action_dim), torch.ones(self.action_dim), (self.action_dim,))
        actor = ProbabilisticActor(
            TensorDictModule(_ActorParams(self.network), in_keys=["target", "rendering"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal, return_log_prob=True)
        if critic == "state":
            q_net: nn.Module = StateQNetwork(self.action_dim, hidden_dim=hidden_dim)
            q_keys = ["state", "goal", "action"]
        elif critic == "image":
            q_net = QNetwork(self.action_dim, size, hidden_dim=hidden_dim)
            q_keys = ["target", "rendering", "action"]
        else:
            raise ConfigError(f"SACPolicy.critic must be 'state' or 'image', got {critic!r}")
        critic_op = ValueOperator(q_net, in_keys=q_keys)
        entropy = -float(self.action_dim) if target_entropy is None else float(target_entropy)
        self.loss_module = _SACLoss(actor, critic_op, num_qvalue_nets=2, action_spec=spec, alpha_init=alpha_init,
                                   target_entropy=entropy, delay_qvalue=True, loss_function=critic_loss)
        self.loss_module.make_value_estimator(ValueEstimators.TD0, gamma=float(gamma))
        _ = self.loss_module.target_entropy  # torchrl registers this buffer lazily: make state dicts stable
        self.target_updater = SoftUpdate(self.loss_module, tau=float(tau))
        self.replay = NavReplayBuffer(int(buffer_size))
        self.seed = int(seed)
        self._rng = torch.Generator().manual_seed(self.seed)
        self.env_steps = 0
        self.episodes = 0
        self.updates = 0
        self._sim: NavSimulator | None = None
        self._record: dict[str, list[Tensor]] = {}
        self.history: list[dict[str, float]] = []
        """One entry per finished batch of episodes: env_steps, return (policy episodes), final rotation
        error, success rate, alpha, losses."""

    # ------------------------------------------------------------------------------- processes
    def __getstate__(self) -> dict[str, Any]:
        """Picklable for ``ddp_spawn``: a ``torch.Generator`` does not pass through torch.multiprocessing, its state does."""
        state = super().__getstate__()
        state["_rng"] = self._rng.get_state()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        rng_state = state.pop("_rng")
        super().__setstate__(state)
        self._rng = torch.Generator()
        self._rng.set_state(rng_state)
        self._tie_actor_buffers()

    def _tie_actor_buffers(self) -> None:
        """Make the actor network's buffers (BatchNorm statistics) the very tensors torchrl's loss updates.

        They share storage when built; a pickle (``ddp_spawn``) copies them apart, and then the loss would
        update statistics that the network's own forward (collection, inference, checkpoints) never sees.
        """
        params = self.loss_module.actor_network_params
        anchor = self.network.linear1.weight
        prefix = next((k[:-2] for k, v in params.items(True, True) if v is anchor and k[-2:] == ("linear1", "weight")),
                      None)
        if prefix is None:  # torchrl's layout changed: fail loudly rather than train apart
            raise ConfigError("cannot find the actor's parameters in torchrl's SACLoss; this torchrl version is not "
                              "supported by navpose-policy-sac")
        for name, _ in list(self.network.named_buffers()):
            *path, leaf = name.split(".")
            module = self.network.get_submodule(".".join(path)) if path else self.network
            module._buffers[leaf] = params.get((*prefix, *path, leaf))

    def _world(self) -> tuple[int, int]:
        """(rank, world size); (0, 1) without a Trainer."""
        if self._trainer is None:
            return 0, 1
        return int(self.trainer.global_rank), int(self.trainer.world_size)

    def _on_all_ranks(self, flag: bool) -> bool:
        """True when ``flag`` holds on every rank (a collective under DDP: call it on all ranks together)."""
        if self._world()[1] == 1:
            return flag
        flags = self.all_gather(torch.tensor(int(flag), device=self.device))
        return bool(torch.as_tensor(flags).min())

    def _average_batchnorm_statistics(self) -> None:
        """Average the actor's BatchNorm running statistics over the ranks (one all-reduce)."""
        buffers = [b for name, b in self.network.named_buffers() if name.endswith(("running_mean", "running_var"))]
        if not buffers or self._world()[1] == 1:
            return
        flat = self.trainer.strategy.reduce(torch.cat([b.flatten() for b in buffers]), reduce_op="mean")
        offset = 0
        for b in buffers:
            b.copy_(flat[offset:offset + b.numel()].view_as(b))
            offset += b.numel()

    def setup(self, stage: str) -> None:
        """Under DDP, rank r > 0 draws its goals and exploration noise from its own stream (:func:`rank_seed`)."""
        rank, world = self._world()
        if stage == "fit" and world > 1 and rank > 0:
            self._rng.manual_seed(rank_seed(self.seed, rank))

    # ------------------------------------------------------------------------------------ actor
    def load_actor(self, path: str | Path) -> None:
        """Initialise the actor from a policy checkpoint (e.g. a BC/DAgger run or the official policy.pt)."""
        sd = _policy_state_dict(path)
        found = PolicyNetwork.infer_config(sd)
        want = {"latent_dim": self.network.latent_dim, "hidden_dim": self.network.hidden_dim}
        for key, value in want.items():
            if found[key] != value:
                raise CheckpointError(
                    f"actor checkpoint {str(path)!r} has {key}={found[key]}, but this SAC policy needs {key}={value} "
                    f"(generator {type(self._generator).__name__}: latent_dim={self._generator.latent_dim}); "
                    "use a policy trained with the same generator or drop --policy.actor_checkpoint"
                )
        self.network.load_official_state_dict(sd)

    def act(self, observation: Observation, generator: Generator) -> NavState:
        """Deterministic action ``tanh(mean)`` with eval-mode BatchNorm."""
        was_training = self.network.training
        self.network.eval()
        try:
            with torch.no_grad():
                return self.network.act(observation.target, observation.rendering, deterministic=True,
                                        target_features=self.target_features(observation.target))
        finally:
            self.network.train(was_training)

    # ------------------------------------------------------------------------------- collection
    def _num_demos(self) -> int:
        return int(round(self.demo_fraction * self.num_envs))

    def _start_episodes(self) -> None:
        gen = self.generator
        goal = self.prior.sample(self.num_envs, gen.latent_dim, generator=self._rng).to(self.device)
        self._sim = NavSimulator(gen, self.prior, use_encoder=self.use_encoder, weights=self.weights)
        obs = self._sim.reset(goal=goal)
        self._record = {"states": [obs.state.as_vector()], "renderings": [obs.rendering], "actions": [],
                        "rewards": []}

    def collect_step(self) -> EpisodeBatch | None:
        """Advance all parallel episodes by one step; returns the episodes when they end (else None)."""
        if self._sim is None:
            self._start_episodes()
        sim = self._sim
        assert sim is not None
        obs = sim.observation()
        was_training = self.network.training
        self.network.eval()
        with torch.no_grad():
            out = self.network(obs.target, obs.rendering)
            noise = torch.randn(out.mean.shape, generator=self._rng).to(out.mean)
            raw = self.network.sample_from(out, noise=noise).action
            n_demo = self._num_demos()
            if n_demo:
                assert sim.goal is not None and sim.state is not None
                expert = self.network.from_action(expert_action(sim.prior, sim.goal, sim.state), clamp=False)[:n_demo]
                jitter = self.demo_noise * torch.randn(expert.shape, generator=self._rng).to(expert)
                raw = torch.cat([(expert + jitter).clamp(-1.0, 1.0), raw[n_demo:]], dim=0)
        self.network.train(was_training)
        obs, rew = sim.step(self.network.to_action(raw))
        assert rew is not None
        if not bool(torch.isfinite(rew).all()):
            raise InvalidInputError(
                f"the eq. (3) reward is NaN or inf for {int((~torch.isfinite(rew)).sum())} of {rew.numel()} episodes "
                "at this step; check the generator (finite renderings) and the state prior"
            )
        self._record["states"].append(obs.state.as_vector())
        self._record["renderings"].append(obs.rendering)
        self._record["actions"].append(raw)
        self._record["rewards"].append(rew)
        self.env_steps += self.num_envs
        if obs.step < self.horizon:
            return None
        assert sim.goal is not None and sim.target is not None
        episode = EpisodeBatch(
            target=sim.target.detach().cpu(), goal=sim.goal.as_vector().detach().cpu(),
            states=torch.stack(self._record["states"]).detach().cpu(),
            renderings=torch.stack(self._record["renderings"]).detach().cpu(),
            actions=torch.stack(self._record["actions"]).detach().cpu(),
            rewards=torch.stack(self._record["rewards"]).detach().cpu(),
        )
        self._store(episode)
        self._sim = None
        self.episodes += self.num_envs
        return episode

    def _store(self, episode: EpisodeBatch) -> None:
        self.replay.add(to_transitions(episode))
        if self.hindsight:
            relabelled = hindsight_relabel(episode, self.prior, self.network.action_mapping, self.weights,
                                           self.success_threshold_deg)
            if relabelled is not None:
                self.replay.add(to_transitions(relabelled))

    def episode_summary(self, episode: EpisodeBatch) -> dict[str, float]:
        """Return, final rotation error and success rate of the policy-driven (non-demo) episodes."""
        own = torch.arange(episode.batch_size) >= self._num_demos()
        err = episode.final_rotation_error_deg(self.prior.symmetric)[own]
        return {"env_steps": float(self.env_steps), "return": float(episode.returns()[own].mean()),
                "final_rotation_error_deg": float(err.mean()),
                "success_rate": float((err <= self.success_threshold_deg).float().mean())}

    def evaluate(self, num_goals: int = 64, seed: int = 1234, horizon: int | None = None) -> dict[str, Any]:
        """Deterministic episodes towards ``num_goals`` fixed goals: mean return (eq. 3) and rotation AP.

        The APs come from navpose's metric module (:mod:`navpose_core.metrics.pose_metrics`, the one
        ``navpose test`` uses): the percentage of final rotation errors under 10 and 30 degrees
        (``AP_rot10``/``AP_rot30``, as the official synthetic evaluation computes them) with their 95 %
        Wilson intervals (``AP_rot10_ci95``/``AP_rot30_ci95``, percent), and the report mean over
        5/10/15/30/60 degrees and the Table 1 mean over 10/30/60 degrees.
        """
        from navpose_core.geometry import state_rotation_error
        from navpose_core.metrics.pose_metrics import NavigationMetric, summarize_records
        from navpose_core.metrics.thresholds import NORMALISED

        gen = self.generator
        goal = self.prior.sample(num_goals, gen.latent_dim, generator=torch.Generator().manual_seed(seed))
        sim = NavSimulator(gen, self.prior, use_encoder=self.use_encoder, weights=self.weights)
        obs = sim.reset(goal=goal.to(self.device))
        total = torch.zeros(num_goals, device=self.device)
        for _ in range(horizon or self.horizon):
            obs, rew = sim.step(self.act(obs, gen))
            assert rew is not None
            total = total + rew
        assert sim.goal is not None
        err = torch.rad2deg(state_rotation_error(obs.state.rotation, sim.goal.rotation, self.prior.symmetric))
        trans = (obs.state.translation - sim.goal.translation).norm(dim=1)
        metric = NavigationMetric()
        metric.update(torch.arange(num_goals), err, trans, 0.0, sim.goal.as_vector(), obs.state.as_vector())
        s = summarize_records(metric.compute(), NORMALISED)
        return {"return": float(total.mean()), "AP_rot10": 100.0 * s.ap_rot[10.0],
                "AP_rot10_ci95": [100.0 * v for v in s.ap_rot_ci[10.0]], "AP_rot30": 100.0 * s.ap_rot[30.0],
                "AP_rot30_ci95": [100.0 * v for v in s.ap_rot_ci[30.0]], "mean_AP_rot": 100.0 * s.mean_ap_rot,
                "table1_mean_AP_rot": 100.0 * s.table1_mean_ap_rot, "rotation_error_mean_deg": s.mean_rot_err_deg,
                "n": float(s.n)}

    # ---------------------------------------------------------------------------------- training
    @property
    def training_data(self) -> _Steps:
        """What SAC trains on per epoch: ``steps_per_epoch`` environment steps + updates."""
        return _Steps(self.steps_per_epoch)

    def train_dataloader(self) -> DataLoader:
        return self.training_data.dataloader(self.current_epoch)

    def configure_optimizers(self) -> list[torch.optim.Optimizer]:
        actor_lr, critic_lr, alpha_lr = self.lrs
        return [
            torch.optim.Adam(self.network.parameters(), lr=actor_lr),
            torch.optim.Adam(list(self.loss_module.qvalue_network_params.values(True, True)), lr=critic_lr),
            torch.optim.Adam([self.loss_module.log_alpha], lr=alpha_lr),
        ]

    def update(self, optimizers: list[torch.optim.Optimizer]) -> dict[str, float]:
        """One SAC update on a replayed minibatch."""
        batch = self.replay.sample(self.batch_size, device=self.device)
        self.network.train()
        losses = self.loss_module(batch)
        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
        finite = bool(torch.isfinite(total))
        if not self._on_all_ranks(finite):  # under DDP: every rank stops, none waits
            where = "" if finite else f" on rank {self._world()[0]}"
            raise InvalidInputError(
                f"SAC losses became non-finite{where or ' on another rank'} (here: actor {float(losses['loss_actor'])}, "
                f"critic {float(losses['loss_qvalue'])}, alpha {float(losses['loss_alpha'])}); lower the learning rates"
            )
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        if self._trainer is not None:
            self.manual_backward(total)
        else:
            total.backward()
        actor_opt, *others = optimizers
        if self.updates >= self.actor_delay:
            actor_opt.step()
        for opt in others:
            opt.step()
        self.target_updater.step()
        self.updates += 1
        return {"loss_actor": float(losses["loss_actor"].detach()), "loss_qvalue": float(losses["loss_qvalue"].detach()),
                "alpha": float(losses["alpha"]), "entropy": float(losses["entropy"])}

    def training_step(self, batch: Any, batch_idx: int) -> None:
        episode = self.collect_step()
        stats: dict[str, float] = {}
        # under DDP every update all-reduces the gradients: all ranks update together or none does
        if self._on_all_ranks(len(self.replay) >= max(self.learning_starts, self.batch_size)):
            opts = self.optimizers()
            opts = list(opts) if isinstance(opts, (list, tuple)) else [opts]
            for _ in range(self.updates_per_step):
                stats = self.update(opts)
            self._average_batchnorm_statistics()
            for key, value in stats.items():
                self.log(f"train/{key}", value, prog_bar=key == "alpha", sync_dist=True)
        if episode is not None:  # episodes end on the same step on every rank (same horizon)
            summary = self.episode_summary(episode) | stats
            self.history.append(summary)
            self.log("train/return", summary["return"], prog_bar=True, sync_dist=True)
            self.log("train/final_rotation_error_deg", summary["final_rotation_error_deg"], sync_dist=True)
        self.log("train/env_steps", float(self.env_steps), sync_dist=True, reduce_fx="sum")

    def fit_steps(self, env_steps: int, progress: bool = False,
                  optimizers: Any = None) -> list[dict[str, float]]:
        """Train without a Trainer for ``env_steps`` environment steps (of all parallel episodes together).

        For scripts and benchmarks; ``navpose fit`` uses the Lightning loop (same collection and update).
        ``optimizers``: the ones :meth:`configure_optimizers` returned earlier, to continue with their state across
        several calls (a learning curve's evaluation points); new ones when omitted.
        """
        from tqdm.auto import tqdm

        opts = self.configure_optimizers() if optimizers is None else optimizers
        target = self.env_steps + int(env_steps)
        bar = tqdm(total=int(env_steps), disable=not progress, desc="sac", unit="step")
        while self.env_steps < target:
            before = self.env_steps
            episode = self.collect_step()
            stats: dict[str, float] = {}
            if len(self.replay) >= max(self.learning_starts, self.batch_size):
                for _ in range(self.updates_per_step):
                    stats = self.update(opts)
            if episode is not None:
                self.history.append(self.episode_summary(episode) | stats)
                bar.set_postfix(ret=f"{self.history[-1]['return']:.2f}")
            bar.update(self.env_steps - before)
        bar.close()
        return self.history

    # ------------------------------------------------------------------------------- checkpoints
    def _training_state(self) -> dict[str, Any]:
        return {"env_steps": self.env_steps, "episodes": self.episodes, "updates": self.updates,
                "rng": self._rng.get_state(), "replay": self.replay.state_dict() if self.save_replay else None}

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """One process: the flat training state. DDP (every rank runs this hook; Lightning writes rank 0's
        dict): every rank's state, gathered to rank 0, under ``per_rank``."""
        super().on_save_checkpoint(checkpoint)
        rank, world = self._world()
        own = self._training_state()
        if world == 1:
            checkpoint["navpose_sac"] = own
            return
        if not dist.is_available() or not dist.is_initialized():
            raise CheckpointError(f"SAC under {world} processes needs torch.distributed to save its per-rank replay; "
                                  "use a DDP strategy (--trainer.strategy ddp)")
        gathered: list[Any] | None = [None] * world if rank == 0 else None
        dist.gather_object(own, gathered, dst=0)
        checkpoint["navpose_sac"] = {"world_size": world, "per_rank": gathered if rank == 0 else [own]}

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        super().on_load_checkpoint(checkpoint)
        info = checkpoint.get("navpose_sac")
        if info is None:
            raise CheckpointError("this checkpoint has no 'navpose_sac' section: it was not written by the sac "
                                  "policy; start the actor from it with --policy.actor_checkpoint instead")
        rank, world = self._world()
        state, reseed = rank_state(info, rank, world)
        self.env_steps = int(state["env_steps"])
        self.episodes = int(state["episodes"])
        self.updates = int(state["updates"])
        self._rng.set_state(state["rng"])
        if reseed:  # this rank would repeat another rank's stream
            self._rng.manual_seed(rank_seed(self.seed + self.env_steps, rank))
        self._sim = None
        if state.get("replay") is not None:
            self.replay.load_state_dict(state["replay"])
