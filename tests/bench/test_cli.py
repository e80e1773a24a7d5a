"""``drope-bench``: one pattern for every suite, benchmark or statistics."""

from __future__ import annotations

import subprocess
import sys
from importlib import import_module
from pathlib import Path

import pytest

from drope_traj.analysis import paired
from drope_traj.bench import cli


def test_every_suite_module_has_the_two_functions() -> None:
    assert not set(cli.BENCHMARKS) & set(cli.ANALYSES)
    for name in cli.SUITES:
        module = import_module(cli.module_name(name))
        assert callable(module.add_arguments) and callable(module.run), name
    assert cli.module_name("train-step") == "drope_traj.bench.train_step"
    assert cli.module_name("learning-curve") == "drope_traj.analysis.learning_curve"


def _csv(path: Path, shift: float) -> Path:
    columns = [c for c, _ in paired.COLUMNS]
    lines = ["scenario_id," + ",".join(columns)]
    lines += [
        f"s{i}," + ",".join(str(i + shift + 0.01 * (i % 3)) for _ in columns) for i in range(6)
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_suite_records_how_it_was_called(tmp_path: Path) -> None:
    a, b = _csv(tmp_path / "a.csv", 0.0), _csv(tmp_path / "b.csv", 0.5)
    out = tmp_path / "p"
    # options and positionals in any order, under drope-bench and as python -m alike
    assert cli.main(["paired", "--out", str(out), str(a), str(b)]) == 0
    assert (
        f"Command: `drope-bench paired {a} {b} --out {out}`" in out.with_suffix(".md").read_text()
    )
    assert cli.standalone(paired, [str(a), str(b), "--out", str(out)]) == 0
    text = out.with_suffix(".md").read_text()
    assert f"Command: `python -m drope_traj.analysis.paired {a} {b} --out {out}`" in text


def test_unknown_suite_and_bad_arguments_are_usage_errors(capsys) -> None:
    with pytest.raises(SystemExit) as err:
        cli.main(["nope"])
    assert err.value.code == 2 and "invalid choice" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        cli.main(["power", "only_one.csv"])
    assert err.value.code == 2 and "at least two seeds" in capsys.readouterr().err


def test_an_analysis_module_runs_as_python_m() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "drope_traj.analysis.table2", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0 and "usage: python -m drope_traj.analysis.table2" in result.stdout
