"""What validation and test score and log: the policy's closed-loop rollouts beside two references.

:class:`~drope_traj.model.module.DRoPETrajModule` rolls out a batch and hands it to
:class:`RolloutScores`, which scores the model on the agents the log scores, and on the same
agents two references whose scores depend on no weight: constant velocity (the floor, so that a
dashboard always shows whether the model has learnt anything) and the logged future (the
ceiling). Per stage (``val``, ``test``) it logs

- per-agent minADE at 2 Hz, best rollout per agent (``<stage>/agent_minADE``,
  ``<stage>/cv_agent_minADE``);
- the lateral drift of moving scored vehicles from their lane and from the lane of their own
  logged position, at a few horizons (``<stage>/[cv/|log/]lane_offset_<h>s``,
  ``<stage>/[cv/|log/]own_lane_offset_<h>s``);
- with a WOSAC realism metric, its scores (``<stage>/...``, ``<stage>/cv/...``,
  ``<stage>/log/...``), WOSAC's own minADE (``<stage>/wosac_minADE``), the gap the model closes
  between the references (``<stage>/gap_closed/...``, :mod:`drope_traj.metrics.reference`) and
  one row per scenario (``drope-eval``'s ``per_scenario.csv``, for spreads and paired tests).

Shapes: B scenes, A agents, S future steps, R rollouts.
"""

from __future__ import annotations

import copy
import hashlib
import math
from typing import Any

import torch
from lightning import LightningModule
from torch import nn

from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_STEPS
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.metrics import MinADE, bucket_scores
from drope_traj.metrics.keys import METRIC_FIELDS, PER_SCENARIO_FIELDS
from drope_traj.metrics.reference import ScoreCache, gap_closed_table
from drope_traj.model.baselines import constant_velocity
from drope_traj.model.conversion import logged_scenarios, to_scenario_rollouts
from drope_traj.model.inputs import map_inputs
from drope_traj.model.lane_offset import LaneOffset, OwnLaneOffset, drifting_candidates
from drope_traj.model.rollout import RolloutResult
from drope_traj.nn.map_anchor import MapPoints
from drope_traj.womd.rollouts import logged_rollouts

#: The logged steps a rollout predicts: those after the current one.
FUTURE = slice(TOKEN_CURRENT_STEP + 1, TOKEN_NUM_STEPS)
#: The evaluation stages, each with metrics of its own.
STAGES = ("val", "test")


def log_evaluation_loss(
    module: LightningModule,
    batch: SceneBatch,
    stage: str,
    loss: tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, int] | None],
) -> None:
    """``<stage>/loss``, ``<stage>/acc`` and ``<stage>/moving_loss`` of the teacher-forced
    ``loss`` (:func:`drope_traj.model.losses.evaluation_loss`), logged on every batch."""
    ce, acc, moving = loss
    module.log_dict(
        {f"{stage}/loss": ce, f"{stage}/acc": acc}, batch_size=batch.batch_size, sync_dist=True
    )
    if moving is not None:  # weighted by their token count, not by the batch's scenes
        module.log(f"{stage}/moving_loss", moving[0], batch_size=int(moving[1]), sync_dist=True)


def realism_values(
    stage: str, model: dict[str, float], cv: dict[str, float], logged: dict[str, float]
) -> dict[str, float]:
    """The logged realism keys of one epoch: the model's scores (and WOSAC's minADE under its own
    name), the references' under ``cv/`` and ``log/``, and the gap closed between them."""
    values = {f"{stage}/{k}": v for k, v in model.items()}
    values[f"{stage}/wosac_minADE"] = model["min_average_displacement_error"]
    values.update({f"{stage}/cv/{k}": v for k, v in cv.items()})
    values.update({f"{stage}/log/{k}": v for k, v in logged.items()})
    values.update(
        {f"{stage}/gap_closed/{k}": v for k, v in gap_closed_table(model, cv, logged).items()}
    )
    return values


