"""Table 2 from converged models, assembled from one folder per trained variant and seed.

A converged model of the ``converge`` setting costs ~35 minutes of this machine per rotary variant
(RPE: ~18x that), so the sweep spans several working sessions. Each job therefore leaves a small,
committed folder under ``results/table2/runs/<variant>_s<seed>/``:

- ``job.json``: ``variant``, ``seed``, ``step`` and the exact ``train`` / ``eval`` / ``frame``
  commands (plus anything else worth keeping, e.g. wall times), and optionally ``summary``:
  whole-split numbers of the evaluation's ``metrics.json`` (:data:`SUMMARY_KEYS`: the per-agent
  2 Hz minADE, the lane offset after 8 s);
- ``per_scenario.csv``: ``drope-eval``'s per-scene scores on the test scenes;
- ``frame_per_scenario.csv`` (optional): the same checkpoint and scenes with
  ``model.random_frame_shift`` (item 6 of the issue: what reading the global frame costs).

From those this builds, against the reference variant (head-by-head):

- per variant: realism and gap closed between constant velocity and the log (per seed, then
  averaged), the buckets, WOSAC minADE (the headline, scene-level at 10 Hz) and the per-agent
  2 Hz one, collision and off-road rates, the lane offset;
- paired differences over the shared scenes, with a 95 % interval
  ``1.96 * sqrt(var_scene / N + sigma_seed^2 (1 / n_v + 1 / n_ref))``: ``var_scene`` from the
  per-scene differences of the seed-averaged scores, ``sigma_seed`` the reference's seed spread
  (:func:`drope_traj.analysis.power.spreads`, needs >= 2 reference seeds; with one the interval
  holds scene noise only and the table says so); the paper's gap, scaled as in ``power``, is marked
  inside or outside it;
- the frame test per variant: frame-shifted minus plain, paired over scenes (same weights, so no
  seed term).

Usage (one table, or one per setting with ``LABEL=PATH``)::

    python -m drope_traj.analysis.table2 results/table2/runs --out results/ablation \\
        --notes results/table2/notes.md
    python -m drope_traj.analysis.table2 paper=results/table2_paper/runs \\
        project=results/table2_project/runs --out results/ablation
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from drope_traj.analysis.paired import COLUMNS, paired_rows
from drope_traj.analysis.power import Z_95, Z_POWER, read_per_scenario, spreads
from drope_traj.analysis.sweeps import PAPER_TABLE2, REFERENCE_VARIANT, in_variant_order
from drope_traj.bench.common import emit_report, save_figure
from drope_traj.core.fileio import atomic_write_json, write_csv
from drope_traj.metrics.keys import BUCKET_FIELDS, COLLISION_RATE, META, MIN_ADE, OFFROAD_RATE
from drope_traj.metrics.reference import gap_closed

if TYPE_CHECKING:
    from matplotlib.figure import Figure

JOB_FILE = "job.json"
SCORES_FILE = "per_scenario.csv"
FRAME_FILE = "frame_per_scenario.csv"
#: Buckets whose gap closed the variant table shows, beside the meta-metric's.
GAP_COLUMNS = (META, *BUCKET_FIELDS)
#: ``per_scenario.csv`` column -> paper Table-2 key, for the paper's gaps.
PAPER_KEYS = {MIN_ADE: "minADE", **{bucket: bucket for bucket in BUCKET_FIELDS}}

#: Equivalence margins (TOST): a variant is "equivalent to the reference within ±margin" on a
#: column when the 90 % interval of its paired difference lies inside ±margin (two one-sided
#: tests at 5 %). Realism and its buckets: 0.01 (the size of the paper's largest bucket gap);
#: WOSAC minADE: 0.1 m; the rates: 0.01 (one point).
EQUIVALENCE_MARGINS = {
    META: 0.01,
    **dict.fromkeys(BUCKET_FIELDS, 0.01),
    MIN_ADE: 0.1,
    COLLISION_RATE: 0.01,
    OFFROAD_RATE: 0.01,
}
#: z of a one-sided 5 % test: the 90 % interval of TOST.
Z_90 = 1.644854
#: Family-wise error rate of the frame test's Holm correction.
FRAME_ALPHA = 0.05
#: Efficiency figures a job folder may carry in ``job.json["efficiency"]`` (from
#: ``drope-bench train-step --memory`` on the job's setting): seed-averaged only.
EFFICIENCY_KEYS = ("step_s", "peak_train_mib")

#: Whole-split numbers a job folder may carry in ``job.json["summary"]`` (copied from the
#: evaluation's ``metrics.json``, which has no per-scene rows for them): seed-averaged only.
SUMMARY_KEYS = {
    "agent_minADE": "test/agent_minADE",  # per-agent 2 Hz minimum, the second minADE column
    "cv_agent_minADE": "test/cv_agent_minADE",
    "lane_offset_8s": "test/lane_offset_8s",  # drift off the lane after 8 s (model.lane_offset)
    "own_lane_offset_4s": "test/own_lane_offset_4s",  # from the log's own lanes (OwnLaneOffset)
}

Scores = dict[str, dict[str, float]]  # scenario id -> column -> value


@dataclass
class Job:
    """One trained variant and seed, scored on the test scenes."""

    name: str
    variant: str
    seed: int
    scores: Scores
    frame: Scores | None
    meta: dict


def load_jobs(root: Path) -> list[Job]:
    """Every ``<root>/*/job.json`` with its scores; a malformed folder is an error naming it."""
    jobs = []
    for job_file in sorted(root.glob(f"*/{JOB_FILE}")):
        folder = job_file.parent
        meta = json.loads(job_file.read_text())
        missing = [k for k in ("variant", "seed") if k not in meta]
        if missing:
            raise SystemExit(f"table2: {job_file} lacks {missing}")
        if not (folder / SCORES_FILE).is_file():
            raise SystemExit(f"table2: {folder} has {JOB_FILE} but no {SCORES_FILE}")
        frame = folder / FRAME_FILE
        jobs.append(
            Job(
                folder.name,
                str(meta["variant"]),
                int(meta["seed"]),
                read_per_scenario(folder / SCORES_FILE),
                read_per_scenario(frame) if frame.is_file() else None,
                meta,
            )
        )
    if not jobs:
        raise SystemExit(f"table2: no {JOB_FILE} under {root}")
    return jobs


