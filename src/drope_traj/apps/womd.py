"""``drope-womd``: look into WOMD ``Scenario`` TFRecord files without TensorFlow.

Commands::

    drope-womd inspect FILE... [--json] [--skip-corrupt]
    drope-womd render FILE [--index K] [--step T] -o scene.png [--skip-corrupt]

FILE may be a glob pattern (quote it). A damaged file ends the command with a one-line error
naming the file, record index and byte offset; ``--skip-corrupt`` skips damaged records instead
and reports how many were skipped.

Exit status (``drope_traj.core.errors``, the README's table): 0 done; 64 a missing or unreadable
input, a glob that matches nothing, an output that cannot be written (read-only file system, a
file where a folder belongs); 65 a damaged record, a scenario that cannot be drawn, an index out
of range; 74 the disk is full or a device failed (the line names the output); 2 argparse's
command-line syntax errors. Every error is one line ``drope-womd: error: ...``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections import Counter

from google.protobuf.message import Message

from drope_traj.core.errors import EXIT_IO, IO_ERRNOS, exit_code_of
from drope_traj.womd.arrays import MapKind, ObjectType
from drope_traj.womd.convert import iter_located_scenarios, scenario_to_arrays
from drope_traj.womd.tfrecord import ReadStats, TFRecordError

log = logging.getLogger(__name__)

_DIFFICULTY_NAMES = {0: "none", 1: "level_1", 2: "level_2"}


def summarize(scenario: Message) -> dict:
    """The numbers ``inspect`` shows for one scenario, as a JSON-ready dict."""
    tracks = scenario.tracks
    by_type = Counter(ObjectType.label_of(t.object_type) for t in tracks)
    by_kind = Counter(f.WhichOneof("feature_data") or "unset" for f in scenario.map_features)
    kind_order = [kind.label for kind in MapKind]
    current = scenario.current_time_index
    return {
        "scenario_id": scenario.scenario_id,
        "num_timestamps": len(scenario.timestamps_seconds),
        "current_time_index": current,
        "num_tracks": len(tracks),
        "tracks_by_type": {
            name: by_type[name] for name in (t.label for t in ObjectType) if by_type[name]
        },
        "valid_at_current": sum(
            1 for t in tracks if current < len(t.states) and t.states[current].valid
        ),
        "num_map_features": len(scenario.map_features),
        "map_features_by_kind": {k: by_kind[k] for k in kind_order if by_kind[k]},
        "num_dynamic_map_states": len(scenario.dynamic_map_states),
        "sdc_track_index": scenario.sdc_track_index,
        "sdc_track_id": (
            tracks[scenario.sdc_track_index].id
            if 0 <= scenario.sdc_track_index < len(tracks)
            else None
        ),
        "tracks_to_predict": [
            {
                "track_index": p.track_index,
                "track_id": tracks[p.track_index].id if 0 <= p.track_index < len(tracks) else None,
                "difficulty": _DIFFICULTY_NAMES.get(p.difficulty, str(p.difficulty)),
            }
            for p in scenario.tracks_to_predict
        ],
        "objects_of_interest": list(scenario.objects_of_interest),
    }


def _format_counts(counts: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in counts.items()) or "none"


def _print_text(path: str, index: int, offset: int, info: dict) -> None:
    predict = (
        ", ".join(
            f"{p['track_index']} (id {p['track_id']}, {p['difficulty']})"
            for p in info["tracks_to_predict"]
        )
        or "none"
    )
    print(f"{path} record {index} (offset {offset})")
    print(f"  scenario_id         {info['scenario_id']}")
    print(f"  timestamps          {info['num_timestamps']}")
    print(f"  current_time_index  {info['current_time_index']}")
    print(
        f"  tracks              {info['num_tracks']}: {_format_counts(info['tracks_by_type'])}"
        f" ({info['valid_at_current']} valid at the current step)"
    )
    print(
        f"  map_features        {info['num_map_features']}: "
        f"{_format_counts(info['map_features_by_kind'])}"
    )
    print(f"  dynamic_map_states  {info['num_dynamic_map_states']}")
    print(f"  sdc_track_index     {info['sdc_track_index']} (id {info['sdc_track_id']})")
    print(f"  tracks_to_predict   {len(info['tracks_to_predict'])}: {predict}")


def _report_skipped(stats: ReadStats) -> None:
    if stats.skipped:
        print(
            f"drope-womd: skipped {stats.skipped} damaged record(s) ({stats.records} good)",
            file=sys.stderr,
        )


def cmd_inspect(args: argparse.Namespace) -> int:
    stats = ReadStats()
    found = []
    for located in iter_located_scenarios(args.files, skip_corrupt=args.skip_corrupt, stats=stats):
        info = summarize(located.scenario)
        if args.json:
            found.append(
                {
                    "path": located.path,
                    "record_index": located.record_index,
                    "offset": located.offset,
                    **info,
                }
            )
        else:
            _print_text(located.path, located.record_index, located.offset, info)
    if args.json:
        json.dump(
            {
                "scenarios": found,
                "records": stats.records,
                "skipped": stats.skipped,
                "errors": stats.errors,
            },
            sys.stdout,
            indent=2,
        )
        print()
    _report_skipped(stats)
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from drope_traj.womd.render import (  # matplotlib only here
        RenderError,
        check_drawable,
        render_scenario,
    )

    stats = ReadStats()
    for k, located in enumerate(
        iter_located_scenarios(args.file, skip_corrupt=args.skip_corrupt, stats=stats)
    ):
        if k == args.index:
            arrays = scenario_to_arrays(located.scenario)
            where = f"{located.path} record {located.record_index}"
            try:
                for warning in check_drawable(arrays):
                    print(f"drope-womd: warning: {where}: {warning}", file=sys.stderr)
                out = render_scenario(arrays, args.output, step=args.step, dpi=args.dpi)
            except RenderError as exc:
                raise RenderError(f"{where}: {exc}") from None
            print(
                f"wrote {out} (scenario {arrays.scenario_id}, {located.path} record "
                f"{located.record_index})"
            )
            _report_skipped(stats)
            return 0
    _report_skipped(stats)
    raise ValueError(
        f"{args.file}: no scenario with index {args.index} (the file holds {stats.records})"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drope-womd", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("inspect", help="summarise every scenario in the given files")
    p.add_argument("files", nargs="+", metavar="FILE", help="TFRecord files or glob patterns")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.add_argument(
        "--skip-corrupt", action="store_true", help="skip damaged records and report how many"
    )
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("render", help="draw one scenario top-down to a PNG")
    p.add_argument("file", metavar="FILE", help="TFRecord file (or glob pattern)")
    p.add_argument("--index", type=int, default=0, help="which scenario of the file (0-based)")
    p.add_argument("--step", type=int, default=None, help="time step to draw (default: current)")
    p.add_argument("-o", "--output", required=True, help="output PNG path")
    p.add_argument("--dpi", type=int, default=150)
    p.add_argument(
        "--skip-corrupt", action="store_true", help="skip damaged records and report how many"
    )
    p.set_defaults(func=cmd_render)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``drope-womd``; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="drope-womd: %(message)s")
    try:
        return args.func(args)
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_IO
    except (TFRecordError, OSError, ValueError) as exc:
        message = str(exc)
        output = getattr(args, "output", None)
        if isinstance(exc, OSError) and exc.errno in IO_ERRNOS and output:
            # a write() on a full disk names no file: say what was being written, and where
            message = (
                f"{exc.strerror or exc} (errno {exc.errno}) while writing {output} "
                f"(under {os.path.dirname(os.path.abspath(output))})"
            )
        print(f"drope-womd: error: {' '.join(message.split())}", file=sys.stderr)
        return exit_code_of(exc)


if __name__ == "__main__":
    sys.exit(main())
