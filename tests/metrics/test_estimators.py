"""Histogram / Bernoulli estimators and the config files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from drope_traj.metrics.config import FEATURE_NAMES, load_config
from drope_traj.metrics.estimators import (
    bernoulli_log_likelihood,
    histogram_bins,
    histogram_log_likelihood,
    masked_likelihood,
)

OFFICIAL_EDGES = {
    "linear_acceleration": [
        -12.0,
        -9.818181991577148,
        -7.636363506317139,
        -5.454545021057129,
        -3.2727270126342773,
        -1.0909090042114258,
        1.0909099578857422,
        3.2727279663085938,
        5.454545974731445,
        7.636363983154297,
        9.818181991577148,
        12.0,
    ],
    "angular_speed": [
        -0.628000020980835,
        -0.5138182044029236,
        -0.3996363878250122,
        -0.28545454144477844,
        -0.17127272486686707,
        -0.0570908784866333,
        0.057090938091278076,
        0.17127275466918945,
        0.28545457124710083,
        0.3996363878250122,
        0.5138182640075684,
        0.628000020980835,
    ],
    "angular_acceleration": [
        -3.140000104904175,
        -2.5690910816192627,
        -1.998181939125061,
        -1.4272727966308594,
        -0.8563637733459473,
        -0.28545475006103516,
        0.28545451164245605,
        0.8563635349273682,
        1.4272725582122803,
        1.9981815814971924,
        2.5690906047821045,
        3.140000104904175,
    ],
    "distance_to_road_edge": [-20, -14, -8, -2, 4, 10, 16, 22, 28, 34, 40],
    "time_to_collision": [0.5 * i for i in range(11)],
}


@pytest.mark.parametrize("name", sorted(OFFICIAL_EDGES))
def test_bin_edges_are_the_official_float32_values(name):
    edges = load_config("2025").features[name].bin_edges()
    assert edges.dtype == np.float32
    assert edges.tolist() == [float(np.float32(v)) for v in OFFICIAL_EDGES[name]]


def test_configs_weights_and_2024_differences():
    c25, c24 = load_config("2025"), load_config("challenge_2024")
    assert sum(c25.weight(f) for f in FEATURE_NAMES) == pytest.approx(1.0)
    diff = {f for f in FEATURE_NAMES if c25.weight(f) != c24.weight(f)}
    assert diff == {"distance_to_road_edge", "traffic_light_violation"}
    assert c24.weight("traffic_light_violation") == 0.0
    assert c25.features["collision_indication"].pseudocount == pytest.approx(0.001)


def test_bad_config_names_the_key(tmp_path):
    raw = json.loads((load_config.__globals__["CONFIG_DIR"] / "challenge_2025.json").read_text())
    raw["features"]["linear_speed"]["num_bins"] = 0
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=r"features\.linear_speed\.num_bins"):
        load_config(path)
    raw["features"]["linear_speed"]["num_bins"] = 10
    raw["features"]["linear_speed"]["metametric_weight"] = 0.5
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="sum to 1"):
        load_config(path)
    with pytest.raises(ValueError, match="unknown WOSAC config"):
        load_config("1999")


def test_histogram_bins_clip_nan_and_last_bin_closed():
    edges = torch.tensor([0.0, 1.0, 2.0, 3.0])
    v = torch.tensor(
        [-5.0, 0.0, 0.999, 1.0, 2.5, 3.0, 99.0, float("nan"), float("inf"), -float("inf")]
    )
    assert histogram_bins(v, edges).tolist() == [0, 0, 0, 1, 2, 2, 2, 2, 2, 0]


def test_histogram_log_likelihood_formula_counts_nan_in_total():
    cfg = load_config("2025").features["linear_speed"]  # 10 bins on [0, 25], alpha 0.1
    sim = torch.tensor([[[1.0, 1.0, float("nan"), 24.0]]])  # [R=1, E=1, T=4]
    log = torch.tensor([[1.0, 24.0, 12.0, float("nan")]])
    ll = histogram_log_likelihood(sim, log, cfg)
    denom = 4 + 10 * 0.1
    expected = [
        math.log(2.1 / denom),
        math.log(2.1 / denom),
        math.log(0.1 / denom),
        math.log(2.1 / denom),
    ]
    assert ll[0].tolist() == pytest.approx(expected, rel=1e-6)


def test_per_step_histograms_when_not_independent():
    from dataclasses import replace

    cfg = replace(load_config("2025").features["linear_speed"], independent_timesteps=False)
    sim = torch.tensor([[[1.0, 24.0]], [[1.0, 1.0]]])  # [R=2, E=1, T=2]
    ll = histogram_log_likelihood(sim, torch.tensor([[1.0, 1.0]]), cfg)
    assert ll[0].tolist() == pytest.approx([math.log(2.1 / 3), math.log(1.1 / 3)], rel=1e-6)


def test_bernoulli_uses_proto_default_pseudocount():
    cfg = load_config("2025").features["collision_indication"]
    sim = torch.zeros(32, 2, dtype=torch.bool)
    sim[:24, 1] = True
    ll = bernoulli_log_likelihood(sim, torch.tensor([False, False]), cfg)
    assert ll.tolist() == pytest.approx(
        [math.log(32.001 / 32.002), math.log(8.001 / 32.002)], abs=1e-7
    )


def test_masked_likelihood_selects_and_empty_is_nan():
    ll = torch.tensor([[math.log(0.5), float("nan")]])
    assert masked_likelihood(ll, torch.tensor([[True, False]])).item() == pytest.approx(0.5)
    assert math.isnan(masked_likelihood(ll, torch.zeros(1, 2, dtype=torch.bool)).item())


def test_zero_weight_bucket_is_refused_at_construction(tmp_path):
    from drope_traj.metrics import SimAgentsRealism

    raw = json.loads((load_config.__globals__["CONFIG_DIR"] / "challenge_2025.json").read_text())
    for name in ("distance_to_road_edge", "offroad_indication", "traffic_light_violation"):
        raw["features"][name]["metametric_weight"] = 0.0
    raw["features"]["collision_indication"]["metametric_weight"] = 0.6
    path = tmp_path / "zero_map.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match="bucket map_based_metrics"):
        SimAgentsRealism(config=path)
