"""How many seeds and test scenes resolve the paper's Table-2 gaps: a power analysis from two or
more training seeds of one setting, scored on the same scenes (``drope-eval``'s
``per_scenario.csv``).

A difference between two variants, each trained with ``n`` seeds and scored on the same ``N``
scenes, has the variance

    Var(delta) = 2 * sigma_seed**2 / n + sigma_scene**2 / (n * N)

where ``sigma_scene`` is the spread over scenes of the per-scene difference between two models
(what two seeds of one setting show: rollout sampling and the model's scene-to-scene
inconsistency), and ``sigma_seed`` the spread of a setting's mean from seed to seed that remains
once the scene noise is taken out:
``E[(m_i - m_j)**2] = 2 * sigma_seed**2 + sigma_scene**2 / N``. A gap ``delta`` is resolved at 95 %
(two-sided) with 80 % power when ``(1.96 + 0.84) * sqrt(Var) <= delta``. With two seeds the seed
term rests on one degree of freedom: the table says so.

Usage::

    python -m drope_traj.analysis.power RUN_SEED0/per_scenario.csv RUN_SEED1/per_scenario.csv \\
        --out results/power

The paper's gaps (Table 2, WOMD validation): head-by-head vs RPE and vs intra-head. minADE gaps are
relative to head-by-head's minADE (the data here are not WOMD) and are applied to this setting's
minADE level; the realism buckets are compared as they are.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path

from drope_traj.analysis.sweeps import PAPER_TABLE2, REFERENCE_VARIANT
from drope_traj.bench.common import emit_report
from drope_traj.core.fileio import atomic_write_text
from drope_traj.metrics.keys import BUCKET_FIELDS, MIN_ADE

#: ``(per_scenario.csv column, paper Table-2 key, label)``.
METRICS = (
    (MIN_ADE, "minADE", "WOSAC minADE (m)"),
    *(
        (bucket, bucket, bucket.removesuffix("_metrics").replace("_", "-"))
        for bucket in BUCKET_FIELDS
    ),
)
#: z for a two-sided 95 % test plus z for 80 % power.
Z_95, Z_POWER = 1.959964, 0.841621
SEED_COUNTS = (1, 2, 3, 5, 8)


def read_per_scenario(path: Path) -> dict[str, dict[str, float]]:
    """``{scenario_id: {column: value}}`` of one ``per_scenario.csv``."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise SystemExit(f"power: {path} has no rows")
    return {
        r["scenario_id"]: {k: float(v) for k, v in r.items() if k != "scenario_id"} for r in rows
    }


def spreads(runs: Sequence[dict[str, dict[str, float]]], column: str) -> dict[str, float]:
    """Scene and seed spreads of ``column`` over the scenes every run scored."""
    shared = sorted(set.intersection(*(set(r) for r in runs)))
    if len(shared) < 2:
        raise SystemExit("power: the runs share fewer than 2 scenarios")
    values = [[r[s][column] for s in shared] for r in runs]  # [seeds][scenes]
    diffs, mean_sq = [], []
    for a, b in itertools.combinations(values, 2):
        d = [x - y for x, y in zip(a, b, strict=True) if math.isfinite(x - y)]
        diffs.extend(d)
        mean_sq.append(statistics.fmean(d) ** 2)
    n = len(shared)
    sigma_scene = statistics.stdev(diffs)
    seed_var = max(0.0, statistics.fmean(mean_sq) / 2 - sigma_scene**2 / (2 * n))
    means = [statistics.fmean(v for v in vals if math.isfinite(v)) for vals in values]
    return {
        "scenes": n,
        "seeds": len(runs),
        "mean": statistics.fmean(means),
        "seed_means": means,
        "sigma_scene": sigma_scene,
        "sigma_seed": math.sqrt(seed_var),
    }


def scenes_needed(delta: float, sigma_seed: float, sigma_scene: float, seeds: int) -> float:
    """Fewest scenes that resolve ``delta`` with ``seeds`` seeds per variant (inf: never)."""
    budget = (abs(delta) / (Z_95 + Z_POWER)) ** 2 - 2 * sigma_seed**2 / seeds
    if budget <= 0:
        return math.inf
    return math.ceil(sigma_scene**2 / (seeds * budget))


def seeds_needed(delta: float, sigma_seed: float) -> float:
    """Fewest seeds per variant that resolve ``delta`` even with unlimited scenes (the seed term
    alone); 1 when there is no measurable seed spread."""
    if sigma_seed == 0:
        return 1
    n = 2 * sigma_seed**2 * ((Z_95 + Z_POWER) / abs(delta)) ** 2
    return math.floor(n) + 1


