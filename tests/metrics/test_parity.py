"""Parity with the official Waymo implementation on the public pair (every field within 1e-3)."""

from __future__ import annotations

import json

import pytest
import torch

from drope_traj.apps.wosac import main
from drope_traj.metrics import METRIC_FIELDS, SimAgentsRealism, score_scenario

TOL = 1e-3


def test_cli_json_matches_official_2025(womd_pair, capsys):
    scenario_file, submission_file, official = womd_pair
    assert (
        main(["--scenario", str(scenario_file), "--rollouts", str(submission_file), "--json"]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    (row,) = out["scenarios"]
    assert row["scenario_id"] == "637f20cafde22ff8"
    assert set(official) == set(METRIC_FIELDS)
    errors = {f: abs(row[f] - official[f]) for f in official}
    assert max(errors.values()) < TOL, errors


def test_cli_text_prints_every_field(womd_pair, capsys):
    scenario_file, submission_file, _ = womd_pair
    assert main(["--scenario", str(scenario_file), "--rollouts", str(submission_file)]) == 0
    text = capsys.readouterr().out
    for field in METRIC_FIELDS:
        assert f"{field}: " in text
    assert "kinematic_metrics: " in text and "map_based_metrics: " in text


def test_metric_class_equals_functional_and_buckets(womd_arrays, womd_pair):
    scenario, rollouts = womd_arrays
    official = womd_pair[2]
    metric = SimAgentsRealism("2025")
    metric.update([scenario], [rollouts])
    out = metric.compute()
    single = score_scenario(scenario, rollouts)
    for field in METRIC_FIELDS:
        assert out[field].item() == pytest.approx(single[field], abs=1e-12)
        assert abs(out[field].item() - official[field]) < TOL
    kin = (
        sum(
            official[f"{n}_likelihood"]
            for n in (
                "linear_speed",
                "linear_acceleration",
                "angular_speed",
                "angular_acceleration",
            )
        )
        / 4
    )
    assert out["kinematic_metrics"].item() == pytest.approx(kin, abs=TOL)
    inter = (
        0.1 * official["distance_to_nearest_object_likelihood"]
        + 0.25 * official["collision_indication_likelihood"]
        + 0.1 * official["time_to_collision_likelihood"]
    ) / 0.45
    assert out["interactive_metrics"].item() == pytest.approx(inter, abs=TOL)


def test_2024_config_reweights_only(womd_arrays):
    scenario, rollouts = womd_arrays
    m25 = score_scenario(scenario, rollouts, "2025")
    m24 = score_scenario(scenario, rollouts, "2024")
    for field in METRIC_FIELDS[1:]:
        assert m24[field] == pytest.approx(m25[field], abs=1e-12)
    expected = (
        m25["metametric"]
        + 0.05 * m25["distance_to_road_edge_likelihood"]
        - 0.05 * m25["traffic_light_violation_likelihood"]
    )
    assert m24["metametric"] == pytest.approx(expected, abs=1e-6)


def test_float64_scenes_agree(womd_arrays, womd_pair):
    """The same algorithm in float64 stays within the 1e-3 target (spec: ~3e-5)."""
    from drope_traj.metrics.config import load_config
    from drope_traj.metrics.scene import build_scenes
    from drope_traj.metrics.scoring import ScenarioMaps, score_scenes

    scenario, rollouts = womd_arrays
    scenes = build_scenes(scenario, rollouts, dtype=torch.float64)
    values = score_scenes(scenes, ScenarioMaps.from_scenario(scenario, "cpu"), load_config("2025"))
    official = womd_pair[2]
    for i, field in enumerate(METRIC_FIELDS):
        assert abs(values[i].item() - official[field]) < TOL, field


@pytest.mark.parametrize("kind", ["road_edges", "lanes"])
def test_indexed_search_equals_brute_force_on_the_real_map(womd_arrays, kind):
    from drope_traj.metrics import features as F
    from drope_traj.metrics.geometry import nearest_segment

    scenario, _ = womd_arrays
    gen = torch.Generator().manual_seed(0)
    centre = torch.tensor([scenario.x[scenario.sdc_index, 10], scenario.y[scenario.sdc_index, 10]])
    q2 = (centre + (torch.rand(800, 2, generator=gen) - 0.5) * 200).float()
    if kind == "road_edges":
        index, score = F.RoadEdgeMap.from_scenario(scenario, "cpu").index, F._road_edge_score
        z = torch.full((800, 1), float(scenario.z[scenario.sdc_index, 10]))
        q = torch.cat([q2, z + torch.randn(800, 1, generator=gen)], dim=1)
    else:
        index, score = F.TrafficLightMap.from_scenario(scenario, "cpu").index, F._lane_score
        q = q2
    got = nearest_segment(q, index, score)
    dense = score(q[:, None], index.start[None], index.end[None])  # [Q, G]
    best = dense.amin(dim=1, keepdim=True)
    ref = torch.where(dense == best, index.order[None], torch.iinfo(torch.int64).max).argmin(dim=1)
    assert torch.equal(index.order[got], index.order[ref])
