"""Read a Hydra multirun of ``drope-train`` into a table, and write the paper's Table 2 from it.

Every job of a sweep leaves a folder with ``.hydra/{config,hydra,overrides}.yaml`` and, from the
train app, ``metrics.json`` (the final logged scalars). The CSV logger adds
``csv/version_*/metrics.csv`` (one row per logging step). The metric names are the same in both
(``val/minADE``, ``test/metametric``, ...), so :func:`final_metrics` takes the first that exists.
W&B runs are not read: an offline run of the installed wandb (0.31) keeps its history and summary
only inside the binary ``run-<id>.wandb`` transaction log (``files/`` holds ``requirements.txt``,
no ``wandb-summary.json``), and wandb has no public reader for that file; a job with neither
source is listed as failed or still running.

The module is used by ``notebooks/03_sweeps.ipynb`` and by::

    python -m drope_traj.analysis.sweeps logs/train/multiruns/<date_time> --out results/ablation_400

which writes ``<out>.md`` (mean ± std over seeds per variant, differences to a reference
variant paired by seed, the commands and seeds), ``<out>.csv`` (one row per job) and
``<out>.png`` (every seed's minADE and realism meta-metric per variant). Only standard-library
types are used, so a notebook can turn the rows into whatever frame library it likes.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import statistics
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from drope_traj.bench.common import VARIANT_ORDER, save_figure
from drope_traj.core.fileio import atomic_write_text, write_csv

log = logging.getLogger(__name__)
#: Progress lines of this suite (set up by drope_traj.bench.cli).
LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"

#: The choice key that names the attention variant of a job.
VARIANT_CHOICE = "model/net/attention"
#: Table 2 columns (paper order) plus the realism meta-metric, as logged without the stage prefix.
TABLE_METRICS = (
    ("minADE", "minADE ↓"),
    ("kinematic_metrics", "kinematic ↑"),
    ("interactive_metrics", "interactive ↑"),
    ("map_based_metrics", "map-based ↑"),
    ("metametric", "realism meta ↑"),
    ("cv_minADE", "const.-vel. minADE"),
)
#: The paper's best variant: the others are compared with it seed by seed.
REFERENCE_VARIANT = "head_by_head"
#: The paper's Table 2 (validation split of real WOMD), for the side-by-side rows.
PAPER_TABLE2 = {
    "rpe": {
        "minADE": 1.3910,
        "kinematic_metrics": 0.4820,
        "interactive_metrics": 0.7878,
        "map_based_metrics": 0.8416,
    },
    "intra_head": {
        "minADE": 1.4289,
        "kinematic_metrics": 0.4804,
        "interactive_metrics": 0.7843,
        "map_based_metrics": 0.8345,
    },
    "head_by_head": {
        "minADE": 1.3745,
        "kinematic_metrics": 0.4827,
        "interactive_metrics": 0.7894,
        "map_based_metrics": 0.8449,
    },
}


@dataclass
class Run:
    """One job of a sweep."""

    path: Path
    variant: str
    seed: int | None
    overrides: list[str]
    metrics: dict[str, float]
    source: str  # which file the metrics came from
    choices: dict[str, str] = field(default_factory=dict)


def find_runs(roots: Iterable[Path | str]) -> list[Path]:
    """Job folders (those holding ``.hydra/overrides.yaml``) under each root, sorted."""
    found: set[Path] = set()
    for root in map(Path, roots):
        if not root.exists():
            raise FileNotFoundError(f"sweep folder {root} does not exist")
        found.update(p.parent.parent for p in root.glob("**/.hydra/overrides.yaml"))
    return sorted(found)


def read_csv_log(path: Path) -> list[dict[str, float]]:
    """Rows of a Lightning ``CSVLogger`` ``metrics.csv``: only the cells that hold a number."""
    rows = []
    with path.open(newline="") as f:
        for record in csv.DictReader(f):
            row = {}
            for key, value in record.items():
                if value not in ("", None):
                    try:
                        row[key] = float(value)
                    except ValueError as err:
                        raise ValueError(
                            f"{path}: column {key!r} holds {value!r}, not a number"
                        ) from err
            rows.append(row)
    return rows


def last_values(rows: Sequence[dict[str, float]]) -> dict[str, float]:
    """The last logged value of every metric in a CSV log (``epoch`` / ``step`` dropped)."""
    out: dict[str, float] = {}
    for row in rows:
        out.update({k: v for k, v in row.items() if k not in ("epoch", "step")})
    return out


def csv_logs(run: Path) -> list[Path]:
    """``metrics.csv`` files of a job, oldest version first."""
    return sorted(
        run.glob("csv/version_*/metrics.csv"), key=lambda p: int(p.parent.name.split("_")[-1])
    )


def wandb_runs(run: Path) -> list[Path]:
    """The job's W&B run folders (``wandb/offline-run-*`` for ``wandb sync``, or synced ``run-*``),
    for the dashboards; their metrics are not read (see the module docstring)."""
    return sorted(p for p in run.glob("wandb/*run-*") if p.is_dir())


def final_metrics(run: Path) -> tuple[dict[str, float], str]:
    """Final scalar metrics of a job and the file they came from.

    Order: ``metrics.json`` (the train app's own record), then the last CSV log. Non-numeric
    and ``_``-prefixed entries of ``metrics.json`` are dropped.
    """
    candidates = [run / "metrics.json", *reversed(csv_logs(run))]
    for path in candidates:
        if not path.is_file():
            continue
        if path.suffix == ".csv":
            return last_values(read_csv_log(path)), str(path.relative_to(run))
        data = json.loads(path.read_text())
        numbers = {
            k: float(v)
            for k, v in data.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not k.startswith("_")
        }
        return numbers, str(path.relative_to(run))
    return {}, ""


def load_run(path: Path | str) -> Run:
    """Choices, seed and final metrics of one job folder."""
    path = Path(path)
    hydra_cfg = OmegaConf.load(path / ".hydra" / "hydra.yaml").hydra
    choices = {str(k): str(v) for k, v in hydra_cfg.runtime.choices.items()}
    config = OmegaConf.load(path / ".hydra" / "config.yaml")
    seed = config.get("seed")
    metrics, source = final_metrics(path)
    for stage in (
        "val",
        "test",
    ):  # the per-agent minADE was logged as "minADE" before it was named apart
        for old, new in (("minADE", "agent_minADE"), ("cv_minADE", "cv_agent_minADE")):
            if f"{stage}/{new}" in metrics:
                metrics.setdefault(f"{stage}/{old}", metrics[f"{stage}/{new}"])
    if not metrics:
        log.warning("%s: no metrics.json or CSV log (job failed or still running?)", path)
    return Run(
        path=path,
        variant=choices.get(VARIANT_CHOICE, choices.get("model", "?")),
        seed=None if seed is None else int(seed),
        overrides=list(hydra_cfg.overrides.task),
        metrics=metrics,
        source=source,
        choices=choices,
    )


def load_sweep(roots: Iterable[Path | str]) -> list[Run]:
    """Every job under the given multirun folders."""
    return [load_run(p) for p in find_runs(roots)]


def stage_of(runs: Sequence[Run]) -> str:
    """``test`` when every job has test metrics, else ``val``."""
    return "test" if runs and all("test/minADE" in r.metrics for r in runs) else "val"


@dataclass
class Summary:
    """Mean and sample standard deviation of one metric over the seeds of one variant."""

    mean: float
    std: float
    n: int

    def __str__(self) -> str:
        if self.n == 0:
            return "–"
        if self.n == 1:
            return f"{self.mean:.4f}"
        return f"{self.mean:.4f} ± {self.std:.4f}"


def in_variant_order(variants: Iterable[str]) -> list[str]:
    """The distinct ``variants``, paper rows (:data:`VARIANT_ORDER`) first, others as they
    appear."""
    seen = list(dict.fromkeys(variants))
    return [v for v in VARIANT_ORDER if v in seen] + [v for v in seen if v not in VARIANT_ORDER]


def variants_in_order(runs: Sequence[Run]) -> list[str]:
    """The sweep's variants in :func:`in_variant_order`."""
    return in_variant_order(r.variant for r in runs)


def summary_of(values: Sequence[float]) -> Summary:
    """Mean and sample std of the finite ``values``."""
    values = [v for v in values if math.isfinite(v)]
    std = statistics.stdev(values) if len(values) > 1 else 0.0
    return Summary(statistics.fmean(values) if values else math.nan, std, len(values))


def paired_deltas(
    runs: Sequence[Run], stage: str, key: str, reference: str = REFERENCE_VARIANT
) -> dict[str, Summary]:
    """``variant - reference`` of metric ``key``, seed by seed, over the seeds both ran.

    Jobs of one seed share the data order and the initial random state, so the paired
    difference removes the part of the seed-to-seed spread that all variants have in common.
    Empty when the sweep has no ``reference`` jobs.
    """
    name = f"{stage}/{key}"
    ref = {r.seed: r.metrics[name] for r in runs if r.variant == reference and name in r.metrics}
    if not ref:
        return {}
    out = {}
    for variant in variants_in_order(runs):
        if variant == reference:
            continue
        diffs = [
            r.metrics[name] - ref[r.seed]
            for r in runs
            if r.variant == variant and name in r.metrics and r.seed in ref
        ]
        out[variant] = summary_of(diffs)
    return out


def summarise(runs: Sequence[Run], stage: str) -> dict[str, dict[str, Summary]]:
    """``{variant: {metric: Summary}}`` over the jobs of each variant (NaN values left out)."""
    table: dict[str, dict[str, Summary]] = {}
    for variant in variants_in_order(runs):
        mine = [r for r in runs if r.variant == variant]
        table[variant] = {
            key: summary_of(
                [r.metrics[f"{stage}/{key}"] for r in mine if f"{stage}/{key}" in r.metrics]
            )
            for key, _ in TABLE_METRICS
        }
    return table


def markdown_table(
    table: dict[str, dict[str, Summary]], seeds: dict[str, list[int | None]]
) -> list[str]:
    """Table 2 as markdown lines, one row per variant."""
    head = "| variant | seeds | " + " | ".join(label for _, label in TABLE_METRICS) + " |"
    lines = [head, "|" + "---|" * (len(TABLE_METRICS) + 2)]
    for variant, row in table.items():
        cells = [str(row[key]) for key, _ in TABLE_METRICS]
        lines.append(
            f"| `{variant}` | {','.join(str(s) for s in seeds[variant])} | "
            + " | ".join(cells)
            + " |"
        )
    return lines


def paper_lines() -> list[str]:
    """The paper's Table 2 rows, for comparison (real WOMD validation, not our data)."""
    lines = [
        "| variant (paper, WOMD val) | minADE ↓ | kinematic ↑ | interactive ↑ | map-based ↑ |",
        "|---|---|---|---|---|",
    ]
    for variant, row in PAPER_TABLE2.items():
        lines.append(
            f"| `{variant}` | "
            + " | ".join(
                f"{row[k]:.4f}"
                for k in ("minADE", "kinematic_metrics", "interactive_metrics", "map_based_metrics")
            )
            + " |"
        )
    return lines


def write_rows_csv(path: Path, runs: Sequence[Run], stage: str) -> None:
    """One row per job: folder, variant, seed and the table metrics (atomic)."""
    keys = [f"{stage}/{k}" for k, _ in TABLE_METRICS]
    header = ["run", "variant", "seed", *keys, "metrics_source"]
    rows = [
        [str(r.path), r.variant, r.seed, *(r.metrics.get(k, "") for k in keys), r.source]
        for r in runs
    ]
    write_csv(path, (dict(zip(header, row, strict=True)) for row in rows), header)


def paired_lines(runs: Sequence[Run], stage: str, reference: str = REFERENCE_VARIANT) -> list[str]:
    """Markdown table of :func:`paired_deltas` for minADE and the meta-metric (empty without
    ``reference`` jobs)."""
    ade, meta = (
        paired_deltas(runs, stage, "minADE", reference),
        paired_deltas(runs, stage, "metametric", reference),
    )
    if not ade:
        return []
    lines = [
        f"## Paired by seed: variant − `{reference}`",
        "",
        "Negative Δ minADE / positive Δ meta = better than the reference on the same seeds.",
        "",
        "| variant | seeds | Δ minADE | Δ realism meta |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| `{v}` | {ade[v].n} | {ade[v]} | {meta.get(v, Summary(math.nan, 0.0, 0))} |" for v in ade
    ]
    return [*lines, ""]


def job_name(run: Run) -> str:
    """``<multirun folder>/<job number>``: unique across several sweeps."""
    return f"{run.path.parent.name}/{run.path.name}"


def ablation_markdown(
    runs: Sequence[Run], stage: str, preamble: str = "", figure: str | None = None
) -> str:
    """The whole ``ablation.md``: preamble, our table, paired differences, the figure, the
    paper's table, per-job overrides."""
    table = summarise(runs, stage)
    scored = [
        r for r in runs if f"{stage}/minADE" in r.metrics
    ]  # jobs still running or failed have none
    seeds = {
        v: sorted({r.seed for r in scored if r.variant == v}, key=lambda s: -1 if s is None else s)
        for v in table
    }
    lines = [
        preamble.rstrip(),
        "",
        f"## Our table ({stage} split, mean ± sample std over seeds)",
        "",
        *markdown_table(table, seeds),
        "",
        *paired_lines(runs, stage),
    ]
    if figure:
        lines += [f"![every seed's minADE and realism meta-metric per variant]({figure})", ""]
    lines += [
        "## The paper's Table 2",
        "",
        *paper_lines(),
        "",
        "## Jobs",
        "",
        "| job | variant | seed | overrides | metrics from |",
        "|---|---|---|---|---|",
    ]
    order = {v: i for i, v in enumerate(table)}
    for r in sorted(runs, key=lambda r: (order[r.variant], -1 if r.seed is None else r.seed)):
        source = f"`{r.source}`" if r.source else "none (job failed or still running)"
        lines.append(
            f"| `{job_name(r)}` | `{r.variant}` | {r.seed} | `{' '.join(r.overrides)}` | {source} |"
        )
    return "\n".join(lines).lstrip() + "\n"


def plot_ablation(runs: Sequence[Run], stage: str, path: Path) -> None:
    """Every seed (dots) and mean ± std (bar) of minADE and the meta-metric per variant (atomic)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = summarise(runs, stage)
    variants = list(table)
    fig, axes = plt.subplots(1, 2, figsize=(11, 0.45 * len(variants) + 1.6), sharey=True)
    for ax, (key, label) in zip(
        axes, (("minADE", "minADE (m) ↓"), ("metametric", "realism meta-metric ↑")), strict=True
    ):
        for i, variant in enumerate(variants):
            cell = table[variant][key]
            ax.errorbar(cell.mean, i, xerr=cell.std, fmt="s", color="C0", capsize=4, zorder=2)
            values = [
                r.metrics[f"{stage}/{key}"]
                for r in runs
                if r.variant == variant and f"{stage}/{key}" in r.metrics
            ]
            ax.scatter(values, [i] * len(values), s=14, color="C1", alpha=0.8, zorder=3)
        if key == "minADE" and all(
            "cv_minADE" in table[v] and math.isfinite(table[v]["cv_minADE"].mean) for v in variants
        ):
            ax.axvline(
                statistics.fmean(table[v]["cv_minADE"].mean for v in variants),
                color="0.5",
                ls="--",
                label="constant velocity",
            )
            ax.legend(loc="lower right", fontsize=8)
        ax.set_xlabel(label)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(variants)), variants)
    axes[0].invert_yaxis()
    fig.suptitle(f"{stage} split: seeds (dots), mean ± std (squares)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweeps", nargs="+", type=Path, help="multirun folder(s) of drope-train -m")
    parser.add_argument(
        "--out", type=Path, required=True, help="output stem, e.g. results/ablation"
    )
    parser.add_argument(
        "--stage", choices=("val", "test"), default=None, help="default: test if every job has it"
    )
    parser.add_argument(
        "--preamble", type=Path, default=None, help="markdown file put above the table"
    )


def run(args: argparse.Namespace) -> int:
    """Collect multirun folders into ``<out>.md``, ``<out>.csv`` and ``<out>.png``."""
    runs = load_sweep(args.sweeps)
    if not runs:
        raise SystemExit(
            f"no multirun jobs (.hydra/overrides.yaml) under {[str(s) for s in args.sweeps]}"
        )
    stage = args.stage or stage_of(runs)
    preamble = args.preamble.read_text() if args.preamble else ""
    args.out.parent.mkdir(parents=True, exist_ok=True)
    md = args.out.with_suffix(".md")
    png = args.out.with_suffix(".png")
    plot_ablation(runs, stage, png)
    atomic_write_text(md, ablation_markdown(runs, stage, preamble, figure=png.name))
    write_rows_csv(args.out.with_suffix(".csv"), runs, stage)
    print(f"{len(runs)} jobs -> {md}, {png} and {args.out.with_suffix('.csv')}")
    return 0


if __name__ == "__main__":
    from drope_traj.bench.cli import standalone

    sys.exit(standalone(sys.modules[__name__]))
