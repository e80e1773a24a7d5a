"""The names of the realism scores: one home for every list of them.

``drope-eval``'s tables, ``per_scenario.csv``, the gap-closed values, ``drope-wosac``'s JSON and
the paper's statistics (``drope_traj.analysis``) all name the scores from here, so a list cannot
drift from the order the scorer computes them in.
"""

from __future__ import annotations

from drope_traj.metrics.config import BUCKETS, FEATURE_NAMES

META = "metametric"
MIN_ADE = "min_average_displacement_error"
COLLISION_RATE = "simulated_collision_rate"
OFFROAD_RATE = "simulated_offroad_rate"
RED_LIGHT_RATE = "simulated_traffic_light_violation_rate"

#: The three buckets of ``SimAgentsBucketedMetrics`` (the paper's Table 2 columns).
BUCKET_FIELDS = tuple(BUCKETS)
#: ``SimAgentMetrics`` fields, in the order of the official JSON output (and of the scorer's rows).
METRIC_FIELDS = (
    META,
    "average_displacement_error",
    MIN_ADE,
    *(f"{name}_likelihood" for name in FEATURE_NAMES),
    COLLISION_RATE,
    OFFROAD_RATE,
    RED_LIGHT_RATE,
)
#: WOSAC fields of the per-scenario table that ``drope-eval`` writes (``per_scenario.csv``),
#: before the buckets.
PER_SCENARIO_FIELDS = (META, MIN_ADE, COLLISION_RATE, OFFROAD_RATE)
#: Reference rollouts, in the order they are reported: constant velocity (floor), the log.
REFERENCES = ("cv", "log")
#: Realism fields that get a gap-closed value: the meta-metric, the buckets, the rates, minADE.
GAP_FIELDS = (META, *BUCKET_FIELDS, COLLISION_RATE, OFFROAD_RATE, MIN_ADE)

__all__ = [
    "BUCKET_FIELDS",
    "COLLISION_RATE",
    "GAP_FIELDS",
    "META",
    "METRIC_FIELDS",
    "MIN_ADE",
    "OFFROAD_RATE",
    "PER_SCENARIO_FIELDS",
    "RED_LIGHT_RATE",
    "REFERENCES",
]
