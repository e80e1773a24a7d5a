"""SimAgentsRealism / score_scenario on synthetic scenes: bad input, reductions, sanity."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from drope_traj.metrics import (
    BUCKET_FIELDS,
    METRIC_FIELDS,
    MinADE,
    SimAgentsRealism,
    score_scenario,
)
from tests.factories import make_rollouts, road_scenario


def test_scores_are_probabilities_and_log_rollouts_have_zero_ade(synthetic):
    scenario, rollouts = synthetic
    m = score_scenario(scenario, rollouts, num_rollouts=4)
    assert set(m) == set(METRIC_FIELDS)
    for f in METRIC_FIELDS:
        if f.endswith("likelihood") or f.startswith("simulated") or f == "metametric":
            assert 0.0 <= m[f] <= 1.0, f
    perfect = replace(rollouts)
    sim = np.nonzero(scenario.valid[:, 10])[0]
    for name in ("x", "y", "z"):
        setattr(
            perfect,
            name,
            np.repeat(getattr(scenario, name)[sim, 11:][None], 4, 0).astype(np.float32),
        )
    perfect.heading = np.repeat(scenario.heading[sim, 11:][None], 4, 0)
    m = score_scenario(scenario, perfect, num_rollouts=4)
    assert m["average_displacement_error"] == pytest.approx(0.0, abs=1e-6)
    assert m["min_average_displacement_error"] == pytest.approx(0.0, abs=1e-6)
    assert m["simulated_collision_rate"] == 0.0


def test_rollout_order_does_not_matter(synthetic):
    scenario, rollouts = synthetic
    perm = np.random.default_rng(0).permutation(len(rollouts.object_id))
    shuffled = replace(
        rollouts,
        object_id=rollouts.object_id[perm],
        x=rollouts.x[:, perm],
        y=rollouts.y[:, perm],
        z=rollouts.z[:, perm],
        heading=rollouts.heading[:, perm],
    )
    a = score_scenario(scenario, rollouts, num_rollouts=4)
    b = score_scenario(scenario, shuffled, num_rollouts=4)
    assert a == pytest.approx(b, abs=1e-12)


def _bad(rollouts, **changes):
    return replace(rollouts, **changes)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda r: _bad(r, scenario_id="other"), "not for scenario 'synthetic0001'"),
        (
            lambda r: _bad(
                r,
                object_id=r.object_id[:-1],
                x=r.x[:, :-1],
                y=r.y[:, :-1],
                z=r.z[:, :-1],
                heading=r.heading[:, :-1],
            ),
            r"sim agents \[103\] are missing",
        ),
        (
            lambda r: _bad(r, object_id=np.r_[r.object_id[:-1], 104]),
            r"objects \[104\] are not sim agents",
        ),
        (
            lambda r: _bad(r, object_id=np.r_[r.object_id[:-1], r.object_id[0]]),
            "duplicate object ids",
        ),
        (
            lambda r: _bad(
                r, x=r.x[..., :79], y=r.y[..., :79], z=r.z[..., :79], heading=r.heading[..., :79]
            ),
            "79 steps, expected 80",
        ),
        (
            lambda r: _bad(r, x=r.x[:3], y=r.y[:3], z=r.z[:3], heading=r.heading[:3]),
            r"incorrect number of rollouts \(actual: 3, expected: 4\)",
        ),
    ],
)
def test_bad_rollouts_raise_naming_the_problem(synthetic, mutate, match):
    scenario, rollouts = synthetic
    with pytest.raises(ValueError, match=match):
        score_scenario(scenario, mutate(rollouts), num_rollouts=4)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_values_name_object_rollout_and_step(synthetic, value):
    scenario, rollouts = synthetic
    y = rollouts.y.copy()
    y[2, 1, 5] = value
    with pytest.raises(ValueError, match=r"rollouts\.y .* object 101 in rollout 2 at step 16"):
        score_scenario(scenario, replace(rollouts, y=y), num_rollouts=4)


def test_official_count_is_the_default(synthetic):
    scenario, rollouts = synthetic
    with pytest.raises(ValueError, match="expected: 32"):
        score_scenario(scenario, rollouts)


def test_scenario_without_future_is_rejected(synthetic):
    scenario, rollouts = synthetic
    short = replace(scenario, timestamps=scenario.timestamps[:11])
    with pytest.raises(ValueError, match="logged future"):
        score_scenario(short, rollouts, num_rollouts=4)


def test_update_matches_by_id_and_never_adds_partially():
    s1, s2 = road_scenario(scenario_id="a"), road_scenario(scenario_id="b", seed=3)
    r1, r2 = make_rollouts(s1), make_rollouts(s2, seed=5)
    metric = SimAgentsRealism(num_rollouts=4)
    with pytest.raises(ValueError, match=r"no rollouts for scenarios \['b'\]"):
        metric.update([s1, s2], [r1])
    bad = replace(r2, x=np.full_like(r2.x, np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        metric.update([s1, s2], [r1, bad])
    assert metric.num_scenarios.item() == 0
    metric.update([s2, s1], [r1, r2])  # order differs: matched by id
    out = metric.compute()
    assert set(out) == set(METRIC_FIELDS) | set(BUCKET_FIELDS)
    m1 = score_scenario(s1, r1, num_rollouts=4)
    m2 = score_scenario(s2, r2, num_rollouts=4)
    for f in METRIC_FIELDS:
        assert out[f].item() == pytest.approx((m1[f] + m2[f]) / 2, abs=1e-9)


def test_states_reduce_by_sum_like_ddp():
    s1, s2 = road_scenario(scenario_id="a"), road_scenario(scenario_id="b", seed=3)
    r1, r2 = make_rollouts(s1), make_rollouts(s2, seed=5)
    rank0, rank1, both = (SimAgentsRealism(num_rollouts=4) for _ in range(3))
    rank0.update([s1], [r1])
    rank1.update([s2], [r2])
    both.update([s1, s2], [r1, r2])
    assert rank0._reductions["metric_sum"] is not None
    rank0.merge_state(rank1)
    merged, ref = rank0.compute(), both.compute()
    for f in ref:
        assert merged[f].item() == pytest.approx(ref[f].item(), abs=1e-12)


def test_constructor_validates_arguments():
    with pytest.raises(ValueError, match="num_rollouts"):
        SimAgentsRealism(num_rollouts=0)
    with pytest.raises(ValueError, match="unknown WOSAC config"):
        SimAgentsRealism(config="nope")
    assert SimAgentsRealism.higher_is_better and not SimAgentsRealism.full_state_update


def test_min_ade_per_agent_minimum_and_masks():
    target = torch.zeros(1, 2, 3, 2)  # [B, A, T, 2]
    pred = torch.zeros(1, 2, 2, 3, 2)  # [B, R, A, T, 2]
    pred[0, 0, 0, :, 0] = 1.0  # rollout 0: agent 0 off by 1
    pred[0, 1, 0, :, 0] = 3.0  # rollout 1: agent 0 off by 3
    pred[0, 0, 1, :, 1] = 2.0  # agent 1 off by 2 in rollout 0, exact in rollout 1
    valid = torch.ones(1, 2, 3, dtype=torch.bool)
    metric = MinADE()
    metric.update(pred, target, valid, torch.tensor([[True, True]]))
    assert metric.compute().item() == pytest.approx(0.5)
    metric.update(pred, target, valid, torch.tensor([[True, False]]))
    assert metric.compute().item() == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="target"):
        metric.update(pred, target[:, :1], valid, torch.ones(1, 2, dtype=torch.bool))
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert math.isnan(MinADE().compute().item())


def test_fewer_rollouts_on_the_real_pair(womd_arrays):
    scenario, rollouts = womd_arrays
    sub = replace(
        rollouts, x=rollouts.x[:8], y=rollouts.y[:8], z=rollouts.z[:8], heading=rollouts.heading[:8]
    )
    metric = SimAgentsRealism(num_rollouts=8)
    metric.update([scenario], [sub])
    out = metric.compute()
    assert 0.0 < out["metametric"].item() < 1.0
    assert out["simulated_collision_rate"].item() == pytest.approx(
        score_scenario(scenario, sub, num_rollouts=8)["simulated_collision_rate"]
    )


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu(synthetic):
    scenario, rollouts = synthetic
    cpu = score_scenario(scenario, rollouts, num_rollouts=4)
    gpu = score_scenario(scenario, rollouts, num_rollouts=4, device="cuda")
    assert gpu == pytest.approx(cpu, abs=1e-5)
    metric = SimAgentsRealism(num_rollouts=4).to("cuda")
    metric.update([scenario], [rollouts])
    assert metric.compute()["metametric"].item() == pytest.approx(cpu["metametric"], abs=1e-5)


def test_scenario_without_map_or_signals_scores(synthetic):
    scenario, rollouts = synthetic
    bare = replace(
        scenario,
        map_kind=np.zeros(0, np.int8),
        map_subtype=np.zeros(0, np.int8),
        map_id=np.zeros(0, np.int64),
        map_point_offsets=np.zeros(1, np.int64),
        map_points=np.zeros((0, 3)),
        signal_lane_id=np.zeros(0, np.int64),
        signal_present=np.zeros((91, 0), bool),
        signal_state=np.zeros((91, 0), np.int8),
        signal_stop_point=np.zeros((91, 0, 3)),
    )
    m = score_scenario(bare, rollouts, num_rollouts=4)
    assert m["simulated_offroad_rate"] == 0.0 and m["simulated_traffic_light_violation_rate"] == 0.0
    # Signals whose lane is missing never fire.
    no_lanes = replace(
        bare,
        signal_lane_id=np.array([4]),
        signal_present=np.ones((91, 1), bool),
        signal_state=np.full((91, 1), 4, np.int8),
        signal_stop_point=np.zeros((91, 1, 3)),
    )
    assert (
        score_scenario(no_lanes, rollouts, num_rollouts=4)["simulated_traffic_light_violation_rate"]
        == 0.0
    )


def test_logged_rollouts_hold_gaps_and_score_zero_ade(synthetic):
    """The log as every rollout: the realism ceiling. Gaps hold the last valid state."""
    from drope_traj.womd.rollouts import logged_rollouts

    scenario, _ = synthetic
    ro = logged_rollouts(scenario, 4)
    sim = np.nonzero(scenario.valid[:, scenario.current_index])[0]
    assert ro.x.shape == (4, len(sim), 80) and (ro.object_id == scenario.object_id[sim]).all()
    assert (ro.x[0] == ro.x[3]).all()
    for k, i in enumerate(sim):
        for t in range(80):
            step = scenario.current_index + 1 + t
            valid_before = np.nonzero(scenario.valid[i, : step + 1])[0]
            assert ro.x[0, k, t] == np.float32(scenario.x[i, valid_before[-1]])
    m = score_scenario(scenario, ro, num_rollouts=4)
    assert m["min_average_displacement_error"] == pytest.approx(0.0, abs=1e-5)


def test_gap_closed_and_score_cache_round_trip(tmp_path):
    from drope_traj.metrics.reference import ScoreCache, gap_closed, gap_closed_table

    assert gap_closed(0.6, 0.5, 0.9) == pytest.approx(0.25)
    assert gap_closed(0.2, 0.3, 0.1) == pytest.approx(0.5)  # rates: lower is better, same formula
    assert math.isnan(gap_closed(0.5, 0.5, 0.5))
    table = gap_closed_table(
        {"metametric": 0.7, "x": 1.0}, {"metametric": 0.5}, {"metametric": 0.9}
    )
    assert table == {"metametric": pytest.approx(0.5)}
    path = tmp_path / "cache.json"
    cache = ScoreCache(path)
    cache.put("log|2025|R4|a", torch.tensor([0.5, float("nan"), 2.0]))
    cache.flush()
    json.loads(path.read_text())  # strict JSON: NaN stored as null
    again = ScoreCache(path).get("log|2025|R4|a")
    assert again[0] == 0.5 and math.isnan(again[1]) and again[2] == 2.0
    path.write_text("{torn")
    assert len(ScoreCache(path)) == 0  # unreadable: starts empty with a warning, never crashes
