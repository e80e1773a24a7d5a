"""``python -m drope_traj.analysis.learning_curve RUN``: closed-loop learning curve of one run.

Scores every step checkpoint that :class:`~drope_traj.model.callbacks.StepCheckpoints` left in
``RUN/checkpoints/curve/`` with ``drope-eval`` (same experiment and overrides as the run, read
from ``RUN/.hydra/overrides.yaml``), then writes ``<out>.md``, ``<out>.csv`` and ``<out>.png``:
realism, gap closed, both minADEs, collision and off-road rates against scenes seen, with the
constant-velocity and logged-future levels drawn on the same scenes, and the training CPU-hours
of each point. Each checkpoint's evaluation lands in ``RUN/curve/step_<N>/`` and is skipped when
its ``metrics.json`` exists, so an interrupted curve resumes.

Example (``results/learning_curve.md``; options and RUN in any order)::

    python -m drope_traj.analysis.learning_curve logs/converge/train --out results/learning_curve
    drope-bench learning-curve --out results/learning_curve logs/converge/train
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import shlex
import subprocess
import sys
import time
from pathlib import Path

from omegaconf import OmegaConf

from drope_traj.bench.common import machine_line, save_figure
from drope_traj.core.fileio import atomic_write_text, write_csv
from drope_traj.core.paths import PROJECT_ROOT

log = logging.getLogger(__name__)
#: Progress lines of this suite (set up by drope_traj.bench.cli).
LOG_FORMAT = "%(message)s"

#: (CSV column, metrics key without the split prefix) of every curve value.
COLUMNS = (
    ("metametric", "metametric"),
    ("cv_metametric", "cv/metametric"),
    ("log_metametric", "log/metametric"),
    ("gap_closed", "gap_closed/metametric"),
    ("gap_kinematic", "gap_closed/kinematic_metrics"),
    ("gap_interactive", "gap_closed/interactive_metrics"),
    ("gap_map_based", "gap_closed/map_based_metrics"),
    ("wosac_minADE", "wosac_minADE"),
    ("cv_wosac_minADE", "cv/min_average_displacement_error"),
    ("agent_minADE", "agent_minADE"),
    ("cv_agent_minADE", "cv_agent_minADE"),
    ("collision_rate", "simulated_collision_rate"),
    ("cv_collision_rate", "cv/simulated_collision_rate"),
    ("log_collision_rate", "log/simulated_collision_rate"),
    ("offroad_rate", "simulated_offroad_rate"),
    ("cv_offroad_rate", "cv/simulated_offroad_rate"),
    ("log_offroad_rate", "log/simulated_offroad_rate"),
    ("lane_offset_8s", "lane_offset_8s"),
    ("cv_lane_offset_8s", "cv/lane_offset_8s"),
    ("log_lane_offset_8s", "log/lane_offset_8s"),
    ("own_lane_offset_4s", "own_lane_offset_4s"),
    ("cv_own_lane_offset_4s", "cv/own_lane_offset_4s"),
    ("log_own_lane_offset_4s", "log/own_lane_offset_4s"),
    ("moving_loss", "moving_loss"),
    ("loss", "loss"),
)


def curve_checkpoints(run: Path) -> list[tuple[Path, dict]]:
    """``(checkpoint, its step record)`` pairs in step order."""
    out = []
    for ckpt in sorted((run / "checkpoints" / "curve").glob("step_*.ckpt")):
        side = ckpt.with_suffix(".json")
        record = (
            json.loads(side.read_text())
            if side.is_file()
            else {"step": int(ckpt.stem.split("_")[1])}
        )
        out.append((ckpt, record))
    return out


def eval_command(run: Path, ckpt: Path, out: Path, split: str, extra: list[str]) -> list[str]:
    """The ``drope-eval`` command that scores ``ckpt`` with the run's own overrides."""
    overrides = [
        str(o)
        for o in OmegaConf.load(run / ".hydra" / "overrides.yaml")
        if not str(o).startswith(("hydra.", "ckpt_path=", "trainer.max_steps="))
    ]
    return [
        sys.executable,
        "-m",
        "drope_traj.apps.eval",
        *overrides,
        f"ckpt_path={ckpt.resolve()}",
        f"split={split}",
        f"hydra.run.dir={out.resolve()}",
        "num_pictures=2",
        "gif=false",
        *extra,
    ]


