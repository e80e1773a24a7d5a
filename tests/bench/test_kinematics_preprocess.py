"""Smoke tests of the kinematics and preprocess benchmarks on tiny synthetic data."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from drope_traj.bench import kinematics as bench_kinematics
from drope_traj.bench import preprocess as bench_preprocess
from drope_traj.kinematics import ActionSpace
from tests.factories import make_scenario, write_tfrecord


def test_reconstruction_errors_are_small_on_kinematic_scenes() -> None:
    scenarios = [make_scenario(s) for s in range(3)]
    errors = bench_kinematics.collect(scenarios, ActionSpace.from_grid(), 1.0, 0.01)
    rows = bench_kinematics.summarise(errors, 2.0)
    vehicles = next(r for r in rows if r["type"] == "vehicle" and r["subset"] == "moving")
    assert vehicles["objects"] > 0
    assert (
        vehicles["ade2_mean"] < 0.05
        and vehicles["fde2_mean"] < 0.1
        and vehicles["ade10_mean"] < 0.1
    )
    quantiles = bench_kinematics.control_quantiles(scenarios, ActionSpace.from_grid())
    assert {r["control"] for r in quantiles} == {"accel", "yaw_rate"}


@pytest.mark.parametrize(
    ("light", "heavy", "noise"),
    [((1.0, 0.01), (10.0, 0.01), "yaw_noise"), ((10.0, 0.01), (10.0, 0.1), "accel_noise")],
)
def test_a_heavier_weight_trades_position_error_for_quieter_labels(
    light: tuple[float, float], heavy: tuple[float, float], noise: str
) -> None:
    """The labeller fixes centimetres of position with the yaw rate (the acceleration) when
    heading (speed) errors are cheap; weighting them more keeps the labels close to the log's."""
    scenarios = [make_scenario(s) for s in range(3)]

    def moving_vehicles(weights: tuple[float, float]) -> dict:
        errors = bench_kinematics.collect(scenarios, ActionSpace.from_grid(), *weights)
        rows = bench_kinematics.summarise(errors, 2.0)
        return next(r for r in rows if r["type"] == "vehicle" and r["subset"] == "moving")

    quiet, loud = moving_vehicles(heavy), moving_vehicles(light)
    assert 0.0 < quiet[f"{noise}_mean"] < 0.5 * loud[f"{noise}_mean"]
    assert loud["ade2_mean"] < quiet["ade2_mean"] < 0.05


def test_preprocess_bench_writes_tables(tmp_path: Path) -> None:
    write_tfrecord(
        tmp_path / "g.tfrecord", [make_scenario(s, scenario_id=f"g{s}") for s in range(4)]
    )
    parser = argparse.ArgumentParser()
    bench_preprocess.add_arguments(parser)
    args = parser.parse_args(
        [
            "--real",
            str(tmp_path / "absent"),
            "--generated",
            str(tmp_path / "g.tfrecord"),
            "--loader-seconds",
            "0.5",
            "--loader-workers",
            "0",
            "--batch-size",
            "2",
            "--out",
            str(tmp_path / "res" / "preprocess"),
        ]
    )
    assert bench_preprocess.run(args) == 0
    result = json.loads((tmp_path / "res" / "preprocess.json").read_text())
    assert result["loader"][0]["scenes"] >= 4 and result["preprocess"][0]["scenes_per_s"] > 0


def test_token_diagnostics_through_the_cli_report_the_contract_and_their_progress(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """``drope-bench kinematics --tokens``: the reconstruction tokens chain with their labels
    (shard format 3's contract), the table and JSON are written, and every pass over the scenes
    logs a progress line (a 128-scene run used to print nothing for minutes)."""
    from drope_traj.bench import cli

    source = tmp_path / "k.tfrecord"
    write_tfrecord(source, [make_scenario(s, scenario_id=f"k{s}") for s in range(3)])
    out = tmp_path / "kin"
    argv = ["kinematics", "--tokens", "--input", str(source), "--label", "tiny"]
    argv += ["--heading-weights", "10", "--out", str(out)]
    with caplog.at_level("INFO", logger="drope_traj.bench.kinematics"):
        assert cli.main(argv) == 0
    row = json.loads((tmp_path / "kin_tokens_tiny.json").read_text())["by_heading_weight"]["10"]
    assert row["n_chained_reconstruction"] > 0 and row["chained_reconstruction"] == 1.0
    assert row["best_reconstruction_straight"] == 1.0
    assert "| 10 |" in (tmp_path / "kin_tokens_tiny.md").read_text()
    lines = [r.getMessage() for r in caplog.records]
    for desc in ("read", "label scenes", "token diagnostics", "map anchor"):
        assert any(m.startswith(f"kinematics: {desc}") and " 3" in m for m in lines), desc
