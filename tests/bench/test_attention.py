"""``drope-bench attention`` end to end on a tiny grid: files, ratios, skips, re-rendering."""

from __future__ import annotations

import argparse
import csv
import json

from drope_traj.bench import attention


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    attention.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_tiny_sweep_writes_every_output(tmp_path):
    args = parse(
        "--tokens",
        "16",
        "32",
        "--widths",
        "16",
        "--heads",
        "2",
        "--max-repeats",
        "1",
        "--variants",
        "head_by_head",
        "rpe_full",
        "--full-max-tokens",
        "16",
        "--out",
        str(tmp_path),
    )
    assert attention.run(args) == 0
    data = json.loads((tmp_path / "attention.json").read_text())
    rows = {(r["variant"], r["tokens"]): r for r in data["rows"]}
    assert {v for v, _ in rows} == {"plain", "head_by_head", "rpe_full"}  # plain always added
    assert rows[("plain", 16)]["time_ratio"] == 1.0
    hbh = rows[("head_by_head", 32)]
    # Rotations add only the small pose @ weights matmul of the tables (forward + recompute).
    assert 1.0 < hbh["flops"] / rows[("plain", 32)]["flops"] < 1.1
    assert hbh["peak_bytes"] > 0 and hbh["saved_bytes"] > 0
    assert rows[("rpe_full", 16)]["peak_ratio"] > 1.0
    assert "full-max-tokens" in rows[("rpe_full", 32)]["skipped"]
    with (tmp_path / "attention.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 6
    md = (tmp_path / "attention.md").read_text()
    assert "head_by_head" in md and "Skipped cases" in md
    assert (tmp_path / "attention.png").stat().st_size > 10_000

    again = parse("--from-json", str(tmp_path / "attention.json"), "--out", str(tmp_path / "re"))
    assert attention.run(again) == 0
    assert json.loads((tmp_path / "re" / "attention.json").read_text())["rows"] == data["rows"]
