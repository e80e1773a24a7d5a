"""``drope-bench wosac``: seconds per scenario of the WOSAC metrics, cold and warm, and batch rate.

Measures on the public WOMD pair (32 rollouts, 2025 config):

* ``cold``: the first ``score_scenario`` call in a fresh process (map indexing and first-call
  allocations included; imports and file parsing are reported separately);
* ``warm``: the median of further calls;
* ``cli``: wall time of the whole ``drope-wosac`` command in a subprocess minus a subprocess
  that only starts the interpreter and imports the same modules;
* ``batch``: ``SimAgentsRealism.update`` on many perturbed copies of the pair at once, as
  scenarios per second;
* ``generated``: ``score_scenario`` on SUMO-generated scenes (``drope-generate num_scenes=16
  seed=11`` unless ``--generated`` names an existing output folder), 32 ``generated_rollouts``
  each, one warm call per scene after a first untimed one: median, p90 and max seconds.
  Generated maps signal every junction and hold ~200 lanes and up to ~128 tracks, which once
  took ~24 s per scene against 0.35 s on the real one.

The official TensorFlow implementation takes 110-143 s per scenario on this machine. The load
average is recorded because the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from drope_traj.core.fileio import atomic_write_text
from drope_traj.core.paths import PROJECT_ROOT

log = logging.getLogger(__name__)

SHARED_WOMD = (PROJECT_ROOT / ".." / "shared" / "womd").resolve()
OFFICIAL_SECONDS = (110.0, 143.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario", type=Path, default=SHARED_WOMD / "motion_data_one_scenario.tfrecord"
    )
    parser.add_argument("--rollouts", type=Path, default=SHARED_WOMD / "test_submission.binproto")
    parser.add_argument("--repeats", type=int, default=5, help="warm repetitions")
    parser.add_argument("--batch", type=int, default=16, help="scenarios in the batch run")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0 = torch default)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "results", help="output folder")
    parser.add_argument("--no-cli", action="store_true", help="skip the subprocess CLI timing")
    parser.add_argument(
        "--generated",
        type=Path,
        default=None,
        help="drope-generate output folder to time (default: generate one)",
    )
    parser.add_argument(
        "--generated-scenes",
        type=int,
        default=16,
        help="scenes to generate and time (0 = skip the generated scenes)",
    )
    parser.add_argument("--generated-seed", type=int, default=11, help="drope-generate seed")


def _subprocess_seconds(cmd: list[str]) -> tuple[float, float]:
    """``(wall, CPU)`` seconds of a child process (CPU = user + system, from rusage)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _cli_timing(scenario: Path, rollouts: Path, threads: int) -> dict[str, float]:
    startup = (
        "import drope_traj.metrics.scoring, drope_traj.womd.convert, drope_traj.womd.submission"
    )
    startup = f"import torch; torch.set_num_threads({threads}); {startup}"
    base = [_subprocess_seconds([sys.executable, "-c", startup]) for _ in range(2)]
    cmd = [
        sys.executable,
        "-m",
        "drope_traj.apps.wosac",
        "--scenario",
        str(scenario),
        "--rollouts",
        str(rollouts),
        "--json",
        "--threads",
        str(threads),
    ]
    full = [_subprocess_seconds(cmd) for _ in range(2)]
    (bw, bc), (fw, fc) = min(base), min(full)
    return {
        "cli_total_s": fw,
        "cli_total_cpu_s": fc,
        "interpreter_and_imports_s": bw,
        "interpreter_and_imports_cpu_s": bc,
        "cli_beyond_startup_s": fw - bw,
        "cli_beyond_startup_cpu_s": fc - bc,
    }


def _plausibility_timing(scenario, rollouts, repeats: int) -> dict[str, float]:
    """Seconds of the checks ``drope-wosac`` runs before scoring a scenario: the extent guard
    and the plausibility warnings (``implausible_rollouts``), cold (first call) and warm."""
    from drope_traj.womd.submission import check_rollout_extent, implausible_rollouts

    def once() -> float:
        t0 = time.perf_counter()
        check_rollout_extent(scenario, rollouts)
        implausible_rollouts(scenario, rollouts)
        return time.perf_counter() - t0

    cold = once()
    return {
        "plausibility_cold_s": cold,
        "plausibility_warm_median_s": statistics.median(once() for _ in range(max(repeats, 1))),
    }