def paper_gaps(column_key: str, level: float) -> dict[str, float]:
    """The paper's head-by-head gaps to the other two variants, in this setting's units."""
    ref = PAPER_TABLE2[REFERENCE_VARIANT][column_key]
    out = {}
    for variant in ("rpe", "intra_head"):
        gap = PAPER_TABLE2[variant][column_key] - ref
        out[variant] = gap / ref * level if column_key == "minADE" else gap
    return out


def analyse(runs: Sequence[dict[str, dict[str, float]]]) -> list[dict]:
    rows = []
    for column, key, label in METRICS:
        s = spreads(runs, column)
        for variant, delta in paper_gaps(key, s["mean"]).items():
            need = {
                n: scenes_needed(delta, s["sigma_seed"], s["sigma_scene"], n) for n in SEED_COUNTS
            }
            rows.append(
                {
                    "metric": label,
                    "vs": variant,
                    "gap": delta,
                    **s,
                    "scenes_needed": need,
                    "seeds_needed": seeds_needed(delta, s["sigma_seed"]),
                }
            )
    return rows


def _n(v: float) -> str:
    return "never" if not math.isfinite(v) else f"{int(v):,}"


def markdown(rows: list[dict], sources: Sequence[Path], command: str) -> str:
    lines = [
        "# Power analysis for Table 2",
        "",
        f"Command: `{command}`  ",
        "Runs (one setting, different training seeds, the same scenes): "
        + ", ".join(f"`{p}`" for p in sources),
        "",
        "Scenes needed per variant so that a paired difference of the paper's size is resolved at",
        "95 % (two-sided) with 80 % power, for each number of seeds per variant. `never`: the",
        "seed-to-seed spread alone is larger than that many seeds can average away.",
        "",
        "| metric | head-by-head vs | gap (here) | mean | σ scene | σ seed | "
        + " | ".join(f"{n} seed{'s' if n > 1 else ''}" for n in SEED_COUNTS)
        + " | seeds needed with unlimited scenes |",
        "|---|---|---|---|---|---|" + "---|" * len(SEED_COUNTS) + "---|",
    ]
    for r in rows:
        need = " | ".join(_n(r["scenes_needed"][n]) for n in SEED_COUNTS)
        lines.append(
            f"| {r['metric']} | {r['vs']} | {r['gap']:+.4f} | {r['mean']:.4f} | "
            f"{r['sigma_scene']:.4f} | {r['sigma_seed']:.4f} | {need} | {_n(r['seeds_needed'])} |"
        )
    seeds = rows[0]["seeds"] if rows else 0
    scenes = rows[0]["scenes"] if rows else 0
    lines += [
        "",
        f"σ scene: spread over the {scenes} shared scenes of the per-scene "
        f"difference between two seeds. σ seed: what remains of the seed-to-seed spread of the "
        f"mean once the scene noise is taken out, from {seeds} seeds "
        f"({seeds * (seeds - 1) // 2} pair{'s' if seeds > 2 else ''}): "
        + ("a rough estimate." if seeds < 4 else "an estimate."),
    ]
    return "\n".join(lines) + "\n"


class _TwoOrMore(argparse.Action):
    """A positional list of at least two per_scenario.csv files (argparse's error otherwise)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        if len(values) < 2:
            parser.error("needs the per_scenario.csv of at least two seeds")
        setattr(namespace, self.dest, values)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "per_scenario",
        nargs="+",
        type=Path,
        action=_TwoOrMore,
        help="per_scenario.csv of each seed",
    )
    parser.add_argument("--out", type=Path, default=None, help="write <out>.md and <out>.json")


def run(args: argparse.Namespace) -> int:
    runs = [read_per_scenario(p) for p in args.per_scenario]
    rows = analyse(runs)
    command = f"{args.program} " + " ".join(str(p) for p in args.per_scenario)
    if args.out is not None:
        command += f" --out {args.out}"
    emit_report(markdown(rows, args.per_scenario, command), args.out)
    if args.out is not None:
        atomic_write_text(
            args.out.with_suffix(".json"), json.dumps(rows, indent=1, default=str) + "\n"
        )
    return 0


if __name__ == "__main__":
    from drope_traj.bench.cli import standalone

    sys.exit(standalone(sys.modules[__name__]))
