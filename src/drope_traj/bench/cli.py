"""``drope-bench SUITE [options]``: benchmarks and the paper's statistics, into ``results/``.

One pattern for every suite, speed benchmark (``drope_traj.bench``) or statistics
(``drope_traj.analysis``): its module exposes ``add_arguments(parser)`` and ``run(args) -> int``
and is named in :data:`BENCHMARKS` or :data:`ANALYSES`; modules are imported only when their
suite is chosen. A module run as ``python -m <module>`` (the analysis modules end in
:func:`standalone`) takes the same arguments. Either way ``args.program`` is how the suite was
called (``drope-bench table2``, ``python -m drope_traj.analysis.table2``) and ``args.argv`` the
words after it, for the command line a report records. A module that logs its progress names its
line format in ``LOG_FORMAT``; the CLI then sets up INFO logging with it before ``run``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from importlib import import_module
from types import ModuleType

from drope_traj.core.allocator import keep_large_blocks_in_heap

#: The speed benchmarks, ``suite: help``; the module is ``drope_traj.bench.<suite>`` (hyphens
#: become underscores).
BENCHMARKS = {
    "attention": "attention variants: time, memory, FLOPs vs tokens and width",
    "model": "whole-model efficiency figure (paper Fig.): memory and FLOPs vs width",
    "womd": "TFRecord read + parse + convert throughput",
    "generate": "SUMO scene generation rate",
    "preprocess": "preprocessing and loader throughput",
    "kinematics": "action-label reconstruction error table",
    "rollout": "closed-loop rollout time and KV-cache speed-up",
    "wosac": "WOSAC metric speed per scenario",
    "train-step": "training step wall time per attention variant on real shards",
}
#: The paper's statistics over results; the module is ``drope_traj.analysis.<suite>``.
ANALYSES = {
    "collisions": "collision kinds of a checkpoint's rollouts (vs CV and the log)",
    "learning-curve": "closed-loop learning curve of a run's step checkpoints (vs CV and the log)",
    "sweeps": "a drope-train multirun as Table 2",
    "table2": "Table 2 from per-job folders of converged models",
    "power": "seeds and scenes that resolve Table 2's gaps",
    "paired": "paired per-scene differences of two evaluations",
}
SUITES = {**BENCHMARKS, **ANALYSES}


def module_name(suite: str) -> str:
    """``train-step`` -> ``drope_traj.bench.train_step``, ``learning-curve`` ->
    ``drope_traj.analysis.learning_curve``."""
    room = "analysis" if suite in ANALYSES else "bench"
    return f"drope_traj.{room}.{suite.replace('-', '_')}"


def parse(
    module: ModuleType, parser: argparse.ArgumentParser, argv: list[str], program: str
) -> argparse.Namespace:
    """``module``'s arguments parsed from ``argv`` (options and positionals in any order), with
    ``program`` and ``argv`` kept on the namespace."""
    module.add_arguments(parser)
    parser.set_defaults(program=program, argv=list(argv))
    return parser.parse_intermixed_args(argv)


def main(argv: list[str] | None = None) -> int:
    """``drope-bench``: the suite named first, its arguments after it."""
    parser = argparse.ArgumentParser(prog="drope-bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="suite", required=True, metavar="SUITE")
    argv = sys.argv[1:] if argv is None else argv
    for name, help_text in SUITES.items():
        sub.add_parser(name, help=help_text)
    if not argv or argv[0] not in SUITES:
        parser.parse_args(argv)  # the usage, the list of suites, or the error naming the choices
        return 2
    suite, rest = argv[0], argv[1:]
    module = import_module(module_name(suite))
    args = parse(
        module,
        argparse.ArgumentParser(prog=f"drope-bench {suite}"),
        rest,
        f"drope-bench {suite}",
    )
    keep_large_blocks_in_heap()  # as the apps do: timings of what a user runs
    return run_suite(module, args)


def standalone(module: ModuleType, argv: list[str] | None = None) -> int:
    """``python -m <module> [options]``: the suite of ``module`` (``sys.modules[__name__]``)."""
    name = module.__spec__.name if module.__spec__ is not None else module.__name__
    program = f"python -m {name}"
    parser = argparse.ArgumentParser(
        prog=program,
        description=module.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    args = parse(module, parser, sys.argv[1:] if argv is None else argv, program)
    return run_suite(module, args)


def run_suite(module: ModuleType, args: argparse.Namespace) -> int:
    """``module.run(args)``, after INFO logging in the module's ``LOG_FORMAT`` where it has one."""
    log_format = getattr(module, "LOG_FORMAT", None)
    if log_format is not None:
        logging.basicConfig(level=logging.INFO, format=log_format)
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