def _absurd_timing(path: Path, scenario, rollouts, threads: int) -> dict[str, float]:
    """``drope-wosac`` on the submission with every y at 1e30 (scored in 2 min 26 s and 6.5 GB
    before the extent guard): wall seconds, exit status and the child's peak RSS."""
    import tempfile

    import numpy as np

    from drope_traj.womd.submission import SubmissionMetadata, write_submission

    far = replace(rollouts, y=np.full_like(rollouts.y, np.float32(1e30)))
    meta = SubmissionMetadata(
        account_name="bench@example.com",
        unique_method_name="absurd",
        authors=("bench",),
        affiliation="bench",
        description="every y at 1e30",
        method_link="https://example.com",
        uses_lidar_data=False,
        uses_camera_data=False,
        uses_public_model_pretraining=False,
        num_model_parameters="1",
        acknowledge_complies_with_closed_loop_requirement=True,
    )
    with tempfile.TemporaryDirectory() as tmp:
        [shard] = write_submission([(scenario, far)], tmp, meta, num_rollouts=rollouts.num_rollouts)
        cmd = [sys.executable, "-m", "drope_traj.apps.wosac", "--scenario", str(path)]
        cmd += ["--rollouts", str(shard), "--threads", str(threads)]
        # a fresh child for the peak RSS: RUSAGE_CHILDREN's maximum is over every child so far
        probe = (
            "import resource, subprocess, sys, time; t = time.perf_counter(); "
            "rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, "
            "stderr=subprocess.DEVNULL).returncode; "
            "print(time.perf_counter() - t, rc, "
            "resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
        )
        out = subprocess.run(
            [sys.executable, "-c", probe, *cmd], capture_output=True, text=True, check=True
        ).stdout.split()
    return {
        "absurd_s": float(out[0]),
        "absurd_exit": int(out[1]),
        "absurd_peak_rss_mb": int(out[2]) / 1024,
    }


