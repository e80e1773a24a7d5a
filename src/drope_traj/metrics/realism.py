"""``SimAgentsRealism``: the WOSAC realism metrics as a torchmetrics ``Metric``.

Each ``update`` scores whole scenarios with ``scoring.score_scenes`` and adds their
``SimAgentMetrics`` fields to sum states; ``compute`` returns the dataset means (the official
aggregation is a plain mean over scenarios) plus the ``SimAgentsBucketedMetrics`` groups.

Matches ``waymo-open-dataset`` 1.6.7 with ``challenge_2025_sim_agents_config`` on the public
test pair to within float32 rounding; the spec is ../shared/docs/wosac-metrics.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor
from torchmetrics import Metric

from drope_traj.metrics.config import load_config
from drope_traj.metrics.keys import METRIC_FIELDS
from drope_traj.metrics.reference import ScoreCache
from drope_traj.metrics.scene import build_scenes
from drope_traj.metrics.scoring import (
    ScenarioMaps,
    bucket_scores,
    bucket_weights,
    score_scenes,
)
from drope_traj.womd.arrays import ScenarioArrays
from drope_traj.womd.rollouts import NUM_ROLLOUTS, ScenarioRolloutArrays

__all__ = ["SimAgentsRealism"]


class SimAgentsRealism(Metric):
    """WOSAC realism meta-metric and all its components, averaged over scenarios.

    ``update`` scores each scenario in full (all rollouts, all scored objects) and adds its
    ``SimAgentMetrics`` fields to sum states, so a DDP ``sum`` reduction gives the exact
    dataset mean. Scenarios with an undefined likelihood (an empty mask, e.g. no scored
    vehicle for time-to-collision) contribute NaN, as in the official aggregation.

    Args:
        config: ``"2025"`` (default), ``"2024"``, or the path of a JSON config.
        num_rollouts: rollouts required per scenario (32 for the challenge); fewer gives a
            faster, noisier estimate for validation during training.

    Example::

        metric = SimAgentsRealism(num_rollouts=8)
        metric.update([scenario], [rollouts])
        metric.compute()["metametric"]
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    metric_sum: Tensor
    num_scenarios: Tensor
    scenario_scores: list[Tensor]

    def __init__(self, config: str | Path = "2025", num_rollouts: int = NUM_ROLLOUTS) -> None:
        super().__init__()
        if not isinstance(num_rollouts, int) or num_rollouts < 1:
            raise ValueError(f"Expected `num_rollouts` to be an int >= 1, got {num_rollouts!r}")
        self.config = load_config(config)
        bucket_weights(self.config)  # fail at construction, not in compute()
        self.num_rollouts = num_rollouts
        self.add_state(
            "metric_sum",
            default=torch.zeros(len(METRIC_FIELDS), dtype=torch.float64),
            dist_reduce_fx="sum",
        )
        self.add_state(
            "num_scenarios", default=torch.tensor(0, dtype=torch.int64), dist_reduce_fx="sum"
        )
        # Every scenario's fields, for spreads and paired tests (:meth:`per_scenario`).
        self.add_state("scenario_scores", default=[], dist_reduce_fx="cat")
        self.scenario_ids: list[str] = []

    def score(self, scenario: ScenarioArrays, rollouts: ScenarioRolloutArrays) -> Tensor:
        """Score one scenario on this metric's device without updating the states. ``[F]``."""
        scenes = build_scenes(scenario, rollouts, self.num_rollouts, self.device)
        maps = ScenarioMaps.from_scenario(scenario, self.device)
        return score_scenes(scenes, maps, self.config)

    def cache_key(self, tag: str, scenario_id: str) -> str:
        """Key of one scenario's scores in a :class:`~drope_traj.metrics.reference.ScoreCache`."""
        return f"{tag}|{self.config.name}|R{self.num_rollouts}|{scenario_id}"

    def update(
        self,
        scenarios: Sequence[ScenarioArrays],
        rollouts: Sequence[ScenarioRolloutArrays],
        cache: ScoreCache | None = None,
        cache_tag: str = "",
    ) -> None:
        """Add scenarios, pairing each with the rollouts of the same ``scenario_id``.

        With a ``cache``, a scenario whose scores are stored under ``cache_tag`` is not scored
        again: only for deterministic rollouts (the constant-velocity and log references), where
        the tag names what made them.

        Raises:
            ValueError: duplicate ids, scenarios without rollouts, rollouts without a scenario,
                or rollouts that do not fit their scenario. Nothing is added then.
        """
        by_id: dict[str, ScenarioRolloutArrays] = {}
        for ro in rollouts:
            if ro.scenario_id in by_id:
                raise ValueError(f"two rollout sets for scenario {ro.scenario_id!r}")
            by_id[ro.scenario_id] = ro
        seen: set[str] = set()
        for sc in scenarios:
            if sc.scenario_id in seen:
                raise ValueError(f"scenario {sc.scenario_id!r} is given twice")
            seen.add(sc.scenario_id)
        missing = sorted(seen - set(by_id))
        extra = sorted(set(by_id) - seen)
        if missing or extra:
            raise ValueError(
                f"rollouts do not match the scenarios: no rollouts for scenarios {missing}; "
                f"rollouts for unknown scenarios {extra}"
            )
        scores = []
        for sc in scenarios:
            key = self.cache_key(cache_tag, sc.scenario_id)
            value = cache.get(key) if cache is not None else None
            if value is None:
                value = self.score(sc, by_id[sc.scenario_id])
                if cache is not None:
                    cache.put(key, value)
            scores.append(value.to(self.metric_sum))
        if scores:
            stacked = torch.stack(scores)  # [N, F]
            self.metric_sum += stacked.sum(dim=0)
            self.num_scenarios += len(scores)
            self.scenario_scores.append(stacked)
            self.scenario_ids.extend(sc.scenario_id for sc in scenarios)

    def per_scenario(self) -> tuple[list[str], Tensor]:
        """The ids and ``[N, F]`` fields (``METRIC_FIELDS`` order) of the scenarios this process
        has added since the last reset, in update order (ids are not gathered across processes)."""
        if not self.scenario_scores:
            return [], torch.zeros(0, len(METRIC_FIELDS), dtype=torch.float64)
        scores = self.scenario_scores
        return list(self.scenario_ids), torch.cat(scores) if isinstance(scores, list) else scores

    def reset(self) -> None:
        super().reset()
        self.scenario_ids = []

    def compute(self) -> dict[str, Tensor]:
        """Dataset means of every ``SimAgentMetrics`` field plus the three bucket scores."""
        mean = self.metric_sum / self.num_scenarios
        values = {name: mean[i] for i, name in enumerate(METRIC_FIELDS)}
        values.update(bucket_scores(values, self.config))
        return values
