"""``drope-bench SUITE [options]``: benchmarks that write figures into ``results/``.

Each suite is a module ``drope_traj.bench.<suite>`` (hyphens become underscores) exposing
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only when their suite is
chosen.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from drope_traj.core.allocator import keep_large_blocks_in_heap

SUITES = {
    "attention": "attention variants: time, memory, FLOPs vs tokens and width",
    "model": "whole-model efficiency figure (paper Fig.): memory and FLOPs vs width",
    "womd": "TFRecord read + parse + convert throughput",
    "generate": "SUMO scene generation rate",
    "preprocess": "preprocessing and loader throughput",
    "kinematics": "action-label reconstruction error table",
    "rollout": "closed-loop rollout time and KV-cache speed-up",
    "wosac": "WOSAC metric speed per scenario",
    "train-step": "training step wall time per attention variant on real shards",
    "collisions": "collision kinds of a checkpoint's rollouts (vs CV and the log)",
    "learning-curve": "closed-loop learning curve of a run's step checkpoints (vs CV and the log)",
}


#: Suites whose module is one of the paper's statistics (``drope_traj.analysis``).
ANALYSIS = ("collisions", "learning-curve")


def module_name(suite: str) -> str:
    """``train-step`` -> ``drope_traj.bench.train_step``; ``collisions`` ->
    ``drope_traj.analysis.collisions``."""
    room = "analysis" if suite in ANALYSIS else "bench"
    return f"drope_traj.{room}.{suite.replace('-', '_')}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="drope-bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="suite", required=True, metavar="SUITE")
    argv = sys.argv[1:] if argv is None else argv
    chosen = argv[0] if argv and argv[0] in SUITES else None
    for name, help_text in SUITES.items():
        p = sub.add_parser(name, help=help_text)
        if name == chosen:
            importlib.import_module(module_name(name)).add_arguments(p)
    args = parser.parse_args(argv)
    keep_large_blocks_in_heap()  # as the apps do: timings of what a user runs
    module = importlib.import_module(module_name(args.suite))
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
