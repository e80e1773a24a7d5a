"""Issue 31 items 5-6: equivalence (TOST) beside difference, and the frame test under Holm."""

from __future__ import annotations

import math
from pathlib import Path

from drope_traj.analysis import table2
from tests.analysis.test_table2 import _job


def test_tost_says_equivalent_only_when_the_90_interval_lies_inside_the_margin() -> None:
    # a difference of 0.002 with a 95 % half-width of 0.006: 90 % reaches 0.002 + 0.00504 < 0.01
    se = 0.006 / table2.Z_95
    assert abs(0.002) + table2.Z_90 * se <= table2.EQUIVALENCE_MARGINS["metametric"]
    # with a half-width of 0.012 the same difference is neither equivalent nor resolved
    se = 0.012 / table2.Z_95
    assert abs(0.002) + table2.Z_90 * se > table2.EQUIVALENCE_MARGINS["metametric"]


def test_holm_keeps_a_strong_result_and_drops_a_chance_one() -> None:
    p = [1e-6, 0.03, 0.5, 0.9] + [0.8] * 46  # one real effect, one raw "p < 0.05" of fifty
    kept = table2.holm(p, 0.05)
    assert kept[0] and not kept[1] and sum(kept) == 1
    assert table2.holm([0.01, 0.04], 0.05) == [True, True]  # 0.01 <= 0.025, then 0.04 <= 0.05
    assert math.isclose(table2.two_sided_p(1.96, 1.96), 0.05, rel_tol=1e-4)


def test_table_marks_equivalence_mde_and_holm(tmp_path: Path) -> None:
    for seed, level in ((0, 0.70), (1, 0.701)):
        _job(
            tmp_path,
            f"head_by_head_s{seed}",
            "head_by_head",
            seed,
            {"metametric": level},
            frame_shift=0.0,
            noise=0.002,
        )
    _job(
        tmp_path,
        "intra_head_s0",
        "intra_head",
        0,
        {"metametric": 0.701},
        frame_shift=0.0,
        noise=0.002,
    )
    _job(tmp_path, "rpe_s0", "rpe", 0, {"metametric": 0.60}, frame_shift=-0.05, noise=0.002)
    jobs = table2.load_jobs(tmp_path)
    paired = {(r["variant"], r["column"]): r for r in table2.reference_rows(jobs)}
    intra, rpe = paired["intra_head", "metametric"], paired["rpe", "metametric"]
    assert intra["equivalent"] and not intra["resolved"]
    assert rpe["resolved"] and not rpe["equivalent"]
    assert 0 < intra["mde"] < 0.01 and math.isclose(
        intra["mde"], (table2.Z_95 + table2.Z_POWER) * intra["half_width"] / table2.Z_95
    )
    frame = {(r["variant"], r["column"]): r for r in table2.frame_rows(jobs)}
    assert frame["rpe", "metametric"]["resolved_holm"]
    assert sum(r["resolved_holm"] for r in frame.values()) <= sum(
        r["resolved"] for r in frame.values()
    )  # Holm only ever takes a raw "resolved" back
    text = table2.markdown([table2.Setting.from_folder(None, tmp_path)], "cmd")
    assert (
        "- `intra_head` against `head_by_head`: equivalent within realism meta-metric ↑ (±0.01)"
        in text
    )
    assert "resolved (Holm)" in text and "| MDE |" in text


def test_one_reference_seed_judges_no_equivalence(tmp_path: Path) -> None:
    _job(tmp_path, "head_by_head_s0", "head_by_head", 0, {"metametric": 0.70}, noise=0.002)
    _job(tmp_path, "intra_head_s0", "intra_head", 0, {"metametric": 0.701}, noise=0.002)
    jobs = table2.load_jobs(tmp_path)
    paired = table2.reference_rows(jobs)
    assert all(r["equivalent"] is None for r in paired)
    (line,) = table2.equivalence_lines(paired)
    assert "not judged" in line and "one seed" in line