def variants_of(jobs: Sequence[Job]) -> list[str]:
    return in_variant_order(j.variant for j in jobs)


def _mean(scores: Scores, column: str) -> float:
    values = [row[column] for row in scores.values() if math.isfinite(row[column])]
    return statistics.fmean(values) if values else math.nan


def _gap_closed_of_means(scores: Scores, column: str) -> float:
    """:func:`~drope_traj.metrics.reference.gap_closed`, (model - CV) / (log - CV), of the scene
    means of ``column``."""
    return gap_closed(*(_mean(scores, p + column) for p in ("", "cv_", "log_")))


def variant_rows(jobs: Sequence[Job]) -> list[dict]:
    """Per variant: seed-averaged scores and gaps closed."""
    rows = []
    for variant in variants_of(jobs):
        mine = [j for j in jobs if j.variant == variant]
        row: dict = {"variant": variant, "seeds": len(mine), "scenes": len(mine[0].scores)}
        for column, _ in COLUMNS:
            row[column] = _mean_of(mine, column)
        for prefix in ("cv_", "log_"):
            row[prefix + "metametric"] = _mean_of(mine, prefix + "metametric")
        for column in GAP_COLUMNS:
            row["gap_" + column] = statistics.fmean(
                _gap_closed_of_means(j.scores, column) for j in mine
            )
        for key in EFFICIENCY_KEYS:
            row[key] = _meta_mean(mine, "efficiency", key)
        for key in SUMMARY_KEYS:
            row[key] = _meta_mean(mine, "summary", key)
        rows.append(row)
    return rows


def _seed_averaged(tables: Sequence[Scores], scenes: Sequence[str]) -> Scores:
    """Per scene, every :data:`COLUMNS` score averaged over the seeds' tables."""
    columns = [c for c, _ in COLUMNS]
    return {s: {c: statistics.fmean(t[s][c] for t in tables) for c in columns} for s in scenes}


