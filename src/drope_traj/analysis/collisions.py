"""``drope-bench collisions``: what kind of collisions a checkpoint makes, beside CV and the log.

The collision rate of ``drope-eval`` is one number; this suite rolls a checkpoint out on
``--batches`` batches of a split and sorts every scored object's first overlap by kind
(:mod:`drope_traj.metrics.collisions`: rear-end, hit from behind, sideswipe, head-on, crossing),
whether the other object was moving and whether the scored one was turning. Constant velocity
and the logged future (gaps filled, as the realism reference) go through the same counting, so
each kind reads between a floor and a ceiling. Example::

    drope-bench collisions --ckpt logs/converge/anchor_long/checkpoints/curve/step_002000.ckpt \\
        --overrides experiment=converge --split val --batches 4 --out results --name collisions

Writes ``<out>/<name>.{md,json,png}``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import torch

from drope_traj.bench.common import machine_line, save_figure
from drope_traj.core.fileio import atomic_write_text

SOURCES = ("model", "cv", "log")
LABELS = {"model": "model", "cv": "constant velocity", "log": "logged future"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", type=Path, required=True, help="checkpoint to roll out")
    parser.add_argument(
        "--overrides", nargs="*", default=["experiment=converge"], help="eval-config overrides"
    )
    parser.add_argument("--split", choices=("val", "test"), default="val")
    parser.add_argument("--batches", type=int, default=4, help="batches of the split to roll out")
    parser.add_argument("--rollouts", type=int, default=8, help="rollouts per scene")
    parser.add_argument("--seed", type=int, default=0, help="rollout seed of the first batch")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    parser.add_argument("--name", default="collisions", help="output file stem")


def count(events, counts: Counter) -> None:
    """Add one scenario's :class:`CollisionEvents` to ``counts`` (keys: see :func:`rows`)."""
    from drope_traj.metrics.collisions import KINDS

    counts["pairs"] += events.num_pairs
    counts["collided"] += int(events.kind.numel())
    for i, kind in enumerate(KINDS):
        of_kind = events.kind == i
        counts[kind] += int(of_kind.sum())
        counts[f"{kind}/other_stationary"] += int((of_kind & ~events.other_moving).sum())
        counts[f"{kind}/self_turning"] += int((of_kind & events.self_turning).sum())


def rows(counts: dict[str, Counter]) -> list[dict[str, float]]:
    """One row per kind (plus ``all``): rate per (rollout, scored object) for every source, and
    the model's shares with a stationary other and while turning."""
    from drope_traj.metrics.collisions import KINDS

    out = []
    for kind in ("all", *KINDS):
        key = "collided" if kind == "all" else kind
        row: dict[str, float] = {"kind": kind}  # type: ignore[dict-item]
        for src in SOURCES:
            row[f"{src}_rate"] = counts[src][key] / max(counts[src]["pairs"], 1)
        n = counts["model"][key]
        if kind != "all":
            row["model_other_stationary"] = counts["model"][f"{kind}/other_stationary"] / max(n, 1)
            row["model_self_turning"] = counts["model"][f"{kind}/self_turning"] / max(n, 1)
        out.append(row)
    return out


def markdown(
    table: list[dict[str, float]], counts: dict[str, Counter], command: str, figure: str
) -> str:
    lines = [
        "# Collision kinds: model, constant velocity and the logged future",
        "",
        f"Command: `{command}`  ",
        f"Machine: {machine_line()}  ",
        f"(rollout, scored object) pairs: {counts['model']['pairs']} per source. A pair counts at "
        "its first overlap (signed box distance < 0 at a log-valid future step, the test of "
        "WOSAC's collision rate), classified in the scored object's frame "
        "(`drope_traj.metrics.collisions`). Rates are pooled over all pairs of the split "
        "(`drope-eval`'s collision rate averages per scenario first).",
        "",
        "| kind | model | constant velocity | logged future | model: other stationary "
        "| model: while turning |",
        "|---|---|---|---|---|---|",
    ]
    for r in table:
        extra = (
            ("", "")
            if r["kind"] == "all"
            else (f"{r['model_other_stationary']:.0%}", f"{r['model_self_turning']:.0%}")
        )
        lines.append(
            f"| {r['kind'].replace('_', ' ')} | {r['model_rate']:.3f} | {r['cv_rate']:.3f} "
            f"| {r['log_rate']:.3f} | {extra[0]} | {extra[1]} |"
        )
    lines += ["", f"![collision kinds]({figure})", ""]
    return "\n".join(lines)


