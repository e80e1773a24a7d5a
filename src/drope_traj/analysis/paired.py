"""Paired per-scene differences of two evaluations on the same scenes, with 95 % intervals.

``drope-eval`` writes ``per_scenario.csv``; two of them (two variants, or one checkpoint with and
without ``model.random_frame_shift``) give, over the scenes both scored, the mean of ``B - A`` per
metric and a normal 95 % interval from the spread of the per-scene differences::

    python -m drope_traj.analysis.paired A/per_scenario.csv B/per_scenario.csv \\
        --out results/frame_test

The interval covers scene-to-scene and rollout-sampling noise of these two models; it says nothing
about the training seed (``drope_traj.analysis.power`` for that).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

from drope_traj.analysis.power import Z_95, read_per_scenario
from drope_traj.bench.common import emit_report
from drope_traj.metrics.keys import BUCKET_FIELDS, COLLISION_RATE, META, MIN_ADE, OFFROAD_RATE

#: ``(per_scenario.csv column, label)`` in table order.
COLUMNS = (
    (META, "realism meta-metric ↑"),
    (BUCKET_FIELDS[0], "kinematic ↑"),
    (BUCKET_FIELDS[1], "interactive ↑"),
    (BUCKET_FIELDS[2], "map-based ↑"),
    (MIN_ADE, "WOSAC minADE (m) ↓"),
    (COLLISION_RATE, "collision rate ↓"),
    (OFFROAD_RATE, "off-road rate ↓"),
)


def paired_rows(
    a: dict[str, dict[str, float]], b: dict[str, dict[str, float]]
) -> tuple[int, list[dict]]:
    """Means of A and B and the mean and 95 % half-width of ``B - A``, per column, over the
    scenes both scored."""
    shared = sorted(set(a) & set(b))
    if len(shared) < 2:
        raise SystemExit("paired: the two files share fewer than 2 scenarios")
    rows = []
    for column, label in COLUMNS:
        pairs = [(a[s][column], b[s][column]) for s in shared]
        pairs = [(x, y) for x, y in pairs if math.isfinite(x) and math.isfinite(y)]
        d = [y - x for x, y in pairs]
        half = Z_95 * statistics.stdev(d) / math.sqrt(len(d)) if len(d) > 1 else math.nan
        rows.append(
            {
                "metric": label,
                "a": statistics.fmean(x for x, _ in pairs),
                "b": statistics.fmean(y for _, y in pairs),
                "delta": statistics.fmean(d),
                "half_width": half,
                "resolved": abs(statistics.fmean(d)) > half,
            }
        )
    return len(shared), rows


def markdown(n: int, rows: list[dict], a: Path, b: Path, command: str) -> str:
    lines = [
        f"Command: `{command}`  ",
        f"A: `{a}`  ",
        f"B: `{b}`  ",
        f"{n} shared scenes; B − A per scene, mean ± 95 % half-width (normal).",
        "",
        "| metric | A | B | B − A | resolved |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['metric']} | {r['a']:.4f} | {r['b']:.4f} | {r['delta']:+.4f} ± "
            f"{r['half_width']:.4f} | {'yes' if r['resolved'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("a", type=Path, help="per_scenario.csv of the reference evaluation")
    parser.add_argument("b", type=Path, help="per_scenario.csv of the compared evaluation")
    parser.add_argument("--out", type=Path, default=None, help="write <out>.md")


def run(args: argparse.Namespace) -> int:
    n, rows = paired_rows(read_per_scenario(args.a), read_per_scenario(args.b))
    command = f"{args.program} {args.a} {args.b}"
    if args.out is not None:
        command += f" --out {args.out}"
    emit_report(markdown(n, rows, args.a, args.b, command), args.out)
    return 0


if __name__ == "__main__":
    from drope_traj.bench.cli import standalone

    sys.exit(standalone(sys.modules[__name__]))