def reference_rows(jobs: Sequence[Job], reference: str = REFERENCE_VARIANT) -> list[dict]:
    """Every other variant minus ``reference``, paired over the scenes all their jobs scored."""
    ref = [j for j in jobs if j.variant == reference]
    if not ref:
        return []
    rows = []
    for variant in variants_of(jobs):
        if variant == reference:
            continue
        mine = [j for j in jobs if j.variant == variant]
        scenes = sorted(set.intersection(*(set(j.scores) for j in (*ref, *mine))))
        if len(scenes) < 2:
            raise SystemExit(f"table2: {variant} and {reference} share fewer than 2 scenes")
        n, by_scene = paired_rows(
            _seed_averaged([j.scores for j in ref], scenes),
            _seed_averaged([j.scores for j in mine], scenes),
        )  # variant - reference, scene noise only
        for (column, label), r in zip(COLUMNS, by_scene, strict=True):
            sigma_seed = (
                spreads([j.scores for j in ref], column)["sigma_seed"] if len(ref) > 1 else 0.0
            )
            seed_var = sigma_seed**2 * (1 / len(mine) + 1 / len(ref))
            delta = r["delta"]
            half = Z_95 * math.sqrt((r["half_width"] / Z_95) ** 2 + seed_var)
            paper = _paper_gap(variant, reference, column, _mean_of(ref, column))
            margin = EQUIVALENCE_MARGINS.get(column, math.nan)
            rows.append(
                {
                    "variant": variant,
                    "metric": label,
                    "column": column,
                    "seeds": len(mine),
                    "reference_seeds": len(ref),
                    "scenes": n,
                    "delta": delta,
                    "half_width": half,
                    "sigma_seed": sigma_seed,
                    "resolved": abs(delta) > half,
                    # the smallest true difference this comparison finds 80 % of the time
                    "mde": (Z_95 + Z_POWER) * half / Z_95,
                    "margin": margin,
                    # a claim of sameness needs the seed spread in the interval: >= 2 ref seeds
                    "equivalent": (
                        abs(delta) + Z_90 * half / Z_95 <= margin if len(ref) > 1 else None
                    ),
                    "paper_gap": paper,
                    "paper_inside": abs(paper - delta) <= half if math.isfinite(paper) else None,
                }
            )
    return rows


def _meta_mean(jobs: Sequence[Job], section: str, key: str) -> float:
    """Seed mean of ``job.json[section][key]``; NaN if any job lacks it."""
    values = [float(j.meta.get(section, {}).get(key, math.nan)) for j in jobs]
    return statistics.fmean(values) if all(math.isfinite(v) for v in values) else math.nan


def _mean_of(jobs: Sequence[Job], column: str) -> float:
    return statistics.fmean(_mean(j.scores, column) for j in jobs)


def _paper_gap(variant: str, reference: str, column: str, level: float) -> float:
    """The paper's ``variant - reference`` in this setting's units (minADE relative to the
    reference's level, buckets as they are); NaN where the paper has no such row."""
    key = PAPER_KEYS.get(column)
    if key is None or variant not in PAPER_TABLE2 or reference not in PAPER_TABLE2:
        return math.nan
    gap = PAPER_TABLE2[variant][key] - PAPER_TABLE2[reference][key]
    return gap / PAPER_TABLE2[reference][key] * level if key == "minADE" else gap


def frame_rows(jobs: Sequence[Job]) -> list[dict]:
    """Per variant with frame-test scores: frame-shifted minus plain, paired over scenes."""
    rows = []
    for variant in variants_of(jobs):
        mine = [j for j in jobs if j.variant == variant and j.frame is not None]
        if not mine:
            continue
        scenes = sorted(set.intersection(*(set(j.scores) & set(j.frame) for j in mine)))
        n, by_scene = paired_rows(
            _seed_averaged([j.scores for j in mine], scenes),
            _seed_averaged([j.frame for j in mine], scenes),
        )  # frame-shifted - plain
        for (column, label), r in zip(COLUMNS, by_scene, strict=True):
            rows.append(
                {
                    "variant": variant,
                    "metric": label,
                    "column": column,
                    "seeds": len(mine),
                    "scenes": n,
                    "delta": r["delta"],
                    "half_width": r["half_width"],
                    "resolved": r["resolved"],
                    "p": two_sided_p(r["delta"], r["half_width"]),
                }
            )
    for r, kept in zip(rows, holm([r["p"] for r in rows], FRAME_ALPHA), strict=True):
        r["resolved_holm"] = kept
    return rows


