"""``drope-bench generate``: end-to-end rate, memory and content of SUMO scene generation.

Each requested size runs ``drope-generate``'s own code path (``generate_dataset`` with the
default ``conf/generate.yaml`` plus the given overrides) in a fresh process, so the reported
peak memory of that process and of its workers belongs to that size alone; comparing sizes
shows whether memory stays flat in the number of scenes. The scenes written are then read
back through the WOMD reader to report the content: objects within 100 m of the SDC at the
current step, tracks per scene, tracks to predict, bytes per scene.

Results go to ``results/generate.json`` and ``results/generate.md``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import resource
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from drope_traj.apps.config import compose
from drope_traj.core.paths import PROJECT_ROOT
from drope_traj.womd.arrays import ObjectType
from drope_traj.womd.convert import load_scenarios


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=[256, 768],
        help="numbers of scenes to generate, one fresh run each",
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--override",
        action="append",
        default=[],
        help="extra conf/generate.yaml override (repeatable)",
    )
    parser.add_argument("--tmp-dir", type=Path, default=None)
    parser.add_argument("--out-dir", type=Path, default=PROJECT_ROOT / "results")


def _overrides(num_scenes: int, workers: int, output_dir: Path, extra: list[str]) -> list[str]:
    """All scenes in train: the rate does not depend on how they are split."""
    return [
        f"output_dir={output_dir}",
        f"workers={workers}",
        f"splits.train.num_scenes={num_scenes}",
        "splits.val.num_scenes=0",
        "splits.test.num_scenes=0",
        *extra,
    ]


def _run_size(overrides: list[str]) -> dict:
    """Generate in this (fresh) process; report wall time and peak memory."""
    from drope_traj.sumo.config import build_config
    from drope_traj.sumo.generator import generate_dataset

    cfg = build_config(compose("generate", overrides))
    t0 = time.perf_counter()
    summary = generate_dataset(cfg, progress=False)
    wall = time.perf_counter() - t0
    usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    cpu = sum(u.ru_utime + u.ru_stime for u in usage)
    return {
        "scenes": summary.made_scenes,
        "wall_s": round(wall, 2),
        "scenes_per_min": round(60.0 * summary.made_scenes / wall, 1),
        "ms_per_scene": round(1000.0 * wall / max(summary.made_scenes, 1), 1),
        "cpu_s_per_scene": round(cpu / max(summary.made_scenes, 1), 3),
        "scenes_per_min_if_cores_free": round(
            60.0 * min(cfg.workers, os.cpu_count() or 1) * summary.made_scenes / cpu, 1
        ),
        "peak_rss_main_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "peak_rss_worker_mib": round(
            resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1
        ),
        "mean_speed_per_simulation_mps": summary.mean_speed_per_simulation,
        "windows": summary.windows,
        "jammed_windows": summary.jammed_windows,
        "objects_by_type": summary.objects_by_type,
        "map_features_by_kind": summary.map_features_by_kind,
    }


def _content(output_dir: Path) -> dict:
    """Per-scene content figures, streamed from the written shards."""
    near, tracks, predict, vehicles, peds, cyclists = [], [], [], [], [], []
    files = sorted(output_dir.glob("*/*.tfrecord"))
    for s in load_scenarios(files):
        c = s.current_index
        d = np.hypot(s.x[:, c] - s.x[s.sdc_index, c], s.y[:, c] - s.y[s.sdc_index, c])
        mask = s.valid[:, c] & (d <= 100.0)
        near.append(int(mask.sum()) - 1)
        tracks.append(s.num_objects)
        predict.append(len(s.tracks_to_predict))
        vehicles.append(int((mask & (s.object_type == ObjectType.VEHICLE)).sum()))
        peds.append(int((mask & (s.object_type == ObjectType.PEDESTRIAN)).sum()))
        cyclists.append(int((mask & (s.object_type == ObjectType.CYCLIST)).sum()))
    size = sum(f.stat().st_size for f in files)

    def pct(v: list[int]) -> list[float]:
        return [float(x) for x in np.percentile(v, [10, 50, 90])]

    return {
        "objects_within_100m_p10_p50_p90": pct(near),
        "tracks_p10_p50_p90": pct(tracks),
        "vehicles_within_100m_median": float(np.median(vehicles)),
        "pedestrians_within_100m_median": float(np.median(peds)),
        "cyclists_within_100m_median": float(np.median(cyclists)),
        "tracks_to_predict_mean": round(float(np.mean(predict)), 2),
        "mb_per_scene": round(size / 1e6 / max(len(tracks), 1), 3),
    }


def _machine() -> dict:
    load = os.getloadavg()
    return {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "load_average_1_5_15_at_end": [round(x, 2) for x in load],
        "note": "shared machine: other helpers ran tests and benchmarks at the same time",
    }


def _markdown(report: dict) -> str:
    lines = [
        "# SUMO scene generation: end-to-end rate",
        "",
        f"Command: `{report['command']}`",
        "",
        f"Machine: {report['machine']['platform']}, {report['machine']['cpu_count']} CPUs, "
        f"Python {report['machine']['python']}. {report['machine']['note']} "
        f"(load average at the end: {report['machine']['load_average_1_5_15_at_end']}), "
        "so the wall-clock rates are lower bounds. The CPU column counts this run's own "
        "processes (main, workers, SUMO tools); 'if the cores were free' is workers x 60 / "
        "CPU s per scene, i.e. the rate with no other load (derived, not observed).",
        "",
        "| scenes | workers | wall s | scenes/min | ms/scene | CPU s/scene | "
        "scenes/min if the cores were free | peak RSS main MiB | peak RSS worker MiB | "
        "windows (jammed) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["runs"]:
        lines.append(
            f"| {r['scenes']} | {report['workers']} | {r['wall_s']} | "
            f"{r['scenes_per_min']} | {r['ms_per_scene']} | {r['cpu_s_per_scene']} | "
            f"{r['scenes_per_min_if_cores_free']} | {r['peak_rss_main_mib']} | "
            f"{r['peak_rss_worker_mib']} | {r['windows']} ({r['jammed_windows']}) |"
        )
    lines += ["", "Content of the largest run (read back through the WOMD reader):", ""]
    for k, v in report["content"].items():
        lines.append(f"- {k}: {v}")
    last = report["runs"][-1]
    lines += [
        "",
        f"- mean vehicle speed per simulation (m/s): {last['mean_speed_per_simulation_mps']}",
        f"- objects by type: {last['objects_by_type']}",
        f"- map features by kind: {last['map_features_by_kind']}",
        "",
        "Windows: 9.1 s, stride 5 s (overlap 45 %), SDCs >= 150 m apart within a window.",
        "",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    ctx = mp.get_context("spawn")
    runs = []
    with tempfile.TemporaryDirectory(prefix="drope-bench-generate-", dir=args.tmp_dir) as tmp:
        for size in args.sizes:
            out = Path(tmp) / f"n{size}"
            with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
                res = pool.submit(
                    _run_size, _overrides(size, args.workers, out, args.override)
                ).result()
            print(
                f"{size} scenes: {res['wall_s']} s, {res['scenes_per_min']} scenes/min, "
                f"peak RSS main {res['peak_rss_main_mib']} MiB, "
                f"worker {res['peak_rss_worker_mib']} MiB"
            )
            runs.append(res)
        content = _content(Path(tmp) / f"n{args.sizes[-1]}")
    print(json.dumps(content, indent=1))
    extra = " ".join(f"--override {o}" for o in args.override)
    report = {
        "command": f"drope-bench generate --sizes {' '.join(map(str, args.sizes))} "
        f"--workers {args.workers} {extra}".strip(),
        "machine": _machine(),
        "workers": args.workers,
        "runs": runs,
        "content": content,
    }
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "generate.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out_dir / "generate.md").write_text(_markdown(report))
    print(f"wrote {args.out_dir / 'generate.json'} and {args.out_dir / 'generate.md'}")
    return 0
