"""``DRoPETrajModule``: training and closed-loop evaluation of the DRoPE-Traj policy.

Training is teacher forcing: the network sees the logged tokens of steps 0..17 and is scored with
cross-entropy against the action each agent took from t to t + 1 (masked where the label is
unknown). Validation adds closed-loop rollouts on the first ``val_rollout_batches`` batches:
per-agent minADE (2 Hz, best rollout per agent: ``agent_minADE``) of the policy's rollouts and of
a constant-velocity rollout on the same agents (so a dashboard always shows whether the model has
learnt anything), plus, when a ``realism`` metric is configured, the WOSAC realism metrics with
WOSAC's own minADE (10 Hz, best whole rollout: ``wosac_minADE``) and the same metrics of the
constant-velocity and logged-future references with the gap the model closes between them.
Testing rolls out every batch.

This module only orchestrates: the network is ``drope_traj.nn.network``, the losses
``drope_traj.model.losses``, the rollout ``drope_traj.model.rollout``, what evaluation scores and
logs ``drope_traj.model.evaluation`` (the metrics ``drope_traj.metrics``), the non-finite guard
``drope_traj.model.nonfinite`` and the LR schedule ``drope_traj.model.schedule``.

Shapes: B scenes, A agents, T steps, R rollouts, V actions.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import torch
from lightning import LightningModule
from torch import nn

from drope_traj.core.errors import ConfigValueError
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model import losses
from drope_traj.model.checkpoint_io import check_network_settings
from drope_traj.model.closed_loop import ClosedLoopTraining
from drope_traj.model.evaluation import RolloutScores, log_evaluation_loss
from drope_traj.model.inputs import agent_inputs, map_inputs, moving_agents
from drope_traj.model.nonfinite import (
    NONFINITE_POLICIES,
    SKIP_HINT,
    NonFiniteError,
    SkipStep,
    check_finite_checkpoint,
    describe_step,
    nonfinite_step,
)
from drope_traj.model.recovery import HeadingRecovery, LateralRecovery, perturb_lateral
from drope_traj.model.rollout import RolloutResult, rollout
from drope_traj.model.sampling import Sampler
from drope_traj.model.schedule import SchedulerFactory, extended_schedule, schedule_kwargs
from drope_traj.nn.network import DRoPETraj

log = logging.getLogger(__name__)

#: Builds the optimizer from parameter groups (``_partial_: true`` in the config).
OptimizerFactory = Callable[..., torch.optim.Optimizer]


class DRoPETrajModule(LightningModule):
    """Lightning wrapper of :class:`~drope_traj.nn.network.DRoPETraj`.

    Args:
        net: the policy network.
        action_space: the kinematic vocabulary the labels index (must match preprocessing).
        optimizer: partial taking ``params`` (two groups: decayed weights, undecayed rest).
        scheduler: partial taking ``(optimizer, total_steps=...)``, stepped every batch;
            None = none.
        sampler: how rollouts draw actions.
        num_eval_rollouts: R rollouts per scene in validation and test.
        val_rollout_batches: validation batches that are also rolled out (rollouts cost far more
            than the teacher-forced loss).
        rollout_seed: seed of the rollout generator (per batch: ``rollout_seed + batch_idx``).
        use_kv_cache: rollouts with the temporal KV cache (same result, faster).
        realism: optional WOSAC realism metric (``drope_traj.metrics.SimAgentsRealism``), updated
            with the logged scenarios the shards carry (``SceneBatch.scenarios``); None = minADE
            only. Two copies score the references on the same scenes — constant velocity
            (``<stage>/cv/...``) and the logged future (``<stage>/log/...``) — and
            ``<stage>/gap_closed/...`` places the model between them
            (``drope_traj.metrics.reference``).
        reference_cache: JSON file caching the references' per-scenario scores (they are
            deterministic), e.g. beside the data; None keeps them in memory for this run.
        on_nonfinite: what a training step whose loss or gradient is not finite does: ``"fail"``
            (default) stops with a :class:`NonFiniteError` naming the step and the batch's
            scenarios before the optimizer touches the weights; ``"skip"`` leaves the weights and
            the optimizer state as they were, logs a warning and counts it in
            ``train/skipped_steps`` (the step still counts towards ``max_steps`` and the schedule).
            Either way a checkpoint with a non-finite parameter is never written.
        closed_loop: train on the policy's own rollouts kept near the log, relabelled towards
            it (CAT-K, :mod:`drope_traj.model.closed_loop`) instead of teacher forcing; validation
            and test losses stay teacher-forced so that curves remain comparable. None = teacher
            forcing. Usually a fine-tuning stage from a teacher-forced checkpoint (``init_from``).
        recovery: shift some moving agents of each teacher-forced training batch sideways (a
            parallel shift, :class:`LateralRecovery`, or a drift with a heading error,
            :class:`HeadingRecovery`) and relabel them back onto the log
            (:mod:`drope_traj.model.recovery`); None = the logs as they are. Validation and test
            never see it.
        label_smoothing: share of each training token's target spread uniformly over the
            vocabulary (``F.cross_entropy``'s ``label_smoothing``), so that the policy is not pushed
            to certainty on one of many neighbouring bins; 0 = plain cross-entropy. Validation and
            test losses stay plain so that curves remain comparable.
        static_weight: weight in the training loss of the tokens of agents that never move in
            their logged window (:func:`~drope_traj.model.inputs.moving_agents`; ~65 % of the
            labelled tokens on the generated data); 1 = every token alike, 0 = drop them.
            Validation and test losses stay unweighted; ``val/moving_loss`` is the loss of moving
            vehicles alone.

    Resuming with a larger ``trainer.max_steps`` (training a finished run longer) rebuilds the
    step-based schedule for the new total and continues it at the restored step, i.e. the run
    follows the schedule it would have had with the new ``max_steps`` from the start (the learning
    rate jumps from the end of the old schedule to that point); see :meth:`on_train_start`.
    """

    def __init__(
        self,
        net: DRoPETraj,
        action_space: ActionSpace,
        optimizer: OptimizerFactory,
        scheduler: SchedulerFactory | None = None,
        sampler: Sampler | None = None,
        num_eval_rollouts: int = 8,
        val_rollout_batches: int = 2,
        rollout_seed: int = 0,
        use_kv_cache: bool = True,
        realism: nn.Module | None = None,
        reference_cache: str | None = None,
        on_nonfinite: str = "fail",
        closed_loop: ClosedLoopTraining | None = None,
        recovery: LateralRecovery | HeadingRecovery | None = None,
        random_frame_shift: float | None = None,
        label_smoothing: float = 0.0,
        static_weight: float = 1.0,
    ) -> None:
        super().__init__()
        if net.num_actions != action_space.num_actions:
            raise ConfigValueError(
                f"net.num_actions={net.num_actions} does not match action_space.num_actions="
                f"{action_space.num_actions}"
            )
        if num_eval_rollouts < 1 or val_rollout_batches < 0:
            raise ConfigValueError(
                f"Expected num_eval_rollouts >= 1 and val_rollout_batches >= 0, "
                f"but got {num_eval_rollouts}, {val_rollout_batches}"
            )
        if random_frame_shift is not None and not random_frame_shift >= 0:
            raise ConfigValueError(
                f"model.random_frame_shift must be >= 0 metres or null, got {random_frame_shift}"
            )
        if not 0.0 <= label_smoothing < 1.0:
            raise ConfigValueError(
                f"model.label_smoothing must be in [0, 1), got {label_smoothing}"
            )
        if not 0.0 <= static_weight:
            raise ConfigValueError(f"model.static_weight must be >= 0, got {static_weight}")
        if on_nonfinite not in NONFINITE_POLICIES:
            raise ConfigValueError(
                f"on_nonfinite must be one of {NONFINITE_POLICIES}, got {on_nonfinite!r}"
            )
        self.save_hyperparameters(
            ignore=[
                "net",
                "action_space",
                "optimizer",
                "scheduler",
                "sampler",
                "realism",
                "closed_loop",
                "recovery",
            ]
        )
        self.net, self.action_space = net, action_space
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.sampler = sampler if sampler is not None else Sampler()
        self.closed_loop = closed_loop
        self.recovery = recovery
        self.scores = RolloutScores(action_space, num_eval_rollouts, realism, reference_cache)
        self.skipped_steps = (
            0  # non-finite steps skipped (on_nonfinite="skip"), kept in checkpoints
        )
        self._step_ids: list[str] = []  # scenario ids of the current training batch
        self._loss_finite = True

    # --- training ----------------------------------------------------------------------------
    def forward(self, batch: SceneBatch) -> torch.Tensor:
        """Teacher-forced logits ``[B, A, T - 1, V]`` for steps 0..T-2."""
        return self.net(agent_inputs(batch, losses.PREDICTED_STEPS), map_inputs(batch))

    def loss(
        self, batch: SceneBatch, weight: torch.Tensor | None = None, smoothing: float = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked cross-entropy and top-1 accuracy of next-action prediction (teacher forcing);
        ``weight [B, A, T]`` (optional) weighs each token's cross-entropy in the mean,
        ``smoothing`` is the label smoothing of the targets."""
        return losses.teacher_forced_loss(self.net, batch, weight, smoothing)

    def closed_loop_loss(
        self, batch: SceneBatch, smoothing: float = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Loss and accuracy on closed-loop tokens and labels (``closed_loop``), and the drift;
        ``smoothing`` as in :meth:`loss`."""
        return losses.closed_loop_loss(
            self.net, batch, self.action_space, self.closed_loop, smoothing
        )

    def training_step(self, batch: SceneBatch, batch_idx: int) -> torch.Tensor:
        extra = {}
        smoothing = self.hparams.label_smoothing  # training losses only; val / test stay plain
        if self.closed_loop is None:
            weight = None
            if self.recovery is not None:
                clean = batch
                batch, shifted = self._perturbed(batch)
                extra["train/recovery_agents"] = float(shifted)
                if self.recovery.label_weight != 1.0:
                    relabelled = (batch.action != clean.action) & (batch.action >= 0)
                    weight = 1.0 + (self.recovery.label_weight - 1.0) * relabelled.float()
            if self.hparams.static_weight != 1.0:
                weight = self._static_weighted(batch, weight)
            loss, acc = self.loss(batch, weight, smoothing)
        else:
            loss, acc, drift = self.closed_loop_loss(batch, smoothing)
            extra["train/closed_loop_drift"] = drift
        self._step_ids = list(batch.scenario_id)
        self._loss_finite = bool(torch.isfinite(loss))
        if not self._loss_finite and self.hparams.on_nonfinite == "fail":
            raise NonFiniteError(self._describe(f"loss is {float(loss)}") + SKIP_HINT)
        if self._loss_finite:
            self.log_dict(
                {"train/loss": loss, "train/acc": acc}, batch_size=batch.batch_size, prog_bar=True
            )
            if extra:
                self.log_dict(extra, batch_size=batch.batch_size)
        # a non-finite loss is still back-propagated in "skip" mode: its gradients are non-finite on
        # every rank after the DDP all-reduce, so all ranks skip the same step (no hang).
        return loss

    def _static_weighted(self, batch: SceneBatch, weight: torch.Tensor | None) -> torch.Tensor:
        """``weight [B, A, T]`` times ``static_weight`` on the tokens of agents that never move."""
        static = ~moving_agents(batch)[:, :, None].expand_as(batch.action)  # [B, A, T]
        scale = torch.where(static, self.hparams.static_weight, 1.0)
        return scale if weight is None else weight * scale

    def _perturbed(self, batch: SceneBatch) -> tuple[SceneBatch, int]:
        """The batch with recovery perturbations, drawn from step and rank only (resumable)."""
        seed = self.recovery.seed + self.global_step + 1_000_003 * self.global_rank
        generator = torch.Generator().manual_seed(seed)
        return perturb_lateral(batch, self.action_space, self.recovery, generator)

    # --- non-finite guard --------------------------------------------------------------------
    def _describe(self, what: str) -> str:
        return describe_step(self.global_step, self._step_ids, what)

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        """After backward (and the DDP all-reduce), before clipping and update: check finiteness."""
        grads = [(n, p.grad) for n, p in self.named_parameters() if p.grad is not None]
        # fp16 AMP: the grad scaler itself skips steps with inf gradients and lowers its scale
        scaler = getattr(self.trainer.precision_plugin, "scaler", None)
        what = nonfinite_step(grads, self._loss_finite, check_gradients=scaler is None)
        if what is None:
            return
        if self.hparams.on_nonfinite == "fail":
            raise NonFiniteError(self._describe(what) + SKIP_HINT)
        self.skipped_steps += 1
        log.warning("skipped %s", self._describe(what))
        raise SkipStep

    def optimizer_step(
        self, epoch: int, batch_idx: int, optimizer: Any, optimizer_closure: Any = None
    ) -> None:
        """The default step, except that a step the non-finite guard rejects leaves weights and
        state alone."""
        try:
            optimizer.step(closure=optimizer_closure)
        except SkipStep:
            optimizer.zero_grad(set_to_none=True)
        if self.hparams.on_nonfinite == "skip":
            self.log("train/skipped_steps", float(self.skipped_steps), batch_size=1)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        check_finite_checkpoint(checkpoint)
        checkpoint["nonfinite_skipped_steps"] = self.skipped_steps
        checkpoint["attention_radii"] = self.net.attention_radii
        checkpoint.update(self.net.anchors)  # map_anchor, neighbour_anchor, lane_error

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.check_checkpoint_settings(checkpoint, "ckpt_path")
        self.skipped_steps = int(checkpoint.get("nonfinite_skipped_steps", 0))

    def check_checkpoint_settings(self, checkpoint: dict[str, Any], key: str) -> None:
        """Refuse weights trained with another network setting than the configured one
        (:func:`~drope_traj.model.checkpoint_io.check_network_settings`)."""
        check_network_settings(self.net, checkpoint, key)

    # --- evaluation --------------------------------------------------------------------------
    def simulate(self, batch: SceneBatch, num_rollouts: int, seed: int) -> RolloutResult:
        """Closed-loop rollouts of ``batch`` with a generator seeded by ``seed``.

        With ``random_frame_shift`` (metres) each scene is first turned by a uniform random angle
        and moved by up to that far in x and y (:meth:`SceneBatch.moved`), and the rollouts are
        moved back before anything scores them: what a policy loses there is what it reads from
        the global frame. The frames come from their own generator, so the sampler draws the same
        numbers as without them and the comparison is paired."""
        generator = torch.Generator(device=self.device).manual_seed(seed)
        shift_max = self.hparams.get("random_frame_shift")
        if shift_max is not None:
            frames = torch.Generator().manual_seed(seed + 104_729)
            angle = (torch.rand(batch.batch_size, generator=frames) * 2 - 1) * math.pi
            shift = (torch.rand(batch.batch_size, 2, generator=frames) * 2 - 1) * shift_max
            angle, shift = angle.to(self.device), shift.to(self.device)
            batch = batch.moved(angle, shift)
        result = rollout(
            self.net,
            batch,
            self.action_space,
            self.sampler,
            num_rollouts,
            generator,
            use_cache=self.hparams.use_kv_cache,
        )
        return result if shift_max is None else result.moved(angle, shift, inverse=True)

    def _evaluate(
        self, batch: SceneBatch, batch_idx: int, stage: str, with_rollout: bool
    ) -> dict[str, Any]:
        log_evaluation_loss(self, batch, stage, losses.evaluation_loss(self.net, batch))
        if not with_rollout:
            return {}
        result = self.simulate(
            batch, self.hparams.num_eval_rollouts, self.hparams.rollout_seed + batch_idx
        )
        self.scores.update(self, batch, result, stage)
        return {"rollout": result}

    def validation_step(self, batch: SceneBatch, batch_idx: int) -> dict[str, Any]:
        return self._evaluate(batch, batch_idx, "val", batch_idx < self.hparams.val_rollout_batches)

    def test_step(self, batch: SceneBatch, batch_idx: int) -> dict[str, Any]:
        return self._evaluate(batch, batch_idx, "test", True)

    def on_validation_epoch_end(self) -> None:
        self.scores.log_epoch(self, "val")

    def on_test_epoch_end(self) -> None:
        self.scores.log_epoch(self, "test")

    @property
    def per_scenario(self) -> dict[str, list[dict[str, Any]]]:
        """Per-scenario scores of the last realism epoch of each stage (``per_scenario.csv``)."""
        return self.scores.per_scenario

    # --- optimisation ------------------------------------------------------------------------
    def configure_optimizers(self) -> dict[str, Any]:
        """Weight decay on matrices and embeddings only (``p.dim() >= 2``), nanoGPT style."""
        params = [p for p in self.net.parameters() if p.requires_grad]
        decay = [p for p in params if p.dim() >= 2]
        no_decay = [p for p in params if p.dim() < 2]
        assert len(decay) + len(no_decay) == len(params), (
            "every parameter must be in exactly one group"
        )
        optimizer = self.optimizer_factory(
            params=[{"params": decay}, {"params": no_decay, "weight_decay": 0.0}]
        )
        if self.scheduler_factory is None:
            return {"optimizer": optimizer}
        total = self.trainer.estimated_stepping_batches
        if total == float("inf"):
            raise ConfigValueError("the LR schedule needs a finite length: set trainer.max_steps")
        scheduler = self.scheduler_factory(
            optimizer, **schedule_kwargs(self.scheduler_factory, int(total))
        )
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": "step"},
        }

    def on_train_start(self) -> None:
        """Extend a restored step schedule to this run's length (resume, larger ``max_steps``):
        from the restored step on, the learning rate is the one a run planned with the new
        ``max_steps`` would have had (:func:`~drope_traj.model.schedule.extended_schedule`)."""
        if self.scheduler_factory is None or not self.trainer.lr_scheduler_configs:
            return
        total = int(self.trainer.estimated_stepping_batches)
        config = self.trainer.lr_scheduler_configs[0]
        old = config.scheduler
        new = extended_schedule(old, self.scheduler_factory, total)
        if new is None:
            return
        config.scheduler = new
        done = int(old.last_epoch)
        log.info(
            "resumed at step %d with a schedule of %d steps (the checkpoint's had %d): "
            "rebuilt it for %d steps and continued at step %d, lr %s",
            done,
            total,
            old.total_steps,
            total,
            done,
            [f"{g['lr']:.3g}" for g in new.optimizer.param_groups],
        )
