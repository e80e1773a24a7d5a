"""``drope-wosac``: score a Sim Agents submission against WOMD scenarios, without TensorFlow.

Prints every field of Waymo's ``SimAgentMetrics`` for each scenario of the submission, then the
dataset-level aggregate and the ``SimAgentsBucketedMetrics`` groups. ``--json`` prints one JSON
document instead (strict JSON: a non-finite number is written as ``null`` and its place is listed
in the top-level ``non_finite`` field, e.g. ``"scenarios[0].min_average_displacement_error"``;
``non_finite`` is always present, ``[]`` when every number is finite)::

    drope-wosac --scenario validation.tfrecord-00000-of-00150 \\
        --rollouts submission.tar.gz --json

Exit status (``drope_traj.core.errors``, the README's table): 0 done; 64 a bad option
(``--num-rollouts 0``, ``--device nope``), a missing or unreadable input, a submission glob that
matches nothing; 65 a damaged or inconsistent input (a truncated ``.tar.gz``, rollouts that do
not fit their scenario or lie beyond ``MAX_EXTENT_M``, a NaN in a logged valid state); 74 the
output could not be written (stdout on a full disk); 2 argparse's command-line syntax errors.
Every error is one line ``drope-wosac: error: ...`` naming the file, scenario, object or option.

Cost guard. Before a scenario is scored, its rollouts must lie within ``MAX_EXTENT_M`` = 100 km
of the box around the scenario's logged positions and map (the metric's time and memory grow
with absurd coordinates: every y at 1e30 took minutes and 6.5 GB); farther ones are refused.

Plausibility warnings. The realism meta-metric, Waymo's official one included, rewards some
rollouts no road user could drive: the public submission with every y shifted by 10 km scores
0.469 against 0.258 for the real one, with an off-road rate of 0 (off-road and the map features
only look at agents near a road edge). So each scenario's rollouts are also checked
(:func:`drope_traj.womd.submission.implausible_rollouts`), and ``drope-wosac`` warns on stderr,
and in the JSON field ``warnings`` (always present, ``[]`` when none), when

- an agent is more than ``MAX_MAP_DISTANCE_M`` = 50 m from every map point at a simulated step
  where its log is within 50 m of one (WOMD map polylines are sampled every ~0.5 m; steps where
  the log lacks the agent, e.g. it left the area the map covers, or has it off the map too, are
  not checked), or
- an agent moves faster than ``MAX_SPEED_MPS`` = 70 m/s (252 km/h) between two consecutive 10 Hz
  positions, the jump from the logged current state to the first simulated step included.

The check runs before scoring. A warning does not change a score or the exit status.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from pathlib import Path

import torch
from google.protobuf import text_format
from tqdm import tqdm

from drope_traj.core.errors import EXIT_IO, EXIT_USAGE, ConfigValueError, exit_code_of
from drope_traj.metrics.config import load_config
from drope_traj.metrics.keys import BUCKET_FIELDS, METRIC_FIELDS
from drope_traj.metrics.scoring import bucket_scores, score_scenario
from drope_traj.womd import protos
from drope_traj.womd.convert import load_scenarios
from drope_traj.womd.submission import (
    check_rollout_extent,
    implausible_rollouts,
    read_submission,
)
from drope_traj.womd.tfrecord import TFRecordError

log = logging.getLogger(__name__)

#: Plausibility warnings printed on stderr (the rest are counted; ``--json`` lists all).
MAX_WARNING_LINES = 10


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drope-wosac", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenario", required=True, nargs="+", help="WOMD Scenario TFRecord file(s) or globs"
    )
    parser.add_argument(
        "--rollouts", required=True, help="submission: .binproto shard, shard glob or .tar.gz"
    )
    parser.add_argument("--config", default="2025", help="2025 (default), 2024 or a JSON path")
    parser.add_argument(
        "--num-rollouts", type=int, default=32, help="rollouts required per scenario (32)"
    )
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: the work is many small tensor ops, and on a 2-core "
        "machine a second thread cost ~80%% more CPU time for no wall-time gain)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    return parser


def score_submission(
    scenario_paths: list[str],
    rollouts_path: str | Path,
    config: str = "2025",
    num_rollouts: int = 32,
    device: str = "cpu",
    warnings: list[str] | None = None,
) -> tuple[list[dict], dict[str, float]]:
    """Score every scenario of a submission; returns per-scenario rows and the dataset means.

    Args:
        warnings: when given, the plausibility warnings of every scenario are appended to it
            (see ``implausible_rollouts``; the scores do not change).

    Each scenario's rollouts are checked before they are scored: within the extent
    (``check_rollout_extent``), then the plausibility warnings, then the metric.

    Raises:
        ConfigValueError: ``num_rollouts`` < 1, or an unknown ``device``.
        ValueError: unreadable inputs, a submitted scenario missing from the scenario files, or
            rollouts that do not fit their scenario.
    """
    if num_rollouts < 1:
        raise ConfigValueError(f"--num-rollouts must be >= 1, got {num_rollouts}")
    check_device(device)
    cfg = load_config(config)
    wanted = {r.scenario_id: r for r in read_submission(rollouts_path)}
    if not wanted:
        raise ValueError(f"{rollouts_path}: the submission holds no scenario")
    rows: dict[str, dict] = {}
    scenarios = tqdm(
        load_scenarios(scenario_paths), desc="scoring", unit="scenario", disable=None, leave=False
    )
    for scenario in scenarios:
        ro = wanted.get(scenario.scenario_id)
        if ro is None:
            continue
        check_rollout_extent(scenario, ro)  # before anything costly: bounded time and memory
        if warnings is not None:
            warnings.extend(implausible_rollouts(scenario, ro))
        values = score_scenario(scenario, ro, cfg, num_rollouts=num_rollouts, device=device)
        rows[scenario.scenario_id] = {"scenario_id": scenario.scenario_id, **values}
    missing = sorted(set(wanted) - set(rows))
    if missing:
        raise ValueError(
            f"submitted scenarios {missing} are not in the scenario files {scenario_paths}"
        )
    ordered = [rows[sid] for sid in wanted]
    means = {f: sum(r[f] for r in ordered) / len(ordered) for f in METRIC_FIELDS}
    buckets = bucket_scores(means, cfg)
    means.update({k: float(v) for k, v in buckets.items()})
    return ordered, means


def check_device(device: str) -> None:
    """Refuse a device torch does not know or this machine lacks, before any work.

    Raises:
        ConfigValueError: naming ``--device`` and what was expected.
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ConfigValueError(
            f"--device {device!r} is not a torch device (expected e.g. cpu, cuda, cuda:1)"
        ) from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigValueError(f"--device {device!r}: CUDA is not available on this machine")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ConfigValueError(
            f"--device {device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)"
        )
    if dev.type not in ("cpu", "cuda"):
        raise ConfigValueError(f"--device {device!r}: expected cpu or cuda")


