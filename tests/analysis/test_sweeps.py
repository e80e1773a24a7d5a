"""The multirun reader: metric sources, mean ± std over seeds, the ablation table CLI."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from drope_traj.analysis import sweeps
from drope_traj.bench.cli import standalone
from tests.analysis.fake_sweep import final_values, write_fake_sweep


@pytest.fixture
def sweep(tmp_path: Path) -> Path:
    return write_fake_sweep(
        tmp_path / "multirun", ["rpe", "head_by_head"], [0, 1, 2], csv_only=(1,)
    )


def test_every_job_is_found_with_its_variant_seed_and_source(sweep: Path) -> None:
    runs = sweeps.load_sweep([sweep])
    assert [(r.variant, r.seed) for r in runs] == [
        ("rpe", 0),
        ("rpe", 1),
        ("rpe", 2),
        ("head_by_head", 0),
        ("head_by_head", 1),
        ("head_by_head", 2),
    ]
    assert runs[1].source == "csv/version_0/metrics.csv" and "epoch" not in runs[1].metrics
    assert runs[1].metrics["test/minADE"] == pytest.approx(final_values(0, 1)["test/minADE"])
    assert runs[0].source == "metrics.json"
    assert runs[0].overrides == ["model/net/attention=rpe", "seed=0"]
    assert sweeps.stage_of(runs) == "test"


def test_csv_log_gives_the_last_value_of_each_metric(sweep: Path) -> None:
    rows = sweeps.read_csv_log(sweeps.csv_logs(sweep / "0")[-1])
    assert [r["step"] for r in rows if "train/loss" in r] == [0, 10, 20]
    assert sweeps.last_values(rows)["test/minADE"] == pytest.approx(
        final_values(0, 0)["test/minADE"]
    )


def test_summary_is_mean_and_sample_std_over_seeds(sweep: Path) -> None:
    table = sweeps.summarise(sweeps.load_sweep([sweep]), "test")
    expected = [final_values(1, s)["test/minADE"] for s in (0, 1, 2)]
    cell = table["head_by_head"]["minADE"]
    assert cell.n == 3
    assert cell.mean == pytest.approx(statistics.fmean(expected))
    assert cell.std == pytest.approx(statistics.stdev(expected))
    assert str(cell) == f"{cell.mean:.4f} ± {cell.std:.4f}"


def test_paired_deltas_subtract_the_reference_seed_by_seed(sweep: Path) -> None:
    runs = sweeps.load_sweep([sweep])
    deltas = sweeps.paired_deltas(runs, "test", "minADE", reference="head_by_head")
    assert list(deltas) == ["rpe"]
    # fake minADE = 1 + 0.5 * variant_index + 0.01 * seed: rpe is index 0, head_by_head index 1
    assert (
        deltas["rpe"].n == 3
        and deltas["rpe"].mean == pytest.approx(-0.5)
        and deltas["rpe"].std == pytest.approx(0.0)
    )
    assert sweeps.paired_deltas(runs, "test", "minADE", reference="absent") == {}


def test_paper_variants_come_first(tmp_path: Path) -> None:
    runs = sweeps.load_sweep(
        [write_fake_sweep(tmp_path / "m", ["value_transport", "head_by_head", "rpe"], [0])]
    )
    assert sweeps.variants_in_order(runs) == ["rpe", "head_by_head", "value_transport"]


def test_cli_writes_markdown_and_csv(sweep: Path, tmp_path: Path) -> None:
    preamble = tmp_path / "pre.md"
    preamble.write_text("# Ablation\n\nCommand: `drope-train -m experiment=paper_ablation`\n")
    assert (
        standalone(
            sweeps,
            [str(sweep), "--out", str(tmp_path / "out" / "ablation"), "--preamble", str(preamble)],
        )
        == 0
    )
    md = (tmp_path / "out" / "ablation.md").read_text()
    assert (
        md.startswith("# Ablation") and "| `rpe` | 0,1,2 |" in md and "1.3745" in md
    )  # ours, then the paper's
    assert "| `rpe` | 3 | -0.5000 ± 0.0000 |" in md  # paired with head_by_head
    assert "| `multirun/0` | `rpe` | 0 |" in md and "(ablation.png)" in md
    assert (tmp_path / "out" / "ablation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = (tmp_path / "out" / "ablation.csv").read_text().splitlines()
    assert len(lines) == 7 and lines[0].startswith("run,variant,seed,test/minADE")


def test_jobs_without_metrics_are_listed_but_not_counted(sweep: Path, tmp_path: Path) -> None:
    (sweep / "2" / "metrics.json").unlink()  # rpe seed 2: as if the job had been killed
    for log in sweeps.csv_logs(sweep / "2"):
        log.unlink()
    md = sweeps.ablation_markdown(sweeps.load_sweep([sweep]), "test")
    assert "| `rpe` | 0,1 |" in md and "| `multirun/2` | `rpe` | 2 |" in md
    assert "none (job failed or still running)" in md


def test_missing_folder_is_named(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nowhere"):
        sweeps.find_runs([tmp_path / "nowhere"])


def test_a_real_offline_wandb_run_is_not_a_metric_source(sweep: Path) -> None:
    """The installed wandb writes an offline run's summary only into its binary ``run-<id>.wandb``
    log, which the reader does not parse: a job that logged to W&B alone has no metrics. If this
    fails, wandb writes ``files/wandb-summary.json`` again and the reader could read it."""
    job = sweep / "2"
    (job / "metrics.json").unlink()
    for log in sweeps.csv_logs(job):
        log.unlink()
    script = (
        "import sys, wandb\n"
        "run = wandb.init(mode='offline', dir=sys.argv[1], project='p',\n"
        "                 settings=wandb.Settings(console='off', silent=True))\n"
        "for i in range(3):\n"
        "    run.log({'test/minADE': 1.0 + i})\n"
        "run.finish()\n"
    )
    subprocess.run(
        [sys.executable, "-c", script, str(job)],
        check=True,
        timeout=60,
        env={**os.environ, "WANDB_SILENT": "true"},
    )
    (offline,) = (job / "wandb").glob("offline-run-*")
    assert list(offline.glob("run-*.wandb")) and not list(offline.rglob("wandb-summary.json"))
    assert sweeps.wandb_runs(job) == [offline]  # listed for `wandb sync`, not read
    run = sweeps.load_run(job)
    assert run.metrics == {} and run.source == ""