def evaluate_curve(run: Path, split: str, extra: list[str]) -> list[dict[str, float]]:
    """Evaluate every step checkpoint (resuming) and return one row per point."""
    rows = []
    for ckpt, record in curve_checkpoints(run):
        out = run / "curve" / ckpt.stem
        metrics_file = out / "metrics.json"
        if not metrics_file.is_file():
            cmd = eval_command(run, ckpt, out, split, extra)
            log.info("scoring %s: %s", ckpt.name, shlex.join(cmd))
            start = time.perf_counter()
            result = subprocess.run(cmd, cwd=PROJECT_ROOT, capture_output=True, text=True)
            if result.returncode != 0:
                raise SystemExit(
                    f"learning_curve: drope-eval of {ckpt} failed (exit {result.returncode}):\n"
                    f"{result.stderr[-2000:]}"
                )
            log.info("%s scored in %.0f s", ckpt.name, time.perf_counter() - start)
        metrics = json.loads(metrics_file.read_text())
        row: dict[str, float] = {
            "step": record["step"],
            "scenes_seen": record.get("scenes_seen", math.nan),
            "train_cpu_h": record.get("train_cpu_s", math.nan) / 3600,
            "train_wall_h": record.get("train_wall_s", math.nan) / 3600,
        }
        for column, key in COLUMNS:
            row[column] = float(metrics.get(f"{split}/{key}", math.nan))
        rows.append(row)
    return rows


def _fmt(v: float, digits: int = 3) -> str:
    if isinstance(v, int):
        return str(v)
    return "—" if not math.isfinite(v) else f"{v:.{digits}f}"


def markdown(rows: list[dict[str, float]], command: str, run: Path, split: str, figure: str) -> str:
    head = [
        "| step | scenes seen | train CPU-h | realism | gap closed | kin. / inter. / map gap | "
        "WOSAC minADE (CV) | agent minADE (CV) | collision (CV / log) | off-road (CV / log) | "
        "lane offset 8 s, m (CV / log) | log's lane 4 s, m (CV / log) | val loss (moving) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        head.append(
            f"| {int(r['step'])} "
            f"| {int(r['scenes_seen']) if math.isfinite(r['scenes_seen']) else '—'} "
            f"| {_fmt(r['train_cpu_h'], 2)} | {_fmt(r['metametric'])} | {_fmt(r['gap_closed'])} "
            f"| {_fmt(r['gap_kinematic'], 2)} / {_fmt(r['gap_interactive'], 2)} "
            f"/ {_fmt(r['gap_map_based'], 2)} "
            f"| {_fmt(r['wosac_minADE'], 2)} ({_fmt(r['cv_wosac_minADE'], 2)}) "
            f"| {_fmt(r['agent_minADE'], 2)} ({_fmt(r['cv_agent_minADE'], 2)}) "
            f"| {_fmt(r['collision_rate'])} "
            f"({_fmt(r['cv_collision_rate'])} / {_fmt(r['log_collision_rate'])}) "
            f"| {_fmt(r['offroad_rate'])} "
            f"({_fmt(r['cv_offroad_rate'])} / {_fmt(r['log_offroad_rate'])}) "
            f"| {_fmt(r['lane_offset_8s'], 2)} "
            f"({_fmt(r['cv_lane_offset_8s'], 2)} / {_fmt(r['log_lane_offset_8s'], 2)}) "
            f"| {_fmt(r['own_lane_offset_4s'], 2)} ({_fmt(r['cv_own_lane_offset_4s'], 2)} / "
            f"{_fmt(r['log_own_lane_offset_4s'], 2)}) "
            f"| {_fmt(r['loss'])} ({_fmt(r['moving_loss'])}) |"
        )
    ref = rows[-1] if rows else {}
    levels = (
        (
            f"Realism floor (constant velocity) {_fmt(ref.get('cv_metametric', math.nan))}, "
            "ceiling (the logged future as every rollout) "
            f"{_fmt(ref.get('log_metametric', math.nan))} "
            f"on the same {split} scenes. Gap closed = (model − CV) / (log − CV)."
        )
        if rows
        else ""
    )
    return "\n".join(
        [
            "# Learning curve",
            "",
            f"Command: `{command}`  ",
            f"Run: `{run}`  ",
            f"Machine: {machine_line()}",
            "",
            levels,
            "",
            *head,
            "",
            f"![learning curve]({figure})",
            "",
        ]
    )


