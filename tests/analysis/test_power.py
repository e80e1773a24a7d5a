"""Power analysis: spreads recovered from synthetic seeds, and the scene counts they imply."""

from __future__ import annotations

import csv
import math
import random
from pathlib import Path

from drope_traj.analysis import power
from drope_traj.bench.cli import standalone


def _write(path: Path, values: dict[str, float]) -> Path:
    with open(path, "w", newline="") as fh:
        from drope_traj.analysis.paired import COLUMNS

        cols = sorted({c for c, _, _ in power.METRICS} | {c for c, _ in COLUMNS})
        w = csv.DictWriter(fh, fieldnames=["scenario_id", *cols])
        w.writeheader()
        for sid, v in values.items():
            w.writerow({"scenario_id": sid, **dict.fromkeys(cols, v)})
    return path


def test_spreads_recover_scene_and_seed_noise(tmp_path: Path) -> None:
    rng = random.Random(0)
    scenes = {f"s{i}": rng.gauss(2.0, 0.5) for i in range(4000)}  # shared scene difficulty
    runs = []
    for _ in range(6):
        offset = rng.gauss(0.0, 0.05)  # sigma_seed = 0.05
        runs.append({s: {"m": v + offset + rng.gauss(0.0, 0.1)} for s, v in scenes.items()})
    s = power.spreads(runs, "m")
    assert s["scenes"] == 4000 and s["seeds"] == 6
    assert math.isclose(s["sigma_scene"], 0.1 * math.sqrt(2), rel_tol=0.05)
    assert 0.02 < s["sigma_seed"] < 0.1


def test_scenes_needed_follows_the_variance_formula() -> None:
    # no seed noise: N = sigma^2 (z95 + z80)^2 / (n delta^2)
    n = power.scenes_needed(0.1, 0.0, 1.0, seeds=1)
    assert n == math.ceil((power.Z_95 + power.Z_POWER) ** 2 / 0.01)
    assert power.scenes_needed(0.1, 0.0, 1.0, seeds=4) == math.ceil(n / 4)
    assert (
        power.scenes_needed(0.01, 0.1, 1.0, seeds=2) == math.inf
    )  # the seed term alone is too big


def test_cli_writes_a_table(tmp_path: Path) -> None:
    rng = random.Random(1)
    a = _write(tmp_path / "a.csv", {f"s{i}": 2 + rng.random() for i in range(40)})
    b = _write(tmp_path / "b.csv", {f"s{i}": 2 + rng.random() for i in range(40)})
    assert standalone(power, [str(a), str(b), "--out", str(tmp_path / "p")]) == 0
    text = (tmp_path / "p.md").read_text()
    assert "head-by-head vs" in text and "rpe" in text and "intra_head" in text
    assert (tmp_path / "p.json").is_file()


def test_paired_differences_on_shared_scenes(tmp_path: Path) -> None:
    from drope_traj.analysis import paired

    a = _write(tmp_path / "a.csv", {f"s{i}": float(i) for i in range(10)})
    b = _write(tmp_path / "b.csv", {f"s{i}": float(i) + 0.5 + 0.01 * (i % 2) for i in range(1, 12)})
    n, rows = paired.paired_rows(power.read_per_scenario(a), power.read_per_scenario(b))
    assert n == 9  # s1..s9
    row = rows[0]
    assert abs(row["delta"] - (0.5 + 0.01 * 5 / 9)) < 1e-9 and row["resolved"]
    assert standalone(paired, [str(a), str(b), "--out", str(tmp_path / "p")]) == 0
    assert "B − A" in (tmp_path / "p.md").read_text()
