"""Collision kinds: staged crashes on the synthetic road are classified as staged, and the events
are exactly the ones behind WOSAC's collision rate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drope_traj.metrics.collisions import KINDS, first_collisions
from drope_traj.metrics.scene import build_scenes, sim_agent_indices
from drope_traj.metrics.scoring import score_scenario
from drope_traj.womd.rollouts import ScenarioRolloutArrays
from tests.factories import make_rollouts, road_scenario


def staged(scenario, moves: dict[int, tuple[float, float, float, float]]) -> ScenarioRolloutArrays:
    """One rollout. Object ``i`` in ``moves`` = ``(x0, y0, speed, heading)`` drives straight from
    ``(x0, y0)``; every other sim agent is parked far off the road, apart from everyone."""
    sim = sim_agent_indices(scenario)
    t = np.arange(1, 81) * 0.1
    x = np.zeros((1, len(sim), 80), np.float32)
    y, heading = np.zeros_like(x), np.zeros_like(x)
    for col, obj in enumerate(sim):
        x0, y0, speed, psi = moves.get(int(obj), (0.0, 100.0 + 20.0 * col, 0.0, 0.0))
        x[0, col] = x0 + speed * math.cos(psi) * t
        y[0, col] = y0 + speed * math.sin(psi) * t
        heading[0, col] = psi
    return ScenarioRolloutArrays(
        scenario_id=scenario.scenario_id,
        object_id=scenario.object_id[sim].copy(),
        x=x,
        y=y,
        z=np.zeros_like(x),
        heading=heading,
    )


def classify(scenario, rollouts) -> dict[int, tuple[str, int, bool]]:
    """``{scored object index: (kind, other object index, other moving)}``."""
    scenes = build_scenes(scenario, rollouts, num_rollouts=None)
    events = first_collisions(scenes)
    sim = sim_agent_indices(scenario)
    return {
        int(sim[a]): (KINDS[k], int(sim[o]), bool(m))
        for a, o, k, m in zip(
            events.agent.tolist(),
            events.other.tolist(),
            events.kind.tolist(),
            events.other_moving.tolist(),
            strict=True,
        )
    }


@pytest.fixture
def road():
    # Objects 0 (the SDC), 1 and 2 are scored; the last one is no sim agent.
    return road_scenario(num_objects=4)


def test_a_car_driving_into_a_stopped_one_is_a_rear_end_for_it(road):
    # 1 starts 30 m behind 0, which stands; 1 drives east at 10 m/s.
    got = classify(road, staged(road, {0: (0.0, -2.0, 0.0, 0.0), 1: (-30.0, -2.0, 10.0, 0.0)}))
    assert got[1] == ("rear_end", 0, False)
    assert got[0] == ("hit_from_behind", 1, True)
    assert 2 not in got


def test_opposite_headings_are_head_on_and_perpendicular_ones_crossing(road):
    head_on = staged(road, {0: (0.0, -2.0, 5.0, 0.0), 1: (40.0, -2.0, 5.0, math.pi)})
    assert classify(road, head_on)[0][0] == "head_on"
    assert classify(road, head_on)[1][0] == "head_on"
    # 2 drives north into the lane where 0 stands.
    crossing = staged(road, {0: (0.0, -2.0, 0.0, 0.0), 2: (0.0, -30.0, 8.0, math.pi / 2)})
    got = classify(road, crossing)
    assert got[2] == ("crossing", 0, False)
    assert got[0] == ("crossing", 2, True)


def test_side_by_side_contact_is_a_sideswipe(road):
    # 1 drifts into 0's lane from the left while both drive east at the same speed.
    sim = sim_agent_indices(road)
    ro = staged(road, {0: (0.0, -2.0, 10.0, 0.0), 1: (0.0, 2.0, 10.0, 0.0)})
    col = int(np.nonzero(sim == 1)[0][0])
    ro.y[0, col] = np.linspace(2.0, -2.0, 80)
    assert classify(road, ro)[0][0] == "sideswipe"


def test_only_the_first_collision_of_a_rollout_counts_and_no_contact_gives_none(road):
    quiet = staged(road, {0: (0.0, -2.0, 10.0, 0.0)})
    events = first_collisions(build_scenes(road, quiet, num_rollouts=None))
    assert events.kind.numel() == 0 and events.num_pairs == 3
    crash = staged(road, {0: (0.0, -2.0, 0.0, 0.0), 1: (-30.0, -2.0, 10.0, 0.0)})
    events = first_collisions(build_scenes(road, crash, num_rollouts=None))
    # 1 keeps overlapping 0 for many steps: one event each, at the first of them.
    assert sorted(events.agent.tolist()) == [0, 1] and int(events.step.min()) > 11


def test_the_events_are_those_of_the_wosac_collision_rate():
    scenario = road_scenario(num_objects=6, seed=3)
    rollouts = make_rollouts(scenario, num_rollouts=8, noise=1.5, seed=2)
    col = int(np.nonzero(sim_agent_indices(scenario) == 1)[0][0])
    for r in range(8):  # 1 catches up on 0 by 0, 8, ..., 56 m: from r = 4 on it hits it
        rollouts.x[r, col] += np.linspace(0.0, 8.0 * r, 80, dtype=np.float32)
    scenes = build_scenes(scenario, rollouts, num_rollouts=None)
    events = first_collisions(scenes)
    rate = score_scenario(scenario, rollouts, num_rollouts=None)["simulated_collision_rate"]
    assert 0 < events.kind.numel() < events.num_pairs
    assert events.kind.numel() / events.num_pairs == pytest.approx(rate, abs=1e-12)
