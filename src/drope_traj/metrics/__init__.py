"""drope_traj.metrics: WOSAC realism metrics (torchmetrics) and minADE.

Public API:

* ``SimAgentsRealism(config="2025", num_rollouts=32)``: ``update(scenarios, rollouts)``,
  ``compute() -> dict[str, Tensor]`` with every ``SimAgentMetrics`` field and the three
  ``SimAgentsBucketedMetrics`` groups.
* ``score_scenario(scenario, rollouts, config="2025") -> dict[str, float]``: one scenario.
* ``MinADE``: per-agent minADE over rollouts.
* ``load_config``, ``METRIC_FIELDS``, ``BUCKET_FIELDS``, ``bucket_scores``.

The torchmetrics classes are imported lazily, so functional users (the ``drope-wosac`` CLI)
do not pay torchmetrics' import time.
"""

from __future__ import annotations

import importlib

from drope_traj.metrics.config import MetricsConfig, load_config
from drope_traj.metrics.keys import BUCKET_FIELDS, METRIC_FIELDS
from drope_traj.metrics.scoring import bucket_scores, score_scenario

_LAZY = {"SimAgentsRealism": "drope_traj.metrics.realism", "MinADE": "drope_traj.metrics.min_ade"}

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


def __getattr__(name: str) -> object:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'drope_traj.metrics' has no attribute {name!r}")