def per_scenario_rows(realism: nn.Module, cv: nn.Module, logged: nn.Module) -> list[dict[str, Any]]:
    """One row per scored scenario: the model's, constant velocity's (``cv_``) and the log's
    (``log_``) scores (meta-metric, WOSAC minADE, collision / off-road rates, the three buckets),
    for spreads and paired tests."""
    ids, model = realism.per_scenario()
    columns = {name: i for i, name in enumerate(METRIC_FIELDS)}
    tables = {"": model, "cv_": cv.per_scenario()[1], "log_": logged.per_scenario()[1]}
    columns_of = {
        prefix: {
            **{name: scores[:, columns[name]] for name in PER_SCENARIO_FIELDS},
            **bucket_scores({name: scores[:, i] for name, i in columns.items()}, realism.config),
        }
        for prefix, scores in tables.items()
    }
    rows = []
    for n, scenario_id in enumerate(ids):
        row: dict[str, Any] = {"scenario_id": scenario_id}
        for prefix, values in columns_of.items():
            row.update({prefix + name: float(v[n]) for name, v in values.items()})
        rows.append(row)
    return rows


def _per_stage(metric: type[nn.Module], names: tuple[str, ...]) -> nn.ModuleDict:
    """One ``metric`` per stage and rollout source, keyed ``<stage>_<name>``."""
    return nn.ModuleDict({f"{s}_{k}": metric() for s in STAGES for k in names})


