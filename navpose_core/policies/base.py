"""The LightningModule base of every navigation policy: episodes, refinement, test loop, checkpoints.

A policy module holds the (fixed) generator *outside* its state dict: policy checkpoints stay
small and record the generator's identity instead (category, latent size, image size, class),
which is checked on load. Subclasses implement :meth:`act`; trainable ones also implement
``training_step`` and ``configure_optimizers``.

Convention: evaluation targets come either as goal states (``batch["goal"]`` (B, 6 + D), rendered
by the generator: simulator targets) or as images with ground-truth states (``batch["image"]``
(B, 3, H, W) RGB in [-1, 1], ``batch["state"]`` (B, 6)). Rotation errors are in degrees
(symmetry-axis angle for symmetric categories), translation errors are the Euclidean norm of the
(tx, ty, s) residual in normalised image units; "AP" on simulator targets is the fraction of
targets under the threshold, as the official synthetic evaluation computes it.
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch import Tensor
from torchmetrics.aggregation import SumMetric

from navpose_core.descent import GDConfig, build_loss, gradient_descent
from navpose_core.env import NavSimulator, initial_state
from navpose_core.errors import CheckpointError, ConfigError, InvalidInputError
from navpose_core.geometry import state_rotation_error
from navpose_core.losses import loss_by_name
from navpose_core.metrics.pose_metrics import IndexedStates, NavigationMetric, logged_values, summarize_records
from navpose_core.metrics.pose_summary import PoseSummary
from navpose_core.metrics.records import TargetRecords
from navpose_core.metrics.thresholds import NORMALISED
from navpose_core.protocols import CONTRACT_VERSION, Generator, Observation
from navpose_core.state import NavState, StatePrior
from navpose_core.validation import check_image_batch

TRANSLATION_UNIT = NORMALISED


@dataclass
class Trajectory:
    """The states visited in an episode (``states[0]`` the start, ``states[-1]`` the final state).

    ``frames`` holds renderings of the first ``keep_frames`` samples at every step when requested;
    ``before_refinement`` the state the GD refinement started from (None without refinement).
    ``refine_image_loss`` the (before, after) image loss (B,) each of the GD refinement when one ran
    (the refinement's own loss, full image).
    """

    states: list[NavState]
    frames: list[Tensor] = field(default_factory=list)
    before_refinement: NavState | None = None
    refine_image_loss: tuple[Tensor, Tensor] | None = None

    @property
    def final(self) -> NavState:
        return self.states[-1]


def _keep_best(best: tuple[NavState, Tensor] | None, state: NavState, loss: Tensor) -> tuple[NavState, Tensor]:
    """Per sample, the state with the lower image loss of ``best`` and (``state``, ``loss``)."""
    if best is None:
        return state.detach(), loss.detach()
    better = (loss < best[1])[:, None]
    chosen = torch.where(better, state.as_vector(), best[0].as_vector())
    return NavState.from_vector(chosen.detach()), torch.minimum(loss, best[1]).detach()


def generator_identity(generator: Generator) -> dict[str, Any]:
    return {
        "class": f"{type(generator).__module__}.{type(generator).__qualname__}",
        "category": str(generator.category),
        "latent_dim": int(generator.latent_dim),
        "image_size": int(generator.image_size),
    }


class NavPolicyModule(L.LightningModule):
    """Base of navpose's policies (``gd``, ``bc``, ``dagger``, ``sac``).

    Args:
        generator: the simulator (a ``Generator`` plugin, e.g. ``voxel``).
        steps: navigation steps T at inference.
        refine_steps: gradient-descent steps after the policy's T steps (the paper's hybrid, e.g.
            ``--policy dagger+gd`` sets 10); 0 takes ``refine.steps`` when ``refine`` is given, else none.
        refine_loss: image loss of ``select_best`` and, when ``refine`` is not given, of the refinement
            (see ``navpose_core.losses``).
        refine: every option of the refinement's gradient descent (:class:`navpose_core.descent.GDConfig`:
            loss, loss_options such as a perceptual loss's ``weights_path``, learning rates, latent_reg,
            patches, ...), e.g. ``--policy dagger+gd --policy.refine.loss perceptual
            --policy.refine.loss_options '{weights_path: vgg19.pth}'``; ``refine_steps`` > 0 overrides its steps.
        use_encoder: start from z0 = encoder(target) instead of z0 = 0 (needs a generator encoder).
        full_azimuth: navigate and sample targets over the full azimuth circle.
        report_dir: where ``navpose test`` writes its report (default: the run's log directory).
        grid_samples: samples shown in the report's trajectory image grid.
        step_decay: the action of step k (k = 0 .. T-1) is scaled by ``step_decay ** k`` (1 = the paper's
            undamped steps); damping keeps a good first estimate from jittering away in later steps.
        select_best: return the visited state whose rendering matches the target best (``refine_loss``)
            instead of the last one; the renderings exist already, so it costs one image loss per step.
        allow_untrained: let ``navpose test``/``validate``/``predict`` run a learned policy without trained
            weights (no ``--ckpt_path``); off by default, so random weights never pass for a result.
    """

    policy_name = "policy"
    #: folder of this policy's shipped checkpoints (``<policy>_<name>.ckpt``) when its package ships some outside
    #: navpose_core's own (a plugin's package data, e.g. the SAC plugin's); None: only navpose_core's folder
    shipped_checkpoints: Path | None = None
    #: attributes holding modules kept out of the state dict that still follow the module's device / dtype
    _outside_modules: tuple[str, ...] = ("_generator", "_refine_loss_fn")

    def __init__(self, generator: Generator, steps: int = 10, refine_steps: int = 0, refine_loss: str = "ssim_l1",
                 use_encoder: bool = False, full_azimuth: bool = False, report_dir: str | None = None,
                 grid_samples: int = 4, step_decay: float = 1.0, select_best: bool = False,
                 allow_untrained: bool = False, refine: GDConfig | None = None) -> None:
        super().__init__()
        if not isinstance(generator, Generator):
            raise ConfigError(
                f"generator must implement navpose_core.Generator (latent_dim, image_size, category, prior(), "
                f"render(state)), got {type(generator).__name__}"
            )
        if refine is not None and not isinstance(refine, GDConfig):
            refine = GDConfig.from_value(refine)  # saved hyper-parameters hold the plain mapping
        if refine is not None and refine_loss != "ssim_l1" and refine.loss != refine_loss:
            raise ConfigError(f"refine_loss {refine_loss!r} and refine.loss {refine.loss!r} disagree; "
                              "give the refinement's loss once, as --policy.refine.loss")
        if refine_steps < 0:
            raise ConfigError(f"refine_steps must be >= 0, got {refine_steps}")
        effective_refine = refine_steps or (refine.steps if refine is not None else 0)
        if steps < 0 or (steps == 0 and effective_refine == 0):
            raise ConfigError(f"steps ({steps}) and refine_steps ({refine_steps}) must be >= 0 and not both 0")
        object.__setattr__(self, "_generator", generator)  # not a submodule: kept out of the state dict
        if isinstance(generator, torch.nn.Module):
            generator.requires_grad_(False)
            generator.eval()
        if not 0.0 < step_decay <= 1.0:
            raise ConfigError(f"step_decay must lie in (0, 1] (1 = undamped), got {step_decay}")
        self.steps = int(steps)
        self.step_decay = float(step_decay)
        self.select_best = bool(select_best)
        self.refine_steps = int(effective_refine)
        self.refine_loss = refine_loss
        base = refine if refine is not None else GDConfig(loss=refine_loss)
        self.refine_config: GDConfig | None = base.replace(steps=self.refine_steps) if self.refine_steps else None
        # built once (a perceptual loss loads its weights here, so a bad path fails at construction); kept out
        # of the state dict like the generator
        object.__setattr__(self, "_refine_loss_fn", build_loss(self.refine_config) if self.refine_config else None)
        self.use_encoder = bool(use_encoder)
        self.full_azimuth = bool(full_azimuth)
        self.report_dir = report_dir
        self.grid_samples = int(grid_samples)
        self.allow_untrained = bool(allow_untrained)
        self._eval_metrics: dict[str, torch.nn.ModuleDict] = {}
        self.test_metrics = self._make_metrics()
        self.val_metrics = self._make_metrics()
        self._grid: list[dict[str, Tensor]] = []

    def save_hyperparameters(self, *args: Any, ignore: Any = None, frame: Any = None, logger: bool = True) -> None:
        """Lightning's, with the caller's frame; a ``refine`` GDConfig is stored as its plain mapping so that
        checkpoints load with ``weights_only=True``."""
        super().save_hyperparameters(*args, ignore=ignore, frame=frame or inspect.currentframe().f_back,
                                     logger=logger)
        if isinstance(self.hparams.get("refine"), GDConfig):
            self.hparams["refine"] = self.hparams["refine"].as_dict()

    # ---------------------------------------------------------------------------------- generator
    @property
    def generator(self) -> Generator:
        """The simulator; it follows the module's device and dtype moves (see :meth:`_apply`)."""
        return self._generator

    def _apply(self, fn: Any, *args: Any, **kwargs: Any) -> "NavPolicyModule":
        """``to`` / ``cuda`` / ``half`` ... move the generator (and the refinement's loss) with the module, once,
        as if they were submodules (they stay out of the state dict)."""
        super()._apply(fn, *args, **kwargs)
        for name in self._outside_modules:
            outside = getattr(self, name, None)
            if isinstance(outside, torch.nn.Module):
                outside._apply(fn, *args, **kwargs)
        return self

    @property
    def prior(self) -> StatePrior:
        prior = self._generator.prior()
        return prior.with_full_azimuth() if self.full_azimuth else prior

    @property
    def display_name(self) -> str:
        return self.policy_name + (f"+gd{self.refine_steps}" if self.refine_steps and self.steps else "")

    # -------------------------------------------------------------------------------- navigation
    def act(self, observation: Observation, generator: Generator) -> NavState:  # pragma: no cover - abstract
        raise NotImplementedError

    def damped(self, action: NavState, k: int) -> NavState:
        """The action of step k scaled by ``step_decay ** k`` (unchanged when undamped)."""
        if self.step_decay == 1.0:
            return action
        return NavState.from_vector(action.as_vector() * self.step_decay ** k)

    def begin_episode(self, target: Tensor) -> None:
        """Called by :meth:`navigate` before the first :meth:`act` towards ``target`` (e.g. to compute the
        target's features once); the default does nothing."""

    def end_episode(self) -> None:
        """Called by :meth:`navigate` after the last :meth:`act` of an episode; the default does nothing."""

    def start_state(self, target: Tensor) -> NavState:
        return initial_state(self.generator, target, self.prior, self.use_encoder)

    def navigate(self, target: Tensor, goal: NavState | None = None, keep_frames: int = 0,
                 start: NavState | None = None) -> Trajectory:
        """Run T policy steps (then the GD refinement) towards ``target`` from ``start`` (default: the mean
        pose, z0 = 0 or the encoder's estimate: :meth:`start_state`).

        ``goal`` (the target's true state, when known) is not needed to navigate: no reward is computed.
        """
        gen = self.generator
        check_image_batch(target, gen.image_size, "target")  # once for the whole episode
        first = start.to(target.device, target.dtype) if start is not None else self.start_state(target)
        if self.steps == 0:
            traj = Trajectory([first])
            if keep_frames:
                with torch.no_grad():
                    traj.frames.append(gen.render(first)[:keep_frames].detach().cpu())
            return self._refine(traj, target, keep_frames)
        sim = NavSimulator(gen, self.prior, use_encoder=self.use_encoder)
        obs = sim.reset(target=target, initial=first, check_target=False)
        traj = Trajectory([obs.state])
        if keep_frames:
            traj.frames.append(obs.rendering[:keep_frames].detach().cpu())
        best: tuple[NavState, Tensor] | None = None
        image_loss = loss_by_name(self.refine_loss).to(target.device) if self.select_best else None
        self.begin_episode(obs.target)
        try:
            for k in range(self.steps):
                if image_loss is not None:
                    best = _keep_best(best, obs.state, image_loss(obs.rendering, target))
                action = self.damped(self.act(obs, gen), k)
                obs, _ = sim.step(action.detach())
                traj.states.append(obs.state)
                if keep_frames:
                    traj.frames.append(obs.rendering[:keep_frames].detach().cpu())
        finally:
            self.end_episode()
        if image_loss is not None:
            best = _keep_best(best, obs.state, image_loss(obs.rendering, target))
            traj.states.append(best[0])
            if keep_frames:
                with torch.no_grad():
                    traj.frames.append(gen.render(best[0])[:keep_frames].detach().cpu())
        return self._refine(traj, target, keep_frames)

    def _refine(self, traj: Trajectory, target: Tensor, keep_frames: int) -> Trajectory:
        """The hybrid's GD refinement (``refine_config``) from the trajectory's last state; records the image
        loss before and after it."""
        if self.refine_config is None:
            return traj
        gen = self.generator
        traj.before_refinement = traj.final
        with torch.inference_mode(False), torch.enable_grad():
            result = gradient_descent(gen, target, traj.final, self.refine_config, self.prior,
                                      final_image_loss=True, check_target=False, loss_fn=self._refine_loss_fn)
        traj.states.append(result.state)
        assert result.final_image_loss is not None
        traj.refine_image_loss = (result.start_image_loss, result.final_image_loss)
        if keep_frames:
            with torch.no_grad():
                traj.frames.append(gen.render(result.state)[:keep_frames].detach().cpu())
        return traj

    def predict_states(self, target: Tensor) -> NavState:
        """Final states for a batch of target images (B, 3, H, W) RGB in [-1, 1]."""
        with torch.no_grad():
            return self.navigate(target).final

    # ---------------------------------------------------------------------------------- training
    def training_step(self, batch: Any, batch_idx: int) -> Tensor:
        raise ConfigError(
            f"policy {self.policy_name!r} has nothing to train; evaluate it with `navpose test --policy "
            f"{self.policy_name}` or train a learned policy (bc, dagger, sac)"
        )

    def configure_optimizers(self) -> Any:
        return None

    # -------------------------------------------------------------------------------- evaluation
    def _make_metrics(self) -> torch.nn.ModuleDict:
        return torch.nn.ModuleDict({
            "targets": NavigationMetric(),
            "detections": IndexedStates(),
            "seconds": SumMetric(),
            "count": SumMetric(),
        })

    def _record_loss(self) -> tuple[str, torch.nn.Module]:
        """The image loss of the per-target records: ``refine_loss`` (``ssim_l1`` when it cannot be built)."""
        cached = getattr(self, "_record_loss_cache", None)
        if cached is None:
            try:
                cached = (self.refine_loss, loss_by_name(self.refine_loss))
            except ConfigError:  # e.g. a perceptual loss without its weights: the records use the default loss
                cached = ("ssim_l1", loss_by_name("ssim_l1"))
            object.__setattr__(self, "_record_loss_cache", cached)
        return cached[0], cached[1].to(self.device)

    def _batch_index(self, batch: dict[str, Tensor], n: int) -> Tensor:
        """The targets' indices: ``batch["index"]`` (simulator targets, navpose dataset folders), else a
        per-process running count (offset by rank under DDP, so indices stay unique; such targets match across
        policies only on one process)."""
        if "index" in batch:
            return batch["index"].reshape(-1).to(torch.float64).cpu()
        seen = getattr(self, "_eval_counter", 0)
        object.__setattr__(self, "_eval_counter", seen + n)
        rank = int(getattr(self.trainer, "global_rank", 0)) if self._trainer is not None else 0
        return torch.arange(seen, seen + n, dtype=torch.float64) + rank * 1_000_000_000

    def _targets_of(self, batch: dict[str, Tensor]) -> tuple[Tensor, NavState | None, NavState]:
        gen = self.generator
        if "goal" in batch:
            goal = NavState.from_vector(batch["goal"].to(self.device, torch.float32))
            with torch.no_grad():
                target = gen.render(goal)
            return target, goal, goal
        if "image" in batch and "state" in batch:
            target = batch["image"].to(self.device, torch.float32)
            pose = batch["state"].to(self.device, torch.float32)
            truth = NavState(pose[:, :3], pose[:, 3:6], torch.zeros(pose.shape[0], gen.latent_dim, device=self.device))
            return target, None, truth
        raise InvalidInputError(
            f"an evaluation batch needs 'goal' (simulator targets) or 'image' + 'state'; got keys {sorted(batch)}"
        )

    def _evaluate_detections(self, batch: dict[str, Tensor], metrics: torch.nn.ModuleDict, keep_grid: bool) -> None:
        """Real images without ground-truth states (REAL275): keep the final states for the data module's scorer."""
        target = batch["image"].to(self.device, torch.float32)
        keep = min(self.grid_samples, target.shape[0]) if keep_grid else 0
        start = time.perf_counter()
        traj = self.navigate(target, keep_frames=keep)
        metrics["seconds"].update(torch.tensor(time.perf_counter() - start, dtype=torch.float64))
        metrics["count"].update(torch.tensor(float(target.shape[0]), dtype=torch.float64))
        metrics["detections"].update(batch["detection"], traj.final.as_vector())
        if keep:
            self._grid.append({"target": target[:keep].detach().cpu(), "frames": torch.stack(traj.frames, 1)})

    def _evaluate_batch(self, batch: dict[str, Tensor], metrics: torch.nn.ModuleDict, keep_grid: bool) -> None:
        if "detection" in batch:
            self._evaluate_detections(batch, metrics, keep_grid)
            return
        target, goal, truth = self._targets_of(batch)
        index = self._batch_index(batch, target.shape[0])
        keep = min(self.grid_samples, target.shape[0]) if keep_grid else 0
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        start = time.perf_counter()
        traj = self.navigate(target, goal=goal, keep_frames=keep)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        elapsed = time.perf_counter() - start
        final = traj.final
        rot = torch.rad2deg(state_rotation_error(final.rotation, truth.rotation, self.prior.symmetric))
        trans = (final.translation - truth.translation).norm(dim=1)
        loss_name, image_loss = self._record_loss()
        metrics["targets"].image_loss_name = loss_name
        with torch.no_grad():
            loss_final = image_loss(self.generator.render(final), target)
            before = traj.before_refinement
            loss_before = image_loss(self.generator.render(before), target) if before is not None else None
        truth_vec = truth.as_vector() if goal is not None else truth.pose
        metrics["targets"].update(index, rot, trans, elapsed / target.shape[0], truth_vec, final.as_vector(),
                                  loss_final, loss_before)
        metrics["seconds"].update(torch.tensor(elapsed, dtype=torch.float64))
        metrics["count"].update(torch.tensor(float(target.shape[0]), dtype=torch.float64))
        if keep:
            self._grid.append({"target": target[:keep].detach().cpu(), "frames": torch.stack(traj.frames, 1)})

    def _compute(self, metrics: torch.nn.ModuleDict) -> tuple[PoseSummary, TargetRecords]:
        """The records of every target (all processes) and their summary: the one source of the logged values,
        the console table and the report."""
        records = metrics["targets"].compute()
        summary = summarize_records(records, TRANSLATION_UNIT)
        for m in metrics.values():
            m.reset()
        object.__setattr__(self, "_eval_counter", 0)
        return summary, records

    def _logged(self, summary: PoseSummary, records: TargetRecords) -> dict[str, float]:
        out = logged_values(summary, TRANSLATION_UNIT)
        out["seconds_per_image"] = float(records.seconds.mean()) if records.n else float("nan")
        return out

    def validation_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        with torch.inference_mode(False), torch.no_grad():
            self._evaluate_batch(batch, self.val_metrics, keep_grid=False)

    def on_validation_epoch_end(self) -> None:
        if self.val_metrics["count"].update_count == 0:
            return
        summary, records = self._compute(self.val_metrics)
        values = self._logged(summary, records)
        for key in ("AP_rot10_pct", "AP_rot30_pct", "rotation_error_mean_deg", f"translation_error_mean_{TRANSLATION_UNIT}"):
            self.log(f"val/{key}", values[key], prog_bar=key in ("AP_rot10_pct", "AP_rot30_pct"), sync_dist=False,
                     rank_zero_only=True)

    def test_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        self._evaluate_batch(batch, self.test_metrics, keep_grid=batch_idx == 0)

    def on_test_epoch_start(self) -> None:
        self._grid = []
        object.__setattr__(self, "_eval_counter", 0)

    def on_test_epoch_end(self) -> None:
        """Every process gathers the records of all targets (torchmetrics, a collective); rank 0 writes the report."""
        if self.test_metrics["detections"].update_count:
            self._report_detections()
            return
        summary, records = self._compute(self.test_metrics)
        values = self._logged(summary, records)
        self.last_test_summary = values
        for key, value in values.items():
            self.log(f"test/{key}", value, sync_dist=False, rank_zero_only=True)
        if self.trainer.is_global_zero:
            self._write_report(values, records)

    def _report_detections(self) -> None:
        """REAL275: the final states of every detection (gathered over processes, each once, in detection order);
        rank 0 exports them as NOCS result files, scores them and writes the report."""
        from navpose_core.policies.reporting import PolicyReport, strips_of
        from navpose_core.report import format_table, write_report

        index, vectors = self.test_metrics["detections"].compute()
        count = float(self.test_metrics["count"].compute())
        seconds = float(self.test_metrics["seconds"].compute()) / max(count, 1.0)
        for m in self.test_metrics.values():
            m.reset()
        self.last_test_summary = {"seconds_per_image": seconds, "detections": float(len(index))}
        if not self.trainer.is_global_zero:
            return
        indices = torch.from_numpy(index)
        states = NavState.from_vector(torch.from_numpy(vectors).to(torch.float32))
        out_dir = Path(self.report_dir or (self.trainer.log_dir or "."))
        scorer = getattr(self.trainer.datamodule, "score_predictions", None)
        if scorer is None:
            raise ConfigError("batches with 'detection' need a data module with score_predictions (Real275DataModule)")
        evaluations = scorer(indices, states, self.display_name, out_dir)
        for ev in evaluations:
            ev.seconds_per_image = seconds
        strips = strips_of(self._grid, self.display_name)
        paths = write_report(evaluations, out_dir, trajectories=strips or None,
                             title=f"navpose test (REAL275): {self.display_name}")
        table = format_table(evaluations)
        self.last_report_paths = PolicyReport(paths, table, evaluations[0], strips)
        for ev in evaluations:  # rank 0 only: rank_zero_only says so to Lightning
            self.log(f"test/{ev.category}/detections", float(ev.n), rank_zero_only=True)

    def _write_report(self, values: dict[str, float], records: TargetRecords) -> None:
        out_dir = Path(self.report_dir or (self.trainer.log_dir or "."))
        from navpose_core.policies.reporting import write_policy_report

        paths = write_policy_report(self, values, records, self._grid, out_dir)
        self.last_report_paths = paths

    # ------------------------------------------------------------------------------- checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["navpose"] = {
            "contract_version": CONTRACT_VERSION,
            "policy": f"{type(self).__module__}.{type(self).__qualname__}",
            "generator": generator_identity(self._generator),
        }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        info = checkpoint.get("navpose")
        if info is None:
            raise CheckpointError(
                "this checkpoint has no 'navpose' section: it was not written by a navpose policy; "
                "train one with `navpose fit` or load official weights with the policy's official loader"
            )
        self.check_checkpoint_generator(info)

    def check_checkpoint_generator(self, info: dict[str, Any]) -> None:
        """Refuse a checkpoint's ``navpose`` section whose generator differs from this policy's (category, sizes)."""
        saved = info.get("generator", {})
        current = generator_identity(self._generator)
        for key in ("category", "latent_dim", "image_size"):
            if key in saved and saved[key] != current[key]:
                raise CheckpointError(
                    f"policy checkpoint was trained with a generator of {key}={saved[key]!r} "
                    f"({saved.get('class')}), but the current generator has {key}={current[key]!r} "
                    f"({current['class']}); pass the matching --generator (and its checkpoint)"
                )