def _stdout_name() -> str:
    """Where stdout goes (``/dev/full``, a file), for an error line that names it."""
    try:
        return os.readlink(f"/proc/self/fd/{sys.stdout.fileno()}")
    except (OSError, ValueError, AttributeError):
        return "stdout"


def _metrics_proto(values: dict) -> object:
    msg = protos.SimAgentMetrics()
    if "scenario_id" in values:
        msg.scenario_id = values["scenario_id"]
    for field in METRIC_FIELDS:
        setattr(msg, field, values[field])
    return msg


def _bucketed_proto(means: dict[str, float]) -> object:
    return protos.SimAgentsBucketedMetrics(
        realism_meta_metric=means["metametric"],
        kinematic_metrics=means["kinematic_metrics"],
        interactive_metrics=means["interactive_metrics"],
        map_based_metrics=means["map_based_metrics"],
        min_ade=means["min_average_displacement_error"],
        simulated_collision_rate=means["simulated_collision_rate"],
        simulated_offroad_rate=means["simulated_offroad_rate"],
        simulated_traffic_light_violation_rate=means["simulated_traffic_light_violation_rate"],
    )


def finite_json(
    obj: object, where: str = "", found: list[str] | None = None
) -> tuple[object, list[str]]:
    """``obj`` with every non-finite float replaced by None, and the JSON paths of those floats."""
    found = [] if found is None else found
    if isinstance(obj, dict):
        return {
            k: finite_json(v, f"{where}.{k}" if where else str(k), found)[0] for k, v in obj.items()
        }, found
    if isinstance(obj, (list, tuple)):
        return [finite_json(v, f"{where}[{i}]", found)[0] for i, v in enumerate(obj)], found
    if isinstance(obj, float) and not math.isfinite(obj):
        found.append(where)
        return None, found
    return obj, found


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.threads < 1:
        print("drope-wosac: error: --threads must be >= 1", file=sys.stderr)
        return EXIT_USAGE
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    warnings: list[str] = []
    try:
        rows, means = score_submission(
            args.scenario, args.rollouts, args.config, args.num_rollouts, args.device, warnings
        )
    except (ValueError, TFRecordError, OSError, EOFError) as err:
        print(f"drope-wosac: error: {_one_line(err)}", file=sys.stderr)
        return exit_code_of(err)
    try:
        _print_results(args, rows, means, warnings)
        sys.stdout.flush()
    except OSError as err:  # stdout on a full disk (> /dev/full), a closed pipe
        where = _stdout_name()
        try:  # nothing more goes to the broken stdout, not even at interpreter exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        what = err.strerror or str(err)
        print(
            f"drope-wosac: error: writing the scores to {where} failed: {what}"
            + (f" (errno {err.errno})" if err.errno else ""),
            file=sys.stderr,
        )
        return EXIT_IO
    return 0


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _print_results(args: argparse.Namespace, rows: list[dict], means: dict, warnings: list) -> None:
    for line in warnings[:MAX_WARNING_LINES]:
        print(f"drope-wosac: warning: implausible rollouts: {line}", file=sys.stderr)
    if len(warnings) > MAX_WARNING_LINES:
        print(
            f"drope-wosac: warning: {len(warnings) - MAX_WARNING_LINES} more plausibility warnings"
            + (" (all in the JSON field warnings)" if args.json else " (--json lists all)"),
            file=sys.stderr,
        )
    if args.json:
        document, non_finite = finite_json({"scenarios": rows, "dataset": means})
        if non_finite:
            print(
                f"drope-wosac: warning: {len(non_finite)} non-finite metric values written as "
                "null, "
                f"first {non_finite[0]} (listed in the JSON field non_finite)",
                file=sys.stderr,
            )
        print(
            json.dumps(
                {**document, "non_finite": non_finite, "warnings": warnings},
                indent=1,
                allow_nan=False,
            )
        )
        return
    for row in rows:
        print("# SimAgentMetrics")
        print(text_format.MessageToString(_metrics_proto(row)), end="")
        print()
    print(f"# SimAgentMetrics (dataset: mean over {len(rows)} scenarios)")
    print(text_format.MessageToString(_metrics_proto(means)), end="")
    print()
    print("# SimAgentsBucketedMetrics")
    print(text_format.MessageToString(_bucketed_proto(means)), end="")
    for name in BUCKET_FIELDS:
        log.debug("%s = %s", name, means[name])


if __name__ == "__main__":
    sys.exit(main())