class RolloutScores(nn.Module):
    """The metrics of the rolled-out evaluation batches, per stage: updated per batch
    (:meth:`update`), logged and reset at the end of each epoch (:meth:`log_epoch`).

    Args:
        action_space: the vocabulary the rollouts' actions index (it names the cached constant
            velocity scores, which depend on it).
        num_rollouts: R rollouts per scene, as many as the references are repeated for realism.
        realism: optional WOSAC realism metric of the model's rollouts; two copies score the
            references on the same scenes. None = minADE and lane offsets only.
        reference_cache: JSON file caching the references' per-scenario scores (they are
            deterministic); None keeps them in memory for this run.
    """

    def __init__(
        self,
        action_space: ActionSpace,
        num_rollouts: int,
        realism: nn.Module | None,
        reference_cache: str | None,
    ) -> None:
        super().__init__()
        self.action_space, self.num_rollouts = action_space, num_rollouts
        self.realism = realism
        # Floor and ceiling on the same scenes; their scores depend on no weight.
        self.realism_cv = copy.deepcopy(realism) if realism is not None else None
        self.realism_log = copy.deepcopy(realism) if realism is not None else None
        self.reference_cache = ScoreCache(reference_cache)
        space_id = hashlib.sha1(repr(action_space).encode()).hexdigest()[:12]
        self.cv_tag = f"cv-{space_id}"
        self.min_ade = _per_stage(MinADE, ("model", "cv"))
        #: Lateral drift from the lane of moving scored vehicles: the model, CV and the log.
        self.lane_offset = _per_stage(LaneOffset, ("model", "cv", "log"))
        #: Distance from the lane of the agent's own logged position: does not saturate.
        self.own_lane_offset = _per_stage(OwnLaneOffset, ("model", "cv", "log"))
        #: Per-scenario scores of the last realism epoch of each stage (:func:`per_scenario_rows`).
        self.per_scenario: dict[str, list[dict[str, Any]]] = {}

    def update(
        self, module: LightningModule, batch: SceneBatch, result: RolloutResult, stage: str
    ) -> None:
        """Score the rollouts ``result`` of ``batch`` and constant velocity's on the same agents;
        the minADE metrics are logged through ``module`` (Lightning computes them per epoch)."""
        cv = constant_velocity(batch, self.action_space)
        target, valid = (
            batch.agent_log_pos[:, :, FUTURE],
            batch.agent_valid[:, :, FUTURE],
        )  # [B, A, S, 2], [B, A, S]
        scored = batch.agent_eval_mask & result.sim_mask  # [B, A]
        for name, res in (("model", result), ("cv", cv)):
            metric = self.min_ade[f"{stage}_{name}"]
            metric.update(res.pos, target, valid, scored)
            key = f"{stage}/agent_minADE" if name == "model" else f"{stage}/cv_agent_minADE"
            module.log(key, metric, batch_size=batch.batch_size)
        self._update_lane_offsets(batch, result, cv, stage, target, valid)
        if self.realism is not None:
            self._update_realism(batch, result, cv)

    def _update_lane_offsets(
        self,
        batch: SceneBatch,
        result: RolloutResult,
        cv: RolloutResult,
        stage: str,
        target: torch.Tensor,
        valid: torch.Tensor,
    ) -> None:
        """Both lane offsets of the model, constant velocity and the log (``target [B, A, S, 2]``
        where ``valid [B, A, S]``) on the moving scored vehicles that could drift."""
        drifting = drifting_candidates(batch) & result.sim_mask  # [B, A]
        lanes = MapPoints.from_map_inputs(map_inputs(batch))
        for name, res in (("model", result), ("cv", cv)):
            self.lane_offset[f"{stage}_{name}"].update(
                res.state[..., :2], res.state[..., 2], drifting, lanes
            )
        log_heading = batch.agent_log_heading[:, :, FUTURE]  # [B, A, S]
        self.lane_offset[f"{stage}_log"].update(
            target[:, None], log_heading[:, None], drifting, lanes, valid
        )
        for name, pos in (("model", result.pos), ("cv", cv.pos), ("log", target[:, None])):
            self.own_lane_offset[f"{stage}_{name}"].update(
                pos, drifting, lanes, batch.map_feature, target, log_heading, valid
            )

    def _update_realism(self, batch: SceneBatch, result: RolloutResult, cv: RolloutResult) -> None:
        """The realism of the model's rollouts and of both references, as many of each (the one
        constant-velocity rollout and the logged future repeated) on the logged scenarios."""
        scenarios = logged_scenarios(batch)
        r, space = self.num_rollouts, self.action_space
        self.realism.update(scenarios, to_scenario_rollouts(batch, result, space))
        cv_rollouts = [ro.repeat(r) for ro in to_scenario_rollouts(batch, cv, space)]
        self.realism_cv.update(scenarios, cv_rollouts, self.reference_cache, self.cv_tag)
        logged = [logged_rollouts(sc, r) for sc in scenarios]
        self.realism_log.update(scenarios, logged, self.reference_cache, "log")

    def log_epoch(self, module: LightningModule, stage: str) -> None:
        """Log ``stage``'s realism and lane offsets through ``module`` and reset them."""
        self._log_realism(module, stage)
        self._log_lane_offsets(module, stage)

    def _log_realism(self, module: LightningModule, stage: str) -> None:
        """The realism keys (:func:`realism_values`) and rows of an epoch that updated them; the
        reference cache is written on rank zero."""
        if self.realism is None or not self.realism.update_count:
            return
        model = {k: float(v) for k, v in self.realism.compute().items()}
        cv = {k: float(v) for k, v in self.realism_cv.compute().items()}
        logged = {k: float(v) for k, v in self.realism_log.compute().items()}
        module.log_dict(realism_values(stage, model, cv, logged), sync_dist=False)
        self.per_scenario[stage] = per_scenario_rows(
            self.realism, self.realism_cv, self.realism_log
        )
        for metric in (self.realism, self.realism_cv, self.realism_log):
            metric.reset()
        if module.trainer.is_global_zero:
            self.reference_cache.flush()

    def _log_lane_offsets(self, module: LightningModule, stage: str) -> None:
        """``<stage>/lane_offset_<h>s`` and ``<stage>/own_lane_offset_<h>s`` for the model,
        ``/cv/`` and ``/log/`` (metres)."""
        values = {}
        for key, metrics in (
            ("lane_offset", self.lane_offset),
            ("own_lane_offset", self.own_lane_offset),
        ):
            for name, prefix in (("model", ""), ("cv", "cv/"), ("log", "log/")):
                metric = metrics[f"{stage}_{name}"]
                if metric.update_count:  # as for realism: only epochs with rollouts
                    curve = metric.compute()  # synced; NaN at a step no agent reached
                    for h, v in metric.at_horizons(curve).items():
                        if math.isfinite(v):
                            values[f"{stage}/{prefix}{key}_{h}"] = v
                metric.reset()
        if values:
            module.log_dict(values, sync_dist=False)
