"""WOSAC metrics on SUMO-generated scenes: pinned values and slow dense references.

Generated maps are centred near the origin, every junction is signalled and scenes hold up to
~200 lanes, which is where the fast paths of ``features.py`` (candidate-only lane search,
start-point bounds of the zero-padding pseudo-segments, pruned pair tensors) differ most from
a dense evaluation. Two kinds of checks:

* ``generated_parity.json`` holds every ``SimAgentMetrics`` field of the 6 scenes of the tiny
  SUMO test dataset (``tests/factories.py``) with 32 ``generated_rollouts`` each, recorded
  with the dense implementation before the speed work (commit ``f81d636``); they must agree
  within 1e-5. Generation is byte-reproducible; if the dataset's bytes differ from the recorded
  hashes (the generator changed), that test skips: re-record with
  ``python -m tests.metrics.test_generated_parity OUT_DIR`` from the repository root after
  checking the features against the references below.
* Per-feature dense references (brute-force lane search over every segment, the dense
  ``[N, E, S, T]`` time-to-collision) on the same scenes with a few rollouts; exact equality.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest
import torch

from drope_traj.bench.wosac import generated_rollouts
from drope_traj.core.geometry import box_corners
from drope_traj.core.layout import WOMD_CURRENT_INDEX, WOMD_DT
from drope_traj.metrics import METRIC_FIELDS, score_scenario
from drope_traj.metrics import features as F
from drope_traj.metrics.scene import build_scenes
from drope_traj.metrics.scoring import ScenarioMaps
from drope_traj.womd.convert import load_scenarios

pytestmark = pytest.mark.sumo

FIXTURE = Path(__file__).with_name("generated_parity.json")
NUM_ROLLOUTS = 32
ROLLOUT_SEED = 0
TOL = 1e-5


def _hashes(dataset: Path) -> dict[str, str]:
    return {
        str(f.relative_to(dataset)): hashlib.sha256(f.read_bytes()).hexdigest()
        for f in sorted(dataset.glob("*/*.tfrecord"))
    }


@pytest.fixture(scope="module")
def generated(tiny_dataset: Path) -> list:
    return list(load_scenarios(sorted(tiny_dataset.glob("*/*.tfrecord"))))


def test_generated_scenes_match_recorded_values(tiny_dataset: Path, generated) -> None:
    recorded = json.loads(FIXTURE.read_text())
    if _hashes(tiny_dataset) != recorded["files"]:
        pytest.skip("the tiny SUMO dataset is not byte-identical to the recorded one; re-record")
    assert {s.scenario_id for s in generated} == set(recorded["scenarios"])
    rates = []
    for scenario in generated:
        rollouts = generated_rollouts(scenario, NUM_ROLLOUTS, ROLLOUT_SEED)
        got = score_scenario(scenario, rollouts)
        want = recorded["scenarios"][scenario.scenario_id]
        assert set(want) == set(METRIC_FIELDS)
        errors = {f: abs(got[f] - want[f]) for f in METRIC_FIELDS}
        assert max(errors.values()) <= TOL, (scenario.scenario_id, errors)
        rates.append(got["simulated_traffic_light_violation_rate"])
    # The rollouts must exercise the red-light feature on these scenes.
    assert sum(r > 0 for r in rates) >= 2


# --------------------------------------------------------------------------------------------
# Dense references (the implementation before the speed work)
# --------------------------------------------------------------------------------------------


def _nearest_lane_brute(tl: F.TrafficLightMap, q: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """Arg-min of the quirky lane score over every searchable segment, smallest order on ties."""
    s, e, order = tl.index.start, tl.index.end, tl.index.order
    out = []
    for lo in range(0, q.shape[0], chunk):
        scores = F._lane_score(q[lo : lo + chunk, None], s[None], e[None])  # [C, G]
        best = scores.amin(dim=1, keepdim=True)
        key = torch.where(scores == best, order[None], torch.iinfo(torch.int64).max)
        out.append(tl.segment_lane[key.argmin(dim=1)])
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.int64)


def _traffic_light_dense(x, y, valid, tl: F.TrafficLightMap, first_step: int) -> torch.Tensor:
    """``traffic_light_violation`` with the lane of every valid (scene, object, step)."""
    n, e, t = x.shape
    out_shape = (n, e, t - 1)
    if not tl.active:
        return torch.zeros(out_shape, dtype=torch.bool)
    pos = torch.stack([x, y], dim=-1)
    scored = valid[:, :, 1:]
    obj_lane = torch.full(out_shape, -1, dtype=torch.int64)
    obj_lane[scored] = _nearest_lane_brute(tl, pos[:, :, 1:][scored])
    lane = tl.signal_lane.clamp(min=0)
    pts = tl.points[lane]
    j = torch.arange(pts.shape[1] - 1)
    usable = j[None, :] < tl.num_points[lane][:, None]
    stop = tl.stop_point[first_step : first_step + t]
    red = tl.red[first_step : first_step + t]
    scores = F._lane_score(stop[:, :, None, :], pts[None, :, :-1], pts[None, :, 1:])
    scores = torch.where(usable[None], scores, torch.full_like(scores, float("inf")))
    jstar = scores.argmin(dim=-1)
    k_idx = torch.arange(pts.shape[0])[None, :].expand_as(jstar)
    a = pts[k_idx, jstar]
    u = pts[k_idx, jstar + 1] - a
    lam_stop = F._projection(stop, a, u)
    lam_obj = F._projection(pos[:, :, :, None, :], a[None, None], u[None, None])
    crossing = (lam_obj[:, :, :-1] < lam_stop[:-1]) & (lam_obj[:, :, 1:] > lam_stop[1:])
    fires = (
        crossing
        & red[1:][None, None]
        & (tl.signal_lane >= 0)
        & (obj_lane.unsqueeze(-1) == tl.signal_lane)
        & valid[:, :, 1:, None]
    )
    return fires.any(dim=-1)


def _time_to_collision_dense(x, y, heading, length, width, speed, valid, eval_index):
    """The dense ``[N, E, S, T]`` time to collision."""
    n, s, t = x.shape
    length = length.expand(n, s, t)
    width = width.expand(n, s, t)

    def ev(v):
        return v[:, eval_index].unsqueeze(2)

    def ob(v):
        return v.unsqueeze(1)

    dpsi = (ob(heading) - ev(heading)).abs()
    cos_d, sin_d = torch.cos(dpsi).abs(), torch.sin(dpsi).abs()
    long_off = ob(length) / 2 * cos_d + ob(width) / 2 * sin_d
    lat_off = ob(length) / 2 * sin_d + ob(width) / 2 * cos_d
    ce, se = torch.cos(ev(heading)), torch.sin(ev(heading))
    dx, dy = ob(x) - ev(x), ob(y) - ev(y)
    fwd = ce * dx + se * dy
    side = -se * dx + ce * dy
    long_gap = fwd - ev(length) / 2 - long_off
    lat_gap = side.abs() - ev(width) / 2 - lat_off
    followed = (
        (long_gap > 0)
        & (dpsi <= F.TTC_MAX_HEADING_DIFF)
        & (lat_gap < 0)
        & ((lat_gap < -F.TTC_SMALL_OVERLAP) | (dpsi <= F.TTC_SMALL_HEADING_DIFF))
        & ob(valid)
    )
    gap = torch.where(followed, long_gap, torch.full_like(long_gap, float("inf")))
    best_gap, best = gap.min(dim=2)
    any_followed = followed.any(dim=2)
    other_speed = torch.gather(speed, 1, best)
    rel = speed[:, eval_index] - other_speed
    hit = any_followed & (rel > 0)
    ttc = torch.where(
        hit, best_gap / torch.where(hit, rel, torch.ones_like(rel)), F.TTC_MAX_SECONDS
    )
    return ttc.clamp(max=F.TTC_MAX_SECONDS)


@pytest.fixture(scope="module")
def scene_inputs(generated) -> list:
    """``(scenario, scenes, maps)`` with 4 rollouts per scene (the references are slow)."""
    out = []
    for scenario in generated:
        rollouts = generated_rollouts(scenario, 4, ROLLOUT_SEED + 1)
        scenes = build_scenes(scenario, rollouts, num_rollouts=None)
        out.append((scenario, scenes, ScenarioMaps.from_scenario(scenario, "cpu")))
    return out


def test_traffic_light_violation_equals_dense_reference(scene_inputs) -> None:
    c, fired = WOMD_CURRENT_INDEX, 0
    for scenario, scenes, maps in scene_inputs:
        ev = scenes.eval_index
        args = (
            scenes.x[:, ev, c:],
            scenes.y[:, ev, c:],
            scenes.valid[:, ev, c:],
            maps.traffic_lights,
            c,
        )
        got, want = F.traffic_light_violation(*args), _traffic_light_dense(*args)
        assert torch.equal(got, want), scenario.scenario_id
        fired += int(want.sum())
    assert fired > 0


def test_lane_search_equals_brute_force_near_origin_and_map(scene_inputs) -> None:
    """Generated maps surround the origin, where every pseudo-segment ends."""
    gen = torch.Generator().manual_seed(0)
    for scenario, _, maps in scene_inputs:
        tl = maps.traffic_lights
        pts = tl.index.start
        q = torch.cat(
            [
                pts[torch.randint(0, pts.shape[0], (400,), generator=gen)]
                + 15 * torch.randn(400, 2, generator=gen),
                3 * torch.randn(100, 2, generator=gen),
                pts[:50],  # exactly on segment starts: ties
            ]
        )
        assert torch.equal(tl.nearest_lane(q), _nearest_lane_brute(tl, q)), scenario.scenario_id


def _road_edge_brute(road: F.RoadEdgeMap, q: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """Arg-min of the road-edge score over every segment, smallest order on ties. ``[Q, 3]``."""
    s, e, order = road.index.start, road.index.end, road.index.order
    out = []
    for lo in range(0, q.shape[0], chunk):
        scores = F._road_edge_score(q[lo : lo + chunk, None], s[None], e[None])  # [C, G]
        best = scores.amin(dim=1, keepdim=True)
        key = torch.where(scores == best, order[None], torch.iinfo(torch.int64).max)
        out.append(key.argmin(dim=1))
    return torch.cat(out)


def test_road_edge_search_equals_brute_force_on_box_corners(scene_inputs) -> None:
    """Corner groups of simulated boxes (most deep inside the road, some far off it)."""
    fut = slice(WOMD_CURRENT_INDEX + 1, None)
    gen = torch.Generator().manual_seed(1)
    for scenario, scenes, maps in scene_inputs:
        ev = scenes.eval_index
        cx, cy = box_corners(
            scenes.x[:, ev, fut],
            scenes.y[:, ev, fut],
            scenes.heading[:, ev, fut],
            scenes.length[ev, fut],
            scenes.width[ev, fut],
        )
        bottom = scenes.z[:, ev, fut] - scenes.height[ev, fut] / 2
        valid = scenes.valid[:, ev, fut]
        q = torch.stack([cx[valid], cy[valid], bottom.unsqueeze(-1).expand_as(cx)[valid]], -1)
        q = q[torch.randperm(q.shape[0], generator=gen)[:600]]  # [B, 4, 3]
        q = torch.cat([q, q[:50] + 25 * torch.randn(50, 1, 3, generator=gen)])  # off the map
        got = F.nearest_segment(q, maps.road_edges.index, F._road_edge_score)
        want = _road_edge_brute(maps.road_edges, q.reshape(-1, 3)).view(-1, 4)
        assert torch.equal(got, want), scenario.scenario_id


def _distance_to_nearest_object_dense(x, y, heading, length, width, valid, eval_index):
    """Signed distance of every (ego, object) pair, then the minimum (no pruning)."""
    n, s, t = x.shape
    length, width = length.expand(n, s, t), width.expand(n, s, t)
    radius = F.CORNER_ROUNDING_FACTOR / 2 * torch.minimum(length, width)

    def ev(v):
        return v[:, eval_index].unsqueeze(2)

    def ob(v):
        return v.unsqueeze(1)

    dist = F.box_signed_distance(
        ob(x) - ev(x),
        ob(y) - ev(y),
        ev(heading),
        ev(length) / 2 - ev(radius),
        ev(width) / 2 - ev(radius),
        ob(heading),
        ob(length) / 2 - ob(radius),
        ob(width) / 2 - ob(radius),
    ) - (ev(radius) + ob(radius))  # [N, E, S, T]
    not_self = eval_index[:, None] != torch.arange(s)[None, :]
    ok = ev(valid) & ob(valid) & not_self[None, :, :, None]
    dist = torch.where(ok, dist, torch.full_like(dist, F.NO_OBJECT_DISTANCE))
    return dist.amin(dim=2)


def test_distance_to_nearest_object_equals_dense_reference(scene_inputs) -> None:
    fut = slice(WOMD_CURRENT_INDEX + 1, None)
    for scenario, scenes, _ in scene_inputs:
        x, y, h = scenes.x[..., fut], scenes.y[..., fut], scenes.heading[..., fut]
        args = (
            x,
            y,
            h,
            scenes.length[:, fut],
            scenes.width[:, fut],
            scenes.valid[..., fut],
            scenes.eval_index,
        )
        want = _distance_to_nearest_object_dense(*args)
        assert torch.equal(F.distance_to_nearest_object(*args), want), scenario.scenario_id
        shared = F.pair_offsets(x, y, scenes.eval_index)
        assert torch.equal(F.distance_to_nearest_object(*args, shared), want)
        # Non-finite numbers at invalid states take the masked path; same values.
        valid = args[5]
        x_nan = torch.where(valid, x, torch.full_like(x, float("nan")))
        y_inf = torch.where(valid, y, torch.full_like(y, float("inf")))
        args_nan = (x_nan, y_inf, *args[2:])
        assert torch.equal(F.distance_to_nearest_object(*args_nan), want)


def test_time_to_collision_equals_dense_reference(scene_inputs) -> None:
    fut = slice(WOMD_CURRENT_INDEX + 1, None)
    for scenario, scenes, _ in scene_inputs:
        x, y, h = scenes.x[..., fut], scenes.y[..., fut], scenes.heading[..., fut]
        args = (
            x,
            y,
            h,
            scenes.length[:, fut],
            scenes.width[:, fut],
            F.speed_2d(scenes.x, scenes.y, WOMD_DT)[..., fut],
            scenes.valid[..., fut],
            scenes.eval_index,
        )
        got, want = F.time_to_collision(*args), _time_to_collision_dense(*args)
        assert torch.equal(got, want), scenario.scenario_id
        shared = F.pair_offsets(x, y, scenes.eval_index)
        assert torch.equal(F.time_to_collision(*args, shared), want)


def _record(dataset: Path) -> None:
    """Write ``generated_parity.json`` from the scenes under ``dataset`` (the tiny config)."""
    scenarios = {}
    for scenario in load_scenarios(sorted(dataset.glob("*/*.tfrecord"))):
        rollouts = generated_rollouts(scenario, NUM_ROLLOUTS, ROLLOUT_SEED)
        scenarios[scenario.scenario_id] = score_scenario(scenario, rollouts)
    record = {"files": _hashes(dataset), "scenarios": scenarios}
    FIXTURE.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    # Generates the tiny test dataset into argv[1] (if absent) and records the fixture.
    from drope_traj.sumo.generator import generate_dataset
    from tests.factories import tiny_generate_config

    torch.set_num_threads(1)
    out = Path(sys.argv[1])
    if not (out / "manifest.json").exists():
        generate_dataset(tiny_generate_config(out), progress=False)
    _record(out)