def _perturbed(scenario, rollouts, count: int, seed: int = 0) -> tuple[list, list]:
    """``count`` copies of the pair with new ids and noisy rollouts (different feature values)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    scenarios, rollout_sets = [], []
    for i in range(count):
        sid = f"{scenario.scenario_id}-{i:04d}"
        scenarios.append(replace(scenario, scenario_id=sid))
        shape = rollouts.x.shape
        rollout_sets.append(
            replace(
                rollouts,
                scenario_id=sid,
                x=(rollouts.x + rng.normal(0, 0.3, shape)).astype(np.float32),
                y=(rollouts.y + rng.normal(0, 0.3, shape)).astype(np.float32),
                heading=(rollouts.heading + rng.normal(0, 0.02, shape)).astype(np.float32),
            )
        )
    return scenarios, rollout_sets


def generated_rollouts(scenario, num_rollouts: int = 32, seed: int = 0):
    """Deterministic non-trivial rollouts of a scenario: constant-velocity and noisy log copies.

    Even rollouts drive every sim agent straight on at its step-10 velocity scaled by a random
    factor (they run red lights, leave curved roads and hit queues); odd ones follow the logged
    future (constant velocity where it is invalid) plus a Gaussian random walk of 0.1-0.5 m
    per step and heading noise. Same inputs and seed give the same arrays.
    """
    import numpy as np

    from drope_traj.core.layout import WOMD_NUM_FUTURE
    from drope_traj.womd.rollouts import ScenarioRolloutArrays

    rng = np.random.default_rng(seed)
    c = scenario.current_index
    sim = np.nonzero(scenario.valid[:, c])[0]
    steps = np.arange(1, WOMD_NUM_FUTURE + 1) * 0.1
    fut = slice(c + 1, c + 1 + WOMD_NUM_FUTURE)
    x0, y0 = scenario.x[sim, c : c + 1], scenario.y[sim, c : c + 1]
    vx = np.asarray(scenario.vx, np.float64)[sim, c : c + 1]
    vy = np.asarray(scenario.vy, np.float64)[sim, c : c + 1]
    h0 = np.repeat(np.asarray(scenario.heading, np.float64)[sim, c : c + 1], WOMD_NUM_FUTURE, 1)
    fut_valid = scenario.valid[sim, fut]
    log_x = np.where(fut_valid, scenario.x[sim, fut], x0 + vx * steps)
    log_y = np.where(fut_valid, scenario.y[sim, fut], y0 + vy * steps)
    log_h = np.where(fut_valid, scenario.heading[sim, fut], h0)
    xs, ys, hs = [], [], []
    for r in range(num_rollouts):
        if r % 2 == 0:
            scale = 1 + rng.normal(0, 0.2, (len(sim), 1))
            xs.append(x0 + vx * scale * steps)
            ys.append(y0 + vy * scale * steps)
            hs.append(h0 + rng.normal(0, 0.02, h0.shape))
        else:
            walk = np.cumsum(rng.normal(0, 0.1 * (1 + r % 5), (2, len(sim), WOMD_NUM_FUTURE)), -1)
            xs.append(log_x + walk[0])
            ys.append(log_y + walk[1])
            hs.append(log_h + rng.normal(0, 0.05, log_h.shape))
    z = np.repeat(scenario.z[sim, c : c + 1], WOMD_NUM_FUTURE, 1)
    return ScenarioRolloutArrays(
        scenario_id=scenario.scenario_id,
        object_id=scenario.object_id[sim].copy(),
        x=np.asarray(xs, np.float32),
        y=np.asarray(ys, np.float32),
        z=np.broadcast_to(z, (num_rollouts, *z.shape)).astype(np.float32),
        heading=np.asarray(hs, np.float32),
    )


def _generated_timing(args: argparse.Namespace, num_rollouts: int) -> dict:
    """Seconds per generated scene (wall and CPU) of ``score_scenario``, plus the scene sizes."""
    import tempfile

    import numpy as np

    from drope_traj.metrics.scene import eval_agent_indices, sim_agent_indices
    from drope_traj.metrics.scoring import score_scenario
    from drope_traj.womd.arrays import MapKind
    from drope_traj.womd.convert import load_scenarios

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.generated
        if folder is None:
            folder = Path(tmp) / "generated"
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "drope_traj.apps.generate",
                    f"num_scenes={args.generated_scenes}",
                    f"seed={args.generated_seed}",
                    f"output_dir={folder}",
                ],
                check=True,
                stdout=subprocess.DEVNULL,
            )
        files = sorted(folder.glob("*/*.tfrecord"))
        scenes = []
        for scenario in load_scenarios(files):
            if len(scenes) == args.generated_scenes:
                break
            rollouts = generated_rollouts(scenario, num_rollouts, seed=0)
            score_scenario(scenario, rollouts, device=args.device)  # untimed first call
            t0, c0 = time.perf_counter(), time.process_time()
            score_scenario(scenario, rollouts, device=args.device)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            scenes.append(
                {
                    "scenario": scenario.scenario_id,
                    "sim_agents": int(len(sim_agent_indices(scenario))),
                    "scored": int(len(eval_agent_indices(scenario))),
                    "lanes": int((scenario.map_kind == MapKind.LANE).sum()),
                    "signals": int(scenario.signal_lane_id.shape[0]),
                    "wall_s": wall,
                    "cpu_s": cpu,
                }
            )
            log.info("generated %s: %.3f s", scenario.scenario_id, wall)
    wall = np.array([s["wall_s"] for s in scenes])
    cpu = np.array([s["cpu_s"] for s in scenes])
    return {
        "generated_source": str(args.generated)
        if args.generated
        else f"drope-generate num_scenes={args.generated_scenes} seed={args.generated_seed}",
        "generated_scenes": scenes,
        "generated_median_s": float(np.median(wall)),
        "generated_p90_s": float(np.percentile(wall, 90)),
        "generated_max_s": float(wall.max()),
        "generated_cpu_median_s": float(np.median(cpu)),
        "generated_cpu_p90_s": float(np.percentile(cpu, 90)),
        "generated_cpu_max_s": float(cpu.max()),
    }


def run(args: argparse.Namespace) -> int:
    if not args.scenario.is_file() or not args.rollouts.is_file():
        log.error("input not found: %s / %s", args.scenario, args.rollouts)
        return 2
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    import torch

    from drope_traj.metrics.scoring import score_scenario
    from drope_traj.womd.convert import load_scenarios
    from drope_traj.womd.submission import read_submission

    t_import = time.perf_counter() - t0
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    scenario = next(load_scenarios(args.scenario))
    rollouts = next(read_submission(args.rollouts))
    t_load = time.perf_counter() - t0

    t0, c0 = time.perf_counter(), time.process_time()
    score_scenario(scenario, rollouts, device=args.device)
    cold, cold_cpu = time.perf_counter() - t0, time.process_time() - c0
    warm, warm_cpu = [], []
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        score_scenario(scenario, rollouts, device=args.device)
        warm.append(time.perf_counter() - t0)
        warm_cpu.append(time.process_time() - c0)

    plausibility = _plausibility_timing(scenario, rollouts, args.repeats)
    absurd = (
        {}
        if args.no_cli
        else _absurd_timing(args.scenario, scenario, rollouts, torch.get_num_threads())
    )

    from drope_traj.metrics.realism import SimAgentsRealism

    scenarios, rollout_sets = _perturbed(scenario, rollouts, args.batch)
    metric = SimAgentsRealism(num_rollouts=rollouts.num_rollouts).to(args.device)
    t0, c0 = time.perf_counter(), time.process_time()
    metric.update(scenarios, rollout_sets)
    metric.compute()
    t_batch, t_batch_cpu = time.perf_counter() - t0, time.process_time() - c0
    cli = {} if args.no_cli else _cli_timing(args.scenario, args.rollouts, torch.get_num_threads())
    generated = _generated_timing(args, rollouts.num_rollouts) if args.generated_scenes else {}
    warm_median = statistics.median(warm)
    result = {
        "command": "drope-bench wosac " + " ".join(sys.argv[2:]),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "device": args.device,
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
        },
        "scenario": scenario.scenario_id,
        "rollouts": rollouts.num_rollouts,
        "sim_agents": int(len(rollouts.object_id)),
        "import_s": t_import,
        "load_pair_s": t_load,
        "cold_s": cold,
        "cold_cpu_s": cold_cpu,
        "warm_s": warm,
        "warm_median_s": warm_median,
        "warm_cpu_s": warm_cpu,
        "warm_cpu_median_s": statistics.median(warm_cpu),
        "batch_scenarios": args.batch,
        "batch_s": t_batch,
        "batch_cpu_s": t_batch_cpu,
        "batch_scenarios_per_s": args.batch / t_batch,
        "batch_rollout_scenes_per_s": args.batch * rollouts.num_rollouts / t_batch,
        **plausibility,
        "plausibility_share_of_warm": plausibility["plausibility_warm_median_s"] / warm_median,
        **absurd,
        **cli,
        **generated,
        "official_s_per_scenario": OFFICIAL_SECONDS,
        "speedup_vs_official_warm": [s / warm_median for s in OFFICIAL_SECONDS],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    json_path = args.out / "wosac_speed.json"
    atomic_write_text(json_path, json.dumps(result, indent=2) + "\n")
    md_path = args.out / "wosac_speed.md"
    atomic_write_text(md_path, _markdown(result))
    print(json.dumps(result, indent=2))
    return 0


def _markdown(r: dict) -> str:
    m = r["machine"]
    lines = [
        "# WOSAC metric speed",
        "",
        f"Command: `{r['command']}`",
        "",
        f"Machine: {m['platform']}, {m['cpu_count']} CPU cores, torch {m['torch']} "
        f"({m['torch_threads']} threads, device {m['device']}); load average "
        f"{m['loadavg_before'][0]:.1f} before / {m['loadavg_after'][0]:.1f} after "
        "(shared machine).",
        "",
        f"Input: public WOMD pair, scenario `{r['scenario']}`, {r['rollouts']} rollouts, "
        f"{r['sim_agents']} sim agents, 2025 config.",
        "",
        "| measurement | wall s | CPU s (process) |",
        "|---|---|---|",
        f"| imports (torch + package) | {r['import_s']:.3f} | |",
        f"| parse scenario + submission | {r['load_pair_s']:.3f} | |",
        f"| cold: first scenario in the process | {r['cold_s']:.3f} | {r['cold_cpu_s']:.3f} |",
        f"| warm: median of {len(r['warm_s'])} | {r['warm_median_s']:.3f} | "
        f"{r['warm_cpu_median_s']:.3f} |",
    ]
    if "plausibility_warm_median_s" in r:
        lines += [
            f"| checks before scoring (extent + plausibility), cold | "
            f"{r['plausibility_cold_s']:.3f} | |",
            f"| checks before scoring, warm median: "
            f"{100 * r['plausibility_share_of_warm']:.0f} % of the metric's warm median | "
            f"{r['plausibility_warm_median_s']:.3f} | |",
        ]
    if "absurd_s" in r:
        lines += [
            f"| `drope-wosac` on the submission with every y at 1e30 (refused, exit "
            f"{r['absurd_exit']}; peak RSS {r['absurd_peak_rss_mb']:.0f} MB) | "
            f"{r['absurd_s']:.3f} | |",
        ]
    if "cli_total_s" in r:
        lines += [
            f"| `drope-wosac` whole command | {r['cli_total_s']:.3f} "
            f"| {r['cli_total_cpu_s']:.3f} |",
            f"| interpreter + imports alone | {r['interpreter_and_imports_s']:.3f} | "
            f"{r['interpreter_and_imports_cpu_s']:.3f} |",
            f"| `drope-wosac` beyond start-up | {r['cli_beyond_startup_s']:.3f} | "
            f"{r['cli_beyond_startup_cpu_s']:.3f} |",
        ]
    if "generated_scenes" in r:
        lines += [
            f"| generated scenes ({len(r['generated_scenes'])}): median | "
            f"{r['generated_median_s']:.3f} | {r['generated_cpu_median_s']:.3f} |",
            f"| generated scenes: p90 | {r['generated_p90_s']:.3f} | "
            f"{r['generated_cpu_p90_s']:.3f} |",
            f"| generated scenes: max | {r['generated_max_s']:.3f} | "
            f"{r['generated_cpu_max_s']:.3f} |",
        ]
    lines += [
        "",
        f"Batch: {r['batch_scenarios']} perturbed copies in one `SimAgentsRealism.update`: "
        f"{r['batch_s']:.2f} s wall ({r['batch_cpu_s']:.2f} s CPU), "
        f"**{r['batch_scenarios_per_s']:.2f} scenarios/s** wall "
        f"({r['batch_rollout_scenes_per_s']:.0f} rollout scenes/s; "
        f"{r['batch_scenarios'] / r['batch_cpu_s']:.2f} scenarios per CPU-second).",
        "",
        f"Official TensorFlow implementation: {r['official_s_per_scenario'][0]:.0f}-"
        f"{r['official_s_per_scenario'][1]:.0f} s per scenario on this machine, i.e. the warm "
        f"path is {r['speedup_vs_official_warm'][0]:.0f}-{r['speedup_vs_official_warm'][1]:.0f}x "
        "faster.",
        "",
    ]
    if "generated_scenes" in r:
        lines += [
            f"Generated scenes: `{r['generated_source']}`, 32 `generated_rollouts` each "
            "(constant-velocity and noisy log copies), warm `score_scenario` per scene:",
            "",
            "| scenario | sim agents | scored | lanes | signals | wall s | CPU s |",
            "|---|---|---|---|---|---|---|",
            *(
                f"| `{s['scenario']}` | {s['sim_agents']} | {s['scored']} | {s['lanes']} | "
                f"{s['signals']} | {s['wall_s']:.3f} | {s['cpu_s']:.3f} |"
                for s in r["generated_scenes"]
            ),
            "",
        ]
    return "\n".join(lines)
