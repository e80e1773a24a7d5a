"""Waymo Sim Agents (WOSAC) realism scores of one scenario: features -> likelihoods -> fields.

``score_scenario`` returns every field of Waymo's ``SimAgentMetrics`` for one scenario;
``bucket_scores`` turns (dataset-mean) fields into the ``SimAgentsBucketedMetrics`` groups
(kinematic, interactive, map-based) that the paper's Table 2 reports. The torchmetrics class
``SimAgentsRealism`` (``realism.py``) accumulates these over scenarios. This module does not
import torchmetrics, so the ``drope-wosac`` CLI starts faster.

Matches ``waymo-open-dataset`` 1.6.7 with ``challenge_2025_sim_agents_config`` on the public
test pair to within float32 rounding; the spec is ../shared/docs/wosac-metrics.md.

Known, deliberate differences from the official code:

* Box-to-box signed distances are computed exactly from relative centre offsets instead of
  from a float32 octagon at absolute coordinates; per-step distances then differ by about
  1e-3 m. On the public pair ``distance_to_nearest_object_likelihood`` differs by -2.7e-5 and
  the meta-metric by -2.7e-6; every other field agrees to better than 2e-7.
* A scenario without road edges gets -1e10 (never off-road) as its road-edge distance.
* Only histogram and Bernoulli estimators with ``aggregate_objects: false`` are implemented
  (all that the 2024/2025 configs use).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from drope_traj.core.geometry import box_corners
from drope_traj.core.layout import WOMD_CURRENT_INDEX, WOMD_DT
from drope_traj.metrics import features as F
from drope_traj.metrics.config import BUCKETS, FEATURE_NAMES, MetricsConfig, load_config
from drope_traj.metrics.estimators import (
    bernoulli_log_likelihood,
    histogram_log_likelihood,
    masked_likelihood,
)
from drope_traj.metrics.keys import METRIC_FIELDS
from drope_traj.metrics.scene import Scenes, build_scenes
from drope_traj.womd.arrays import ObjectType, ScenarioArrays
from drope_traj.womd.rollouts import NUM_ROLLOUTS, ScenarioRolloutArrays

log = logging.getLogger(__name__)


@dataclass
class ScenarioMaps:
    """Map structures of one scenario, built once and reused for every scene."""

    road_edges: F.RoadEdgeMap
    traffic_lights: F.TrafficLightMap

    @staticmethod
    def from_scenario(scenario: ScenarioArrays, device: torch.device | str) -> ScenarioMaps:
        return ScenarioMaps(
            F.RoadEdgeMap.from_scenario(scenario, device),
            F.TrafficLightMap.from_scenario(scenario, device),
        )


@dataclass
class SceneFeatures:
    """Per-step features of every scene, cut to the simulated steps 11..90.

    Shapes: ``[N, E, 80]`` each (scene 0 = log).
    """

    linear_speed: Tensor
    linear_acceleration: Tensor
    angular_speed: Tensor
    angular_acceleration: Tensor
    distance_to_nearest_object: Tensor
    time_to_collision: Tensor
    distance_to_road_edge: Tensor
    traffic_light_violation: Tensor


def compute_features(scenes: Scenes, maps: ScenarioMaps) -> SceneFeatures:
    """All per-step features of the log scene and the sim scenes at once (§2)."""
    ev = scenes.eval_index
    fut = slice(WOMD_CURRENT_INDEX + 1, None)
    kin = F.kinematic_features(
        scenes.x[:, ev], scenes.y[:, ev], scenes.z[:, ev], scenes.heading[:, ev], WOMD_DT
    )  # [N, E, T]
    x, y, h, valid = (
        scenes.x[..., fut],
        scenes.y[..., fut],
        scenes.heading[..., fut],
        scenes.valid[..., fut],
    )
    length, width = scenes.length[:, fut], scenes.width[:, fut]  # [S, 80]
    offsets = F.pair_offsets(x, y, ev)  # [N, E, S, 80] each, shared by the two features
    dist = F.distance_to_nearest_object(x, y, h, length, width, valid, ev, offsets)
    speed = F.speed_2d(scenes.x, scenes.y, WOMD_DT)[..., fut]  # [N, S, 80]
    ttc = F.time_to_collision(x, y, h, length, width, speed, valid, ev, offsets)
    del offsets
    cx, cy = box_corners(x[:, ev], y[:, ev], h[:, ev], length[ev], width[ev])  # [N, E, 80, 4]
    bottom = scenes.z[:, ev, fut] - scenes.height[ev, fut] / 2  # [N, E, 80]
    road = F.distance_to_road_edge(
        cx, cy, bottom.unsqueeze(-1).expand_as(cx), valid[:, ev], maps.road_edges
    )
    c = WOMD_CURRENT_INDEX
    red_light = F.traffic_light_violation(
        scenes.x[:, ev, c:], scenes.y[:, ev, c:], scenes.valid[:, ev, c:], maps.traffic_lights, c
    )
    return SceneFeatures(
        linear_speed=kin.linear_speed[..., fut],
        linear_acceleration=kin.linear_acceleration[..., fut],
        angular_speed=kin.angular_speed[..., fut],
        angular_acceleration=kin.angular_acceleration[..., fut],
        distance_to_nearest_object=dist,
        time_to_collision=ttc,
        distance_to_road_edge=road,
        traffic_light_violation=red_light,
    )


def _neighbour_mask(mask: Tensor) -> Tensor:
    """``m[t-1] & m[t+1]`` along the last axis with both end columns False. ``[E, T]``."""
    out = torch.zeros_like(mask)
    out[:, 1:-1] = mask[:, :-2] & mask[:, 2:]
    return out


def displacement_errors(scenes: Scenes) -> Tensor:
    """3D ADE of every (rollout, scored object) over all 91 steps, history in the denominator.

    Shapes: returns ``[R, E]``.
    """
    ev = scenes.eval_index
    pos = torch.stack([scenes.x[:, ev], scenes.y[:, ev], scenes.z[:, ev]], dim=-1)  # [N, E, T, 3]
    err = torch.linalg.vector_norm(pos[1:] - pos[:1], dim=-1)  # [R, E, T]
    valid = scenes.valid[0, ev]  # [E, T]
    err = torch.where(valid, err, torch.zeros_like(err))
    return err.sum(dim=-1) / valid.sum(dim=-1)


def score_features(
    feats: SceneFeatures, scenes: Scenes, config: MetricsConfig, ade: Tensor
) -> Tensor:
    """Likelihoods, meta-metric, ADE and rates from the per-step features (§3).

    Shapes: returns ``[len(METRIC_FIELDS)]`` float64.
    """
    mask = scenes.eval_mask  # [E, 80]
    is_vehicle = scenes.object_type[scenes.eval_index] == ObjectType.VEHICLE  # [E]
    speed_mask = _neighbour_mask(mask)
    masks = {
        "linear_speed": speed_mask,
        "angular_speed": speed_mask,
        "linear_acceleration": _neighbour_mask(speed_mask),
        "angular_acceleration": _neighbour_mask(speed_mask),
        "distance_to_nearest_object": mask,
        "distance_to_road_edge": mask,
        "time_to_collision": mask & is_vehicle[:, None],
    }
    likelihood: dict[str, Tensor] = {}
    for name, m in masks.items():
        values = getattr(feats, name)  # [N, E, 80]
        ll = histogram_log_likelihood(values[1:], values[0], config.features[name])
        likelihood[name] = masked_likelihood(ll, m)
    collided = ((feats.distance_to_nearest_object < 0) & mask).any(dim=-1)  # [N, E]
    offroad = ((feats.distance_to_road_edge > 0) & mask).any(dim=-1)
    ran_red = (feats.traffic_light_violation & mask).any(dim=-1)
    indications = {
        "collision_indication": collided,
        "offroad_indication": offroad,
        "traffic_light_violation": ran_red & is_vehicle,
    }
    for name, ind in indications.items():
        ll = bernoulli_log_likelihood(ind[1:], ind[0], config.features[name])
        likelihood[name] = torch.exp(ll.to(torch.float64).mean())
    meta = sum(config.weight(n) * likelihood[n].to(torch.float32).double() for n in FEATURE_NAMES)
    values = [
        meta,
        ade.double().mean(),
        ade.double().mean(dim=1).min(),
        *(likelihood[n].double() for n in FEATURE_NAMES),
        collided[1:].double().mean(),
        offroad[1:].double().mean(),
        ran_red[1:].double().mean(),
    ]
    return torch.stack([v.to(torch.float64).reshape(()) for v in values])


def score_scenes(scenes: Scenes, maps: ScenarioMaps, config: MetricsConfig) -> Tensor:
    """Every ``SimAgentMetrics`` field of one scenario. Returns ``[len(METRIC_FIELDS)]``."""
    feats = compute_features(scenes, maps)
    return score_features(feats, scenes, config, displacement_errors(scenes))


def score_scenario(
    scenario: ScenarioArrays,
    rollouts: ScenarioRolloutArrays,
    config: str | Path | MetricsConfig = "2025",
    num_rollouts: int | None = NUM_ROLLOUTS,
    device: torch.device | str = "cpu",
) -> dict[str, float]:
    """Every ``SimAgentMetrics`` field of one scenario, as Python floats.

    Args:
        scenario: the logged scenario (with its future).
        rollouts: the simulated futures of that scenario.
        config: ``"2025"``, ``"2024"``, a JSON path, or a loaded ``MetricsConfig``.
        num_rollouts: required rollout count; ``None`` accepts any count.
        device: where to compute.

    Raises:
        ValueError: the rollouts do not fit the scenario (see ``scene.check_rollouts``).
    """
    cfg = config if isinstance(config, MetricsConfig) else load_config(config)
    scenes = build_scenes(scenario, rollouts, num_rollouts, device)
    maps = ScenarioMaps.from_scenario(scenario, device)
    values = score_scenes(scenes, maps, cfg)
    return dict(zip(METRIC_FIELDS, values.tolist(), strict=True))


def bucket_weights(config: MetricsConfig) -> dict[str, dict[str, float]]:
    """Per bucket, the metametric weight of each member feature.

    Raises:
        ValueError: a bucket whose weights sum to zero (the official aggregation refuses it too).
    """
    out = {}
    for bucket, names in BUCKETS.items():
        weights = {n: config.weight(n) for n in names}
        if sum(weights.values()) == 0:
            raise ValueError(
                f"config {config.name!r}: the weights of bucket {bucket} ({', '.join(names)}) "
                "sum to zero"
            )
        out[bucket] = weights
    return out


def bucket_scores(values: dict, config: MetricsConfig) -> dict:
    """Weight-normalised averages of the likelihoods in each bucket (SimAgentsBucketedMetrics).

    ``values`` maps ``SimAgentMetrics`` field names to floats or tensors; returns the same kind.

    Raises:
        ValueError: a bucket whose weights sum to zero (the official aggregation refuses it too).
    """
    out = {}
    for bucket, weights in bucket_weights(config).items():
        total = sum(weights.values())
        out[bucket] = sum(w * values[f"{n}_likelihood"] for n, w in weights.items()) / total
    return out