def two_sided_p(delta: float, half_width: float) -> float:
    """Two-sided p-value of a normal difference with 95 % half-width ``half_width``."""
    if not half_width > 0:
        return 0.0 if delta != 0 else 1.0
    return math.erfc(abs(delta) / (half_width / Z_95) / math.sqrt(2.0))


def holm(p_values: Sequence[float], alpha: float) -> list[bool]:
    """Holm's step-down rejections at family-wise error ``alpha``, in the input's order.

    The frame test compares every variant on every column (~50 tests): a raw 95 % interval that
    excludes 0 once in twenty is what chance gives; Holm's correction keeps the chance of any
    false "resolved" at ``alpha``.
    """
    order = sorted(range(len(p_values)), key=lambda i: p_values[i])
    rejected = [False] * len(p_values)
    for rank, i in enumerate(order):
        if p_values[i] > alpha / (len(p_values) - rank):
            break
        rejected[i] = True
    return rejected


def _verdict(value: bool | None) -> str:
    return {None: "—", True: "yes", False: "no"}[value]


def equivalence_lines(paired: Sequence[dict]) -> list[str]:
    """One sentence per variant: where it is equivalent to the reference, where it differs."""
    if paired and all(r["equivalent"] is None for r in paired):
        return [
            f"Equivalence is not judged: `{REFERENCE_VARIANT}` has one seed, so the intervals "
            "hold scene noise only and say nothing of how much a second seed would move."
        ]
    lines = []
    for variant in dict.fromkeys(r["variant"] for r in paired):
        mine = [r for r in paired if r["variant"] == variant]
        same = [f"{r['metric']} (±{_f(r['margin'], 2)})" for r in mine if r["equivalent"]]
        differs = [f"{r['metric']} ({r['delta']:+.4f})" for r in mine if r["resolved"]]
        open_ = [r["metric"] for r in mine if r["equivalent"] is False and not r["resolved"]]
        text = f"- `{variant}` against `{REFERENCE_VARIANT}`:"
        text += " equivalent within " + ", ".join(same) + ";" if same else ""
        text += " different in " + ", ".join(differs) + ";" if differs else ""
        text += " neither shown for " + ", ".join(open_) + "." if open_ else ""
        lines.append(text.rstrip(";") + ("" if text.endswith(".") else "."))
    return lines


def _f(v: float, digits: int = 4) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


@dataclass
class Setting:
    """One table: the jobs of one runs folder (one training setting) and its three row lists."""

    label: str | None  # None: the only table of the report, no setting heading
    runs: Path
    jobs: list[Job]
    variants: list[dict]
    paired: list[dict]
    frame: list[dict]

    @classmethod
    def from_folder(cls, label: str | None, runs: Path) -> Setting:
        jobs = load_jobs(runs)
        return cls(label, runs, jobs, variant_rows(jobs), reference_rows(jobs), frame_rows(jobs))


def parse_runs(spec: str) -> tuple[str | None, Path]:
    """``LABEL=PATH`` (a named table) or ``PATH`` (the report's only table)."""
    label, sep, path = spec.partition("=")
    if not sep:
        return None, Path(spec)
    if not label or not path:
        raise SystemExit(f"table2: runs {spec!r} must be PATH or LABEL=PATH")
    return label, Path(path)


