"""Table 2 assembled from per-job folders: gaps closed, paired intervals, the frame test."""

from __future__ import annotations

import csv
import json
import math
import random
from pathlib import Path

import pytest

from drope_traj.analysis import table2
from drope_traj.analysis.paired import COLUMNS
from drope_traj.bench.cli import standalone

SCENES = [f"scene{i:03d}" for i in range(40)]


def _job(
    root: Path,
    name: str,
    variant: str,
    seed: int,
    model: dict[str, float],
    frame_shift: float | None = None,
    noise: float = 0.01,
) -> None:
    """A job folder whose every column is ``base + noise``; CV sits at 0.5, the log at 0.9."""
    rng = random.Random(f"{name}")
    folder = root / name
    folder.mkdir(parents=True)
    (folder / "job.json").write_text(json.dumps({"variant": variant, "seed": seed, "step": 1200}))
    cols = [c for c, _ in COLUMNS]

    def write(path: Path, shift: float) -> None:
        with open(path, "w", newline="") as fh:
            fields = ["scenario_id", *cols, *(f"{p}{c}" for p in ("cv_", "log_") for c in cols)]
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            for i, sid in enumerate(SCENES):
                hard = 0.05 * math.sin(i)  # scene difficulty, shared by every job
                row = {"scenario_id": sid}
                for c in cols:
                    row[c] = model.get(c, 0.7) + hard + shift + rng.gauss(0.0, noise)
                    row["cv_" + c] = 0.5 + hard
                    row["log_" + c] = 0.9 + hard
                w.writerow(row)

    write(folder / "per_scenario.csv", 0.0)
    if frame_shift is not None:
        write(folder / "frame_per_scenario.csv", frame_shift)


def test_variants_get_gaps_closed_and_paired_differences_with_the_seed_term(
    tmp_path: Path,
) -> None:
    _job(tmp_path, "head_by_head_s0", "head_by_head", 0, {"metametric": 0.70})
    _job(tmp_path, "head_by_head_s1", "head_by_head", 1, {"metametric": 0.72})
    _job(tmp_path, "intra_head_s0", "intra_head", 0, {"metametric": 0.60})
    jobs = table2.load_jobs(tmp_path)
    rows = {r["variant"]: r for r in table2.variant_rows(jobs)}
    assert list(rows) == ["intra_head", "head_by_head"]  # paper order
    assert rows["head_by_head"]["seeds"] == 2
    # (0.71 - 0.5) / (0.9 - 0.5) averaged over the two seeds; the scene term cancels
    assert math.isclose(rows["head_by_head"]["gap_metametric"], 0.525, abs_tol=0.02)
    assert math.isclose(rows["intra_head"]["gap_metametric"], 0.25, abs_tol=0.02)

    paired = [r for r in table2.reference_rows(jobs) if r["column"] == "metametric"]
    (row,) = paired
    assert math.isclose(row["delta"], -0.11, abs_tol=0.01)
    # the two reference seeds differ by 0.02: a seed term is measured and widens the interval
    assert row["sigma_seed"] > 0.005 and row["half_width"] > 1.96 * row["sigma_seed"]
    assert row["resolved"] and row["reference_seeds"] == 2
    # the paper's gap is taken as it is for the buckets and marked against the interval
    from drope_traj.analysis.sweeps import PAPER_TABLE2

    kin = next(r for r in table2.reference_rows(jobs) if r["column"] == "kinematic_metrics")
    paper = PAPER_TABLE2["intra_head"]["kinematic_metrics"]
    paper -= PAPER_TABLE2["head_by_head"]["kinematic_metrics"]
    assert math.isclose(kin["paper_gap"], paper)
    assert kin["paper_inside"] is (abs(paper - kin["delta"]) <= kin["half_width"])
    # minADE: the paper's relative gap applied to this setting's level
    ade = next(
        r for r in table2.reference_rows(jobs) if r["column"] == "min_average_displacement_error"
    )
    relative = PAPER_TABLE2["intra_head"]["minADE"] / PAPER_TABLE2["head_by_head"]["minADE"] - 1
    assert math.isclose(ade["paper_gap"], relative * 0.7, rel_tol=0.05)


def test_the_frame_test_is_paired_over_scenes_without_a_seed_term(tmp_path: Path) -> None:
    _job(tmp_path, "head_by_head_s0", "head_by_head", 0, {}, frame_shift=-0.002, noise=0.0)
    _job(tmp_path, "scene_centric_s0", "scene_centric", 0, {}, frame_shift=-0.08, noise=0.01)
    rows = {
        r["variant"]: r
        for r in table2.frame_rows(table2.load_jobs(tmp_path))
        if r["column"] == "metametric"
    }
    assert math.isclose(rows["scene_centric"]["delta"], -0.08, abs_tol=0.01)
    assert rows["scene_centric"]["resolved"] and rows["scene_centric"]["scenes"] == len(SCENES)
    assert math.isclose(rows["head_by_head"]["delta"], -0.002, abs_tol=1e-9)


