"""``drope-bench womd``: TFRecord write, read, parse and convert throughput.

The real WOMD record is repeated into one temporary TFRecord file of about ``--target-mb``
megabytes (200 by default); the file is then read start to end in four increasingly complete
passes:

* ``write``: ``TFRecordWriter`` (framing + both CRCs + fsync + atomic rename);
* ``read``: ``iter_records`` (framing, both CRCs verified);
* ``read+parse``: plus ``protos.Scenario.FromString``;
* ``read+parse+convert``: plus ``scenario_to_arrays`` (what ``load_scenarios`` does).

The file is read right after it was written, so it comes from the page cache: the numbers
measure this code, not the disk. MB are 10**6 bytes of the file.
Results go to ``results/womd_io.json`` and ``results/womd_io.md``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import google.protobuf
import numpy as np
from google.protobuf.internal import api_implementation

from drope_traj.bench.common import cpu_models
from drope_traj.core.fileio import atomic_write_text
from drope_traj.core.paths import PROJECT_ROOT
from drope_traj.womd import protos
from drope_traj.womd.convert import scenario_to_arrays
from drope_traj.womd.tfrecord import CRC_BACKEND, TFRecordWriter, iter_records

log = logging.getLogger(__name__)
#: Progress lines of this suite (set up by drope_traj.bench.cli).
LOG_FORMAT = "%(message)s"

DEFAULT_SOURCE = PROJECT_ROOT.parent / "shared" / "womd" / "motion_data_one_scenario.tfrecord"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--source",
        type=Path,
        default=DEFAULT_SOURCE,
        help="TFRecord whose first record is repeated (default: the WOMD sample)",
    )
    parser.add_argument(
        "--target-mb",
        type=float,
        default=200.0,
        help="size of the benchmark file in MB (10**6 bytes)",
    )
    parser.add_argument(
        "--repeats", type=int, default=2, help="passes per stage; the fastest is reported"
    )
    parser.add_argument("--tmp-dir", type=Path, default=None, help="where the file is written")
    parser.add_argument("--out-dir", type=Path, default=PROJECT_ROOT / "results")


def _machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": _cpu_name(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "protobuf": f"{google.protobuf.__version__} ({api_implementation.Type()})",
        "numpy": np.__version__,
        "crc32c": CRC_BACKEND,
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def _cpu_name() -> str:
    names = cpu_models()
    return names[0] if names else platform.processor() or "unknown"


def _timed(fn: Callable[[], int], repeats: int) -> tuple[float, int]:
    best, count = float("inf"), 0
    for _ in range(repeats):
        start = time.perf_counter()
        count = fn()
        best = min(best, time.perf_counter() - start)
    return best, count


def _stages(path: Path, record: bytes, copies: int) -> dict[str, Callable[[], int]]:
    def write() -> int:
        with TFRecordWriter(path) as writer:
            for _ in range(copies):
                writer.write(record)
        return copies

    def read() -> int:
        return sum(1 for _ in iter_records(path))

    def read_parse() -> int:
        return sum(1 for p in iter_records(path) if protos.Scenario.FromString(p) is not None)

    def read_parse_convert() -> int:
        n = 0
        for payload in iter_records(path):
            arrays = scenario_to_arrays(protos.Scenario.FromString(payload))
            n += arrays.num_objects > 0
        return n

    return {
        "write": write,
        "read": read,
        "read+parse": read_parse,
        "read+parse+convert": read_parse_convert,
    }


def run(args: argparse.Namespace) -> int:
    if not args.source.is_file():
        log.error("source file not found: %s (pass --source)", args.source)
        return 1
    record = next(iter_records(args.source))
    copies = max(1, round(args.target_mb * 1e6 / (len(record) + 16)))
    results = []
    with tempfile.TemporaryDirectory(dir=args.tmp_dir) as tmp:
        path = Path(tmp) / "bench.tfrecord"
        for stage, fn in _stages(path, record, copies).items():
            seconds, count = _timed(fn, args.repeats)
            assert count == copies, f"{stage}: {count} records, expected {copies}"
            size_mb = path.stat().st_size / 1e6
            results.append(
                {
                    "stage": stage,
                    "seconds": round(seconds, 4),
                    "records_per_s": round(copies / seconds, 1),
                    "mb_per_s": round(size_mb / seconds, 1),
                }
            )
            log.info(
                "%-20s %7.3f s  %9.1f records/s  %8.1f MB/s",
                stage,
                seconds,
                copies / seconds,
                size_mb / seconds,
            )
    report = {
        "command": f"drope-bench womd --target-mb {args.target_mb:g} --repeats {args.repeats}",
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "source": args.source.name,
        "record_bytes": len(record),
        "records": copies,
        "file_mb": round(copies * (len(record) + 16) / 1e6, 1),
        "repeats": args.repeats,
        "results": results,
    }
    report["machine"] = _machine()  # load average after the run
    _write_reports(report, args.out_dir)
    return 0


def _write_reports(report: dict, out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out_dir / "womd_io.json", out_dir / "womd_io.md"
    atomic_write_text(json_path, json.dumps(report, indent=2) + "\n")
    m = report["machine"]
    lines = [
        "# WOMD TFRecord I/O throughput",
        "",
        f"Command: `{report['command'].strip()}` ({report['date']})",
        "",
        (
            f"Machine: {m['processor']}, {m['cpu_count']} cores, {m['platform']}; Python "
            f"{m['python']}, protobuf {m['protobuf']}, numpy {m['numpy']}, CRC32C {m['crc32c']}. "
            f"1-minute load average at the end: {m['load_average_1min']} (the cores are shared; "
            "a higher load means lower numbers)."
        ),
        "",
        (
            f"Input: the real WOMD record ({report['record_bytes']:,} bytes) repeated "
            f"{report['records']} times = {report['file_mb']} MB, read from the page cache; "
            f"fastest of {report['repeats']} passes."
        ),
        "",
        "| stage | seconds | records/s | MB/s |",
        "|---|---:|---:|---:|",
    ]
    lines += [
        f"| {r['stage']} | {r['seconds']:.3f} | {r['records_per_s']:.1f} | {r['mb_per_s']:.1f} |"
        for r in report["results"]
    ]
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    log.info("wrote %s and %s", json_path, md_path)