def table_lines(setting: Setting, level: str = "##", with_jobs: bool = True) -> list[str]:
    """The variant, paired, frame and (``with_jobs``) job tables of one setting, headed at
    ``level``."""
    jobs, variants, paired, frame = setting.jobs, setting.variants, setting.paired, setting.frame
    lines = [
        "Jobs: " + ", ".join(f"`{j.name}` (step {j.meta.get('step', '?')})" for j in jobs),
        "",
        f"{level} Variants (test scenes; realism between constant velocity and the log)",
        "",
        "| variant | seeds | scenes | realism (CV / log) | gap closed | kin. / inter. / map "
        "| kin. / inter. / map gap | WOSAC minADE (m) | 2 Hz minADE (m) | collision | off-road "
        "| own-lane offset 4 s (m) | lane offset 8 s (m) | train step (s) | peak train memory "
        "(MiB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in variants:
        lines.append(
            f"| `{r['variant']}` | {r['seeds']} | {r['scenes']} | {_f(r['metametric'])} "
            f"({_f(r['cv_metametric'], 3)} / {_f(r['log_metametric'], 3)}) "
            f"| {_f(r['gap_metametric'], 3)} | {_f(r['kinematic_metrics'], 3)} / "
            f"{_f(r['interactive_metrics'], 3)} / {_f(r['map_based_metrics'], 3)} "
            f"| {_f(r['gap_kinematic_metrics'], 2)} / "
            f"{_f(r['gap_interactive_metrics'], 2)} / {_f(r['gap_map_based_metrics'], 2)} "
            f"| {_f(r['min_average_displacement_error'], 3)} | {_f(r['agent_minADE'], 3)} "
            f"| {_f(r['simulated_collision_rate'], 3)} | {_f(r['simulated_offroad_rate'], 3)} "
            f"| {_f(r['own_lane_offset_4s'], 2)} | {_f(r['lane_offset_8s'], 2)} "
            f"| {_f(r['step_s'], 2)} | {_f(r['peak_train_mib'], 0)} |"
        )
    if paired:
        lines += [
            "",
            f"{level} Paired against `{REFERENCE_VARIANT}`: variant − reference, 95 % interval",
            "",
            "Interval: scene noise of the seed-averaged per-scene differences plus the "
            "reference's seed spread for both sides (σ seed; 0 = one reference seed, scene "
            "noise only). Paper: the paper's gap in this setting's units (minADE scaled to "
            "this level), inside or outside the interval. MDE: the smallest true difference "
            "this comparison resolves 80 % of the time (2.80 standard errors). Equivalent: the "
            "90 % interval lies inside ±margin (TOST, two one-sided tests at 5 %).",
            "",
            "| variant | metric | seeds (ref) | Δ ± 95 % | σ seed | resolved | MDE | equivalent "
            "(margin) | paper Δ | paper inside |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in paired:
            inside = {None: "—", True: "yes", False: "no"}[r["paper_inside"]]
            lines.append(
                f"| `{r['variant']}` | {r['metric']} | {r['seeds']} ({r['reference_seeds']}) "
                f"| {r['delta']:+.4f} ± {r['half_width']:.4f} | {_f(r['sigma_seed'])} "
                f"| {'yes' if r['resolved'] else 'no'} | {_f(r['mde'])} "
                f"| {_verdict(r['equivalent'])} (±{_f(r['margin'], 2)}) "
                f"| {_f(r['paper_gap'])} | {inside} |"
            )
        lines += ["", *equivalence_lines(paired)]
    if frame:
        lines += [
            "",
            f"{level} Frame test: random global rotation + translation minus the data's frame",
            "",
            f"Resolved (Holm): the difference stays resolved after Holm's correction over all "
            f"{len(frame)} frame comparisons of this table (family-wise error "
            f"{FRAME_ALPHA:.0%}); the raw 95 % intervals exclude 0 by chance once in twenty.",
            "",
            "| variant | metric | seeds | scenes | Δ ± 95 % | resolved | resolved (Holm) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in frame:
            lines.append(
                f"| `{r['variant']}` | {r['metric']} | {r['seeds']} | {r['scenes']} "
                f"| {r['delta']:+.4f} ± {_f(r['half_width'])} "
                f"| {'yes' if r['resolved'] else 'no'} | {'yes' if r['resolved_holm'] else 'no'} |"
            )
    if not with_jobs:
        return lines
    lines += [
        "",
        f"{level} Jobs",
        "",
        "| job | variant | seed | step | commands |",
        "|---|---|---|---|---|",
    ]
    for j in jobs:
        cmds = "<br>".join(f"{k}: `{j.meta[k]}`" for k in ("train", "eval", "frame") if k in j.meta)
        lines.append(
            f"| `{j.name}` | `{j.variant}` | {j.seed} | {j.meta.get('step', '?')} | {cmds} |"
        )
    return lines


def markdown(settings: Sequence[Setting], command: str, figure: str | None = None) -> str:
    """The whole report: one table, or one section per named setting."""
    labels = ", ".join(f"`{s.label}`" for s in settings if s.label is not None)
    lines = [
        "# Table 2 from converged models",
        "",
        f"Command: `{command}`  ",
        *([f"Settings: {labels}"] if labels else []),
        "",
        *([f"![gap closed per variant and the frame test]({figure})", ""] if figure else []),
    ]
    for setting in settings:
        if setting.label is None:
            lines += table_lines(setting)
        else:
            lines += [f"## Setting `{setting.label}` (`{setting.runs}`)", ""]
            lines += [*table_lines(setting, "###"), ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def figure(settings: Sequence[Setting]) -> Figure:
    """Per setting: gap closed per variant; realism difference to the reference; the frame
    test's cost. One row of panels per setting, gaps on one scale. The caller shows or saves it
    (the notebook shows it inline, ``plot`` writes the report's PNG)."""
    import matplotlib.pyplot as plt

    fig, grid = plt.subplots(
        len(settings), 3, figsize=(14, 4 * len(settings)), squeeze=False, constrained_layout=True
    )
    for setting, axes in zip(settings, grid, strict=True):
        prefix = "" if setting.label is None else f"{setting.label}: "
        names = [r["variant"] for r in setting.variants]
        axes[0].bar(names, [r["gap_metametric"] for r in setting.variants], color="C0")
        axes[0].axhline(0.0, color="C3", ls="--", label="constant velocity")
        axes[0].axhline(1.0, color="C2", ls=":", label="logged future")
        axes[0].set_ylim(min(0.0, *(r["gap_metametric"] for r in setting.variants)) - 0.05, 1.05)
        axes[0].set_title(prefix + "gap closed (realism) ↑")
        axes[0].legend(fontsize=7)
        for ax, rows, title in (
            (axes[1], setting.paired, f"realism − {REFERENCE_VARIANT}, 95 %"),
            (axes[2], setting.frame, "realism, random frame − data frame, 95 %"),
        ):
            mine = [r for r in rows if r["column"] == "metametric"]
            ax.errorbar(
                [r["variant"] for r in mine],
                [r["delta"] for r in mine],
                yerr=[r["half_width"] for r in mine],
                fmt="o",
                capsize=4,
            )
            ax.axhline(0.0, color="0.5", lw=0.8)
            margin = EQUIVALENCE_MARGINS[META]
            ax.axhspan(-margin, margin, color="C2", alpha=0.12, label=f"equivalence ±{margin:g}")
            ax.legend(fontsize=7)
            ax.set_title(prefix + title)
        for ax in axes:
            ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    return fig


def plot(settings: Sequence[Setting], path: Path) -> None:
    """Write ``figure(settings)`` to ``path`` without a display."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = figure(settings)
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "runs",
        nargs="+",
        help="folder of <variant>_s<seed>/ job folders; several as LABEL=PATH, one table each "
        "(e.g. paper=results/table2_paper/runs project=results/table2_project/runs)",
    )
    parser.add_argument("--out", type=Path, default=None, help="write <out>.md, .csv, .png")
    parser.add_argument(
        "--notes", type=Path, default=None, help="Markdown appended to the report (the reading)"
    )


def run(args: argparse.Namespace) -> int:
    specs = [parse_runs(spec) for spec in args.runs]
    labels = [label for label, _ in specs]
    if len(specs) > 1 and (None in labels or len(set(labels)) < len(labels)):
        raise SystemExit("table2: several runs folders need distinct labels: LABEL=PATH each")
    settings = [Setting.from_folder(label, runs) for label, runs in specs]
    command = " ".join([args.program, *args.runs])
    if args.out is not None:
        command += f" --out {args.out}"
    if args.notes is not None:
        command += f" --notes {args.notes}"
    figure = None if args.out is None else args.out.with_suffix(".png").name
    text = markdown(settings, command, figure)
    if args.notes is not None:
        text += "\n" + args.notes.read_text()
    emit_report(text, args.out)
    if args.out is not None:
        named = settings[0].label is not None
        tables = [
            {**({"setting": s.label} if named else {}), "table": name, **r}
            for s in settings
            for name, rows in (("variant", s.variants), ("paired", s.paired), ("frame", s.frame))
            for r in rows
        ]
        columns = list(dict.fromkeys(k for r in tables for k in r))
        write_csv(args.out.with_suffix(".csv"), tables, columns)
        payloads = {
            s.label: {"variants": s.variants, "paired": s.paired, "frame": s.frame}
            for s in settings
        }
        atomic_write_json(
            args.out.with_suffix(".json"), {"settings": payloads} if named else payloads[None]
        )
        plot(settings, args.out.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    from drope_traj.bench.cli import standalone

    sys.exit(standalone(sys.modules[__name__]))
