"""WOSAC metric configs: the official ``SimAgentMetricsConfig`` as JSON data files.

``configs/challenge_2025.json`` and ``configs/challenge_2024.json`` transcribe the official
textprotos (../shared/docs/wosac-metrics.md §4). A config is chosen by name (``"2025"``,
``"challenge_2025"``) or by the path of a JSON file with the same layout, so a user can add a
config without touching code. Every value is validated on load and errors name the key.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CONFIG_DIR = Path(__file__).resolve().parent / "configs"

#: The ten likelihood features, in ``SimAgentMetricsConfig`` field order.
FEATURE_NAMES = (
    "linear_speed",
    "linear_acceleration",
    "angular_speed",
    "angular_acceleration",
    "distance_to_nearest_object",
    "collision_indication",
    "time_to_collision",
    "distance_to_road_edge",
    "offroad_indication",
    "traffic_light_violation",
)
BERNOULLI_FEATURES = ("collision_indication", "offroad_indication", "traffic_light_violation")

#: Buckets of ``SimAgentsBucketedMetrics`` (the paper's Table 2 columns).
BUCKETS = {
    "kinematic_metrics": (
        "linear_speed",
        "linear_acceleration",
        "angular_speed",
        "angular_acceleration",
    ),
    "interactive_metrics": (
        "distance_to_nearest_object",
        "collision_indication",
        "time_to_collision",
    ),
    "map_based_metrics": (
        "distance_to_road_edge",
        "offroad_indication",
        "traffic_light_violation",
    ),
}


@dataclass(frozen=True)
class FeatureConfig:
    """One ``FeatureConfig``: the estimator and the meta-metric weight of a feature.

    Numbers are stored as float32 values, as the official proto holds them.
    """

    name: str
    estimator: str  # "histogram" | "bernoulli"
    weight: float
    pseudocount: float
    min_val: float = -0.5
    max_val: float = 1.5
    num_bins: int = 2
    independent_timesteps: bool = True

    def bin_edges(self) -> np.ndarray:
        """Float32 bin edges exactly as the official estimator builds them (§3.1)."""
        lo, hi = np.float32(self.min_val), np.float32(self.max_val)
        step = np.float32((hi - lo) / np.float32(self.num_bins))
        edges = lo + np.arange(self.num_bins + 1, dtype=np.float32) * step
        edges = edges.astype(np.float32)
        edges[-1] = hi
        return edges


@dataclass(frozen=True)
class MetricsConfig:
    """A whole sim-agents config: one ``FeatureConfig`` per feature of ``FEATURE_NAMES``."""

    name: str
    features: dict[str, FeatureConfig]

    def weight(self, feature: str) -> float:
        return self.features[feature].weight


def _f32(value: float) -> float:
    return float(np.float32(value))


def _parse_feature(name: str, raw: dict, source: str) -> FeatureConfig:
    where = f"{source}: features.{name}"
    if not isinstance(raw, dict):
        raise ValueError(f"{where} must be an object, got {type(raw).__name__}")
    estimator = raw.get("estimator")
    allowed = {
        "histogram": {
            "estimator",
            "min_val",
            "max_val",
            "num_bins",
            "additive_smoothing_pseudocount",
            "independent_timesteps",
            "metametric_weight",
            "aggregate_objects",
        },
        "bernoulli": {"estimator", "additive_smoothing_pseudocount", "metametric_weight"},
    }
    if estimator not in allowed:
        raise ValueError(
            f"{where}.estimator must be 'histogram' or 'bernoulli' (kernel_density is not "
            f"supported), got {estimator!r}"
        )
    unknown = set(raw) - allowed[estimator]
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}")
    if name in BERNOULLI_FEATURES and estimator != "bernoulli":
        raise ValueError(f"{where}.estimator must be 'bernoulli' for an indication feature")
    if name not in BERNOULLI_FEATURES and estimator != "histogram":
        raise ValueError(f"{where}.estimator must be 'histogram' for a continuous feature")
    if raw.get("aggregate_objects", False):
        raise ValueError(f"{where}.aggregate_objects=true is not supported (2024/2025 use false)")
    weight = raw.get("metametric_weight", 0.0)
    pseudocount = raw.get("additive_smoothing_pseudocount", 0.001)
    if not isinstance(weight, (int, float)) or weight < 0:
        raise ValueError(f"{where}.metametric_weight must be a number >= 0, got {weight!r}")
    if not isinstance(pseudocount, (int, float)) or pseudocount <= 0:
        raise ValueError(
            f"{where}.additive_smoothing_pseudocount must be a number > 0, got {pseudocount!r}"
        )
    if estimator == "bernoulli":
        return FeatureConfig(name, "bernoulli", _f32(weight), _f32(pseudocount))
    for key in ("min_val", "max_val", "num_bins"):
        if key not in raw:
            raise ValueError(f"{where}.{key} is required for a histogram")
    lo, hi, bins = raw["min_val"], raw["max_val"], raw["num_bins"]
    if not isinstance(bins, int) or bins < 1:
        raise ValueError(f"{where}.num_bins must be an integer >= 1, got {bins!r}")
    if not (isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and lo < hi):
        raise ValueError(f"{where}: min_val must be < max_val, got {lo!r}, {hi!r}")
    independent = raw.get("independent_timesteps", False)
    if not isinstance(independent, bool):
        raise ValueError(f"{where}.independent_timesteps must be a bool, got {independent!r}")
    return FeatureConfig(
        name, "histogram", _f32(weight), _f32(pseudocount), _f32(lo), _f32(hi), bins, independent
    )


def load_config(config: str | Path = "2025") -> MetricsConfig:
    """Load a config by short name (``"2025"``, ``"2024"``), full name or JSON path.

    Raises:
        ValueError: unknown name, unreadable file, or a bad key (the message names it).
    """
    text = str(config)
    path = Path(text)
    if not path.suffix:
        short = text if text.startswith("challenge_") else f"challenge_{text}"
        path = CONFIG_DIR / f"{short}.json"
        if not path.is_file():
            known = sorted(p.stem for p in CONFIG_DIR.glob("*.json"))
            raise ValueError(f"unknown WOSAC config {text!r}; known: {known} or a JSON path")
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read WOSAC config {path}: {err}") from err
    features = raw.get("features") if isinstance(raw, dict) else None
    if not isinstance(features, dict):
        raise ValueError(f"{path}: top-level key 'features' (an object) is missing")
    missing = [f for f in FEATURE_NAMES if f not in features]
    extra = sorted(set(features) - set(FEATURE_NAMES))
    if missing or extra:
        raise ValueError(f"{path}: features missing {missing}, unknown {extra}")
    parsed = {name: _parse_feature(name, features[name], str(path)) for name in FEATURE_NAMES}
    total = sum(f.weight for f in parsed.values())
    if not np.isclose(total, 1.0, atol=1e-5):
        raise ValueError(f"{path}: metametric weights must sum to 1, got {total:.6f}")
    return MetricsConfig(name=str(raw.get("name", path.stem)), features=parsed)