def plot(table: list[dict[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [r for r in table if r["kind"] != "all"]
    fig, ax = plt.subplots(figsize=(8, 3.6), constrained_layout=True)
    width = 0.27
    for i, (src, colour) in enumerate(zip(SOURCES, ("C0", "C3", "C2"), strict=True)):
        xs = [k + (i - 1) * width for k in range(len(kinds))]
        ax.bar(xs, [r[f"{src}_rate"] for r in kinds], width, color=colour, label=LABELS[src])
    ax.set_xticks(range(len(kinds)), [r["kind"].replace("_", " ") for r in kinds])
    ax.set_ylabel("collisions per (rollout, scored object)")
    ax.set_title("first collision of each scored object, by kind")
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import hydra
    from tqdm import tqdm

    from drope_traj.apps.config import compose
    from drope_traj.metrics.collisions import first_collisions
    from drope_traj.metrics.scene import build_scenes
    from drope_traj.model.baselines import constant_velocity
    from drope_traj.model.checkpoint_io import load_checkpoint
    from drope_traj.model.conversion import logged_scenarios, to_scenario_rollouts
    from drope_traj.womd.rollouts import logged_rollouts

    cfg = compose("eval", [*args.overrides, "data.num_workers=0"])
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup("validate" if args.split == "val" else "test")
    model = hydra.utils.instantiate(cfg.model)
    checkpoint = load_checkpoint(args.ckpt, "--ckpt")
    model.check_checkpoint_settings(checkpoint, f"--ckpt {args.ckpt}")  # radii, map anchor
    model.load_state_dict(checkpoint["state_dict"])
    model.eval()
    loader = datamodule.val_dataloader() if args.split == "val" else datamodule.test_dataloader()
    counts = {src: Counter() for src in SOURCES}
    r = args.rollouts
    batches = iter(loader)
    for i in tqdm(range(args.batches), desc="collisions", unit="batch"):
        batch = next(batches, None)
        if batch is None:
            break
        with torch.no_grad():
            result = model.simulate(batch, r, args.seed + i)
        cv = constant_velocity(batch, model.action_space)
        model_rollouts = to_scenario_rollouts(batch, result, model.action_space)
        cv_rollouts = to_scenario_rollouts(batch, cv, model.action_space)
        for b, scenario in enumerate(logged_scenarios(batch)):
            for src, rollouts in (
                ("model", model_rollouts[b]),
                ("cv", cv_rollouts[b].repeat(r)),
                ("log", logged_rollouts(scenario, 1)),
            ):
                scenes = build_scenes(scenario, rollouts, num_rollouts=None)
                count(first_collisions(scenes), counts[src])
    table = rows(counts)
    command = " ".join([args.program, *args.argv])
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / args.name
    report = {
        "command": command,
        "machine": machine_line(),
        "checkpoint": str(args.ckpt),
        "split": args.split,
        "rollouts": r,
        "rows": table,
        "counts": {src: dict(c) for src, c in counts.items()},
    }
    atomic_write_text(stem.with_suffix(".json"), json.dumps(report, indent=2) + "\n")
    plot(table, stem.with_suffix(".png"))
    text = markdown(table, counts, command, stem.with_suffix(".png").name)
    atomic_write_text(stem.with_suffix(".md"), text)
    print(text)
    return 0


if __name__ == "__main__":
    from drope_traj.bench.cli import standalone

    sys.exit(standalone(sys.modules[__name__]))