def test_the_report_files_are_written(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    _job(runs, "head_by_head_s0", "head_by_head", 0, {}, frame_shift=0.0)
    _job(runs, "rope_only_s0", "rope_only", 0, {"metametric": 0.69})
    out = tmp_path / "table2"
    notes = tmp_path / "notes.md"
    notes.write_text("## Reading\nby hand\n")
    assert standalone(table2, [str(runs), "--out", str(out), "--notes", str(notes)]) == 0
    text = out.with_suffix(".md").read_text()
    assert "`rope_only`" in text and "scene noise only" in text
    assert text.endswith("## Reading\nby hand\n") and f"--notes {notes}" in text
    assert out.with_suffix(".png").stat().st_size > 0 and "](table2.png)" in text
    with open(out.with_suffix(".csv"), newline="") as fh:
        tables = {r["table"] for r in csv.DictReader(fh)}
    assert tables == {"variant", "paired", "frame"}


def test_two_settings_make_one_report_with_a_section_and_a_figure_row_each(
    tmp_path: Path,
) -> None:
    for setting, level in (("paper", 0.68), ("project", 0.72)):
        _job(tmp_path / setting, "head_by_head_s0", "head_by_head", 0, {"metametric": level})
        _job(tmp_path / setting, "head_by_head_s1", "head_by_head", 1, {"metametric": level})
        _job(tmp_path / setting, "rpe_s0", "rpe", 0, {"metametric": level - 0.05}, frame_shift=0)
    out = tmp_path / "ablation"
    specs = [f"{s}={tmp_path / s}" for s in ("paper", "project")]
    assert standalone(table2, [*specs, "--out", str(out)]) == 0
    text = out.with_suffix(".md").read_text()
    assert "Settings: `paper`, `project`" in text
    paper, project = text.index("## Setting `paper`"), text.index("## Setting `project`")
    assert paper < project and text.count("### Paired against `head_by_head`") == 2
    with open(out.with_suffix(".csv"), newline="") as fh:
        rows = list(csv.DictReader(fh))
    gaps = {
        r["setting"]: float(r["gap_metametric"])
        for r in rows
        if r["table"] == "variant" and r["variant"] == "head_by_head"
    }
    assert math.isclose(gaps["paper"], 0.45, abs_tol=0.02)
    assert math.isclose(gaps["project"], 0.55, abs_tol=0.02)
    payload = json.loads(out.with_suffix(".json").read_text())
    assert set(payload["settings"]) == {"paper", "project"}
    assert len(payload["settings"]["paper"]["frame"]) > 0
    from PIL import Image

    with Image.open(out.with_suffix(".png")) as png:
        assert png.height > png.width / 2  # two rows of panels
    with pytest.raises(SystemExit, match="distinct labels"):
        standalone(table2, [str(tmp_path / "paper"), f"b={tmp_path / 'project'}"])


def test_summary_numbers_are_seed_averaged_and_missing_ones_stay_empty(tmp_path: Path) -> None:
    for seed, ade in ((0, 1.0), (1, 1.2)):
        _job(tmp_path, f"head_by_head_s{seed}", "head_by_head", seed, {})
        meta_file = tmp_path / f"head_by_head_s{seed}" / "job.json"
        meta = json.loads(meta_file.read_text())
        meta["summary"] = {"agent_minADE": ade, "lane_offset_8s": 2.0}
        meta_file.write_text(json.dumps(meta))
    _job(tmp_path, "rope_only_s0", "rope_only", 0, {})  # evaluated before the summary existed
    jobs = table2.load_jobs(tmp_path)
    rows = {r["variant"]: r for r in table2.variant_rows(jobs)}
    assert math.isclose(rows["head_by_head"]["agent_minADE"], 1.1)
    assert math.isnan(rows["rope_only"]["agent_minADE"])
    setting = table2.Setting(None, tmp_path, jobs, list(rows.values()), [], [])
    text = table2.markdown([setting], "cmd")
    assert "| 1.100 |" in text and "| 2.00 |" in text and "| — |" in text


def test_a_job_folder_without_scores_is_named(tmp_path: Path) -> None:
    folder = tmp_path / "rpe_s0"
    folder.mkdir()
    (folder / "job.json").write_text(json.dumps({"variant": "rpe", "seed": 0}))
    with pytest.raises(SystemExit, match="rpe_s0"):
        table2.load_jobs(tmp_path)
    with pytest.raises(SystemExit, match="no job.json"):
        table2.load_jobs(tmp_path / "missing")