def plot(rows: list[dict[str, float]], path: Path) -> None:
    """Six panels against scenes seen (log axis), references as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [r["scenes_seen"] if math.isfinite(r["scenes_seen"]) else r["step"] for r in rows]
    panels = (
        ("realism meta-metric ↑", "metametric", "cv_metametric", "log_metametric"),
        ("gap closed ↑", "gap_closed", None, None),
        ("WOSAC minADE (m) ↓", "wosac_minADE", "cv_wosac_minADE", None),
        ("per-agent 2 Hz minADE (m) ↓", "agent_minADE", "cv_agent_minADE", None),
        ("collision rate ↓", "collision_rate", "cv_collision_rate", "log_collision_rate"),
        ("off-road rate ↓", "offroad_rate", "cv_offroad_rate", "log_offroad_rate"),
    )
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for ax, (title, key, cv, logged) in zip(axes.flat, panels, strict=True):
        ax.plot(x, [r[key] for r in rows], "o-", color="C0", label="model")
        if cv:
            ax.axhline(rows[-1][cv], color="C3", ls="--", label="constant velocity")
        if logged:
            ax.axhline(rows[-1][logged], color="C2", ls=":", label="logged future")
        if key == "gap_closed":
            for level, _name in ((0.0, "CV"), (1.0, "log")):
                ax.axhline(level, color="0.6", lw=0.8)
            for k, c in (
                ("gap_kinematic", "C1"),
                ("gap_interactive", "C4"),
                ("gap_map_based", "C5"),
            ):
                ax.plot(x, [r[k] for r in rows], ".-", color=c, lw=0.8, label=k.replace("gap_", ""))
        ax.set_xscale("log")
        ax.set_xlim(min(x) / 1.5, max(x) * 1.5)
        ax.set_title(title)
        ax.set_xlabel("training scenes seen")
        ax.legend(fontsize=7)
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="training run folder (holds checkpoints/curve/)")
    parser.add_argument(
        "--out",
        type=Path,
        default=PROJECT_ROOT / "results" / "learning_curve",
        help="output path without suffix (.md, .csv, .png)",
    )
    parser.add_argument("--split", default="val", choices=("val", "test"))
    parser.add_argument(
        "overrides", nargs="*", help="extra drope-eval overrides (e.g. model.num_eval_rollouts=32)"
    )


def run(args: argparse.Namespace) -> int:
    """Score the run's step checkpoints and write ``args.out`` .md / .csv / .png."""
    curve = args.run / "checkpoints" / "curve"
    if not curve.is_dir():
        raise SystemExit(
            f"learning_curve: {args.run}: no checkpoints/curve/ folder "
            "(train with callbacks.step_checkpoints)"
        )
    rows = evaluate_curve(args.run, args.split, args.overrides)
    if not rows:
        raise SystemExit(f"learning_curve: {curve}: no step_*.ckpt")
    command = shlex.join([*args.program.split(), *args.argv])
    write_csv(args.out.with_suffix(".csv"), rows, list(rows[0]))  # one row per checkpoint
    plot(rows, args.out.with_suffix(".png"))
    atomic_write_text(
        args.out.with_suffix(".md"),
        markdown(rows, command, args.run, args.split, args.out.with_suffix(".png").name),
    )
    print(args.out.with_suffix(".md").read_text())
    return 0


if __name__ == "__main__":
    from drope_traj.bench.cli import standalone

    sys.exit(standalone(sys.modules[__name__]))
