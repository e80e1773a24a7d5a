"""The main job on the embedded data: generate -> preprocess -> train -> closed-loop eval.

``python -m drope_traj.apps.quickstart`` (what ``make quickstart`` runs) chains the project's own
Hydra apps exactly as a user would type them, so every step can also be re-run by hand: the
commands are printed before they run. Generation and preprocessing resume, so a second run only
trains and evaluates again. Outputs land under ``logs/quickstart/`` (checkpoints, metrics table,
pictures). Without a terminal (``make quickstart > log 2>&1``) every long step writes plain
progress lines (training's first, with its ETA, after 10 steps); the run ends with each stage's
wall time and the total.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from drope_traj.core.paths import PROJECT_ROOT
from drope_traj.core.progress import clock

SPLITS = ("train", "val", "test")


Step = tuple[str, str, list[str]]  # (name, module, Hydra overrides)


def _command(module: str, overrides: list[str]) -> str:
    return shlex.join(["python", "-m", module, *overrides])


#: (stage, wall seconds) of the stages run so far, for the times printed at the end.
TIMES: list[tuple[str, float]] = []


def _run(step: str, module: str, overrides: list[str]) -> None:
    """Run one step in the foreground, its output (progress bars too) straight to the terminal."""
    print(f"\n=== {step}: {_command(module, overrides)}", flush=True)
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", module, *overrides], cwd=PROJECT_ROOT)
    seconds = time.perf_counter() - start
    TIMES.append((step, seconds))
    if result.returncode != 0:
        raise SystemExit(f"quickstart: step '{step}' failed with exit code {result.returncode}")
    print(f"=== {step}: done in {clock(seconds)}", flush=True)


def _run_together(steps: list[Step], log_dir: Path) -> None:
    """Run independent steps at once, each writing to ``<log_dir>/<step>.log``.

    The preprocessing of the three splits: one file per worker process leaves a core idle on
    the one-file val and test splits, and each app start imports torch (~2 s); side by side
    they share the cores (the quickstart's 640 scenes: 58 -> 49 s on 2 cores,
    ``results/quickstart_time.md``)."""
    log_dir.mkdir(parents=True, exist_ok=True)
    running = []
    start = time.perf_counter()
    for step, module, overrides in steps:
        log = log_dir / f"{step.replace(' ', '_')}.log"
        print(f"\n=== {step}: {_command(module, overrides)}  (output: {log})", flush=True)
        with log.open("w") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", module, *overrides],
                cwd=PROJECT_ROOT,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        running.append((step, proc, log))
    failed = []
    for step, proc, log in running:
        code = proc.wait()
        lines = log.read_text(errors="replace").splitlines()
        if code != 0:
            failed.append(step)
            print(f"=== {step}: failed with exit code {code}; the end of {log}:", flush=True)
            print("\n".join(lines[-15:]), flush=True)
        else:
            print(f"=== {step}: {lines[-1] if lines else 'done'}", flush=True)
    seconds = time.perf_counter() - start
    words = {step.split()[0] for step, _, _ in steps}
    name = f"{words.pop()} ({len(steps)} side by side)" if len(words) == 1 else "side by side"
    TIMES.append((name, seconds))
    if failed:
        raise SystemExit(f"quickstart: step(s) {', '.join(repr(f) for f in failed)} failed")
    print(f"=== {len(steps)} steps done in {clock(seconds)}", flush=True)


def stage_times(times: list[tuple[str, float]], total: float) -> str:
    """One line per stage with its wall time, then the total (what the README's timing counts)."""
    width = max([len(name) for name, _ in times] + [5])
    lines = [f"quickstart: {name:<{width}}  {clock(sec)}" for name, sec in times]
    return "\n".join(["", *lines, f"quickstart: {'total':<{width}}  {clock(total)}"])


def _in_project(path: Path) -> Path:
    """``path`` as an absolute path, relative ones taken from the project root."""
    return path if path.is_absolute() else (PROJECT_ROOT / path).resolve()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m drope_traj.apps.quickstart", description=__doc__)
    p.add_argument(
        "--data-dir",
        default="data",
        help="root of generated/ and processed/ (relative: to the project root)",
    )
    p.add_argument("--train-scenes", type=int, default=512)
    p.add_argument("--val-scenes", type=int, default=64)
    p.add_argument("--test-scenes", type=int, default=64)
    p.add_argument("--seed", type=int, default=0, help="generation seed")
    p.add_argument(
        "--out",
        default="logs/quickstart",
        help="run directory for train and eval (relative: to the project root)",
    )
    p.add_argument("--skip-train", action="store_true", help="evaluate the existing checkpoint")
    p.add_argument(
        "overrides", nargs="*", help="extra Hydra overrides for train and eval (e.g. model=rpe)"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    TIMES.clear()
    start = time.perf_counter()
    try:
        _main(args)
    finally:  # after a failed stage too: what ran, and how long
        print(stage_times(TIMES, time.perf_counter() - start), flush=True)
    return 0


def _main(args: argparse.Namespace) -> None:
    # The steps run in the project root; relative paths mean the same folders for every step
    # (and for the summary read here) wherever this is started from.
    data, out = (_in_project(Path(p)) for p in (args.data_dir, args.out))
    _run(
        "generate",
        "drope_traj.apps.generate",
        [
            f"output_dir={data / 'generated'}",
            f"seed={args.seed}",
            f"splits.train.num_scenes={args.train_scenes}",
            f"splits.val.num_scenes={args.val_scenes}",
            f"splits.test.num_scenes={args.test_scenes}",
        ],
    )
    _run_together(
        [
            (
                f"preprocess {split}",
                "drope_traj.apps.preprocess",
                [
                    f"input={data / 'generated' / split}/*.tfrecord*",
                    f"output_dir={data / 'processed' / split}",
                    f"num_workers={min(2, os.cpu_count() or 1) if split == 'train' else 1}",
                ],
            )
            for split in SPLITS
        ],
        out / "preprocess",
    )
    common = ["experiment=quickstart", f"paths.data_dir={data}", *args.overrides]
    if not args.skip_train:
        _run("train", "drope_traj.apps.train", [*common, f"hydra.run.dir={out / 'train'}"])
    ckpt = out / "train" / "checkpoints" / "last.ckpt"
    _run(
        "closed-loop eval",
        "drope_traj.apps.eval",
        [*common, f"ckpt_path={ckpt}", f"hydra.run.dir={out / 'eval'}"],
    )
    print(summary(out / "eval" / "metrics.json"))
    print(f"\nquickstart: metrics table and pictures in {out / 'eval'}")


def summary(metrics_json: Path, split: str = "test") -> str:
    """The headline of an evaluation: realism between its floor and ceiling, and the rates."""
    m = json.loads(metrics_json.read_text())

    def get(key: str) -> float:
        return float(m.get(f"{split}/{key}", float("nan")))

    return (
        f"\nquickstart: realism {get('metametric'):.3f} between constant velocity "
        f"{get('cv/metametric'):.3f} and the log {get('log/metametric'):.3f} = "
        f"{100 * get('gap_closed/metametric'):.0f} % of the gap closed\n"
        f"quickstart: collision rate {100 * get('simulated_collision_rate'):.1f} % "
        f"(log {100 * get('log/simulated_collision_rate'):.1f} %, constant velocity "
        f"{100 * get('cv/simulated_collision_rate'):.1f} %), off-road rate "
        f"{100 * get('simulated_offroad_rate'):.1f} % "
        f"(log {100 * get('log/simulated_offroad_rate'):.1f} %, "
        f"constant velocity {100 * get('cv/simulated_offroad_rate'):.1f} %)\n"
        f"quickstart: WOSAC minADE {get('wosac_minADE'):.2f} m (constant velocity "
        f"{get('cv/min_average_displacement_error'):.2f} m); per-agent 2 Hz minADE "
        f"{get('agent_minADE'):.2f} m (constant velocity {get('cv_agent_minADE'):.2f} m)"
    )


if __name__ == "__main__":
    sys.exit(main())
