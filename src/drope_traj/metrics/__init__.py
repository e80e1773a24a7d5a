"""drope_traj.metrics: WOSAC realism metrics (torchmetrics) and minADE.

Public API:

* ``SimAgentsRealism(config="2025", num_rollouts=32)``: ``update(scenarios, rollouts)``,
  ``compute() -> dict[str, Tensor]`` with every ``SimAgentMetrics`` field and the three
  ``SimAgentsBucketedMetrics`` groups.
* ``score_scenario(scenario, rollouts, config="2025") -> dict[str, float]``: one scenario.
* ``MinADE``: per-agent minADE over rollouts.
* ``load_config``, ``METRIC_FIELDS``, ``BUCKET_FIELDS``.
"""

from drope_traj.metrics.config import MetricsConfig, load_config
from drope_traj.metrics.min_ade import MinADE
from drope_traj.metrics.realism import (
    BUCKET_FIELDS,
    METRIC_FIELDS,
    SimAgentsRealism,
    bucket_scores,
    score_scenario,
)

__all__ = [
    "BUCKET_FIELDS",
    "METRIC_FIELDS",
    "MetricsConfig",
    "MinADE",
    "SimAgentsRealism",
    "bucket_scores",
    "load_config",
    "score_scenario",
]
