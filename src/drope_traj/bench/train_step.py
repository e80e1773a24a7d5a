"""``drope-bench train-step``: wall time of one training step per attention variant, on real shards.

``drope-bench model`` counts bytes and FLOPs on synthetic scenes; this suite answers the
practical question behind them: how long does one optimiser step of the model the training app
builds take, per variant, on the batches the training app loads? The train config is composed
with ``--overrides`` (e.g. ``experiment=paper_ablation``) plus ``model/net/attention=<variant>``,
the data module and model are instantiated as ``drope-train`` does, and the forward + backward +
optimiser step on the first training batch is timed (median of ``--repeats`` after a warm-up).
Peak resident memory of the process is not reported: it only grows, so one process cannot tell
the variants apart; ``drope-bench model`` has the per-variant memory.

Writes ``<out>/train_step.json`` and ``<out>/train_step.md`` with the command and the machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from drope_traj.bench.common import machine_line
from drope_traj.bench.sweeps import VARIANT_ORDER
from drope_traj.fileio import atomic_write_text

DEFAULT_VARIANTS = list(VARIANT_ORDER)  # the paper's five


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--variants", nargs="+", default=DEFAULT_VARIANTS, help="model/net/attention choices"
    )
    parser.add_argument(
        "--overrides",
        nargs="*",
        default=["experiment=paper_ablation"],
        help="train-config overrides shared by every variant",
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="timed steps per variant (median reported)"
    )
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    parser.add_argument("--name", default="train_step", help="output file stem")


def compose_train(overrides: list[str], config_name: str = "train"):
    """The ``drope-train`` config (or ``conf/<config_name>.yaml``) for ``overrides`` (no run
    directory is made)."""
    from hydra import compose, initialize_config_dir

    from drope_traj import schema  # noqa: F401  (registers the schemas and resolvers)
    from drope_traj.paths import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name, overrides=overrides)


def time_variant(overrides: list[str], variant: str, repeats: int) -> dict:
    """Build data and model as the train app does and time ``repeats`` optimiser steps."""
    import hydra

    cfg = compose_train([*overrides, f"model/net/attention={variant}", "data.num_workers=0"])
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup("fit")
    model = hydra.utils.instantiate(cfg.model)
    model.train()
    optimizer = model.optimizer_factory(params=model.parameters())
    batch = next(iter(datamodule.train_dataloader()))

    def step() -> float:
        start = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss, _ = model.loss(batch)
        loss.backward()
        optimizer.step()
        return time.perf_counter() - start

    step()  # warm-up
    times = [step() for _ in range(repeats)]
    return {
        "variant": variant,
        "step_s": statistics.median(times),
        "times_s": times,
        "batch_scenes": int(batch.batch_size),
        "agents": int(batch.agent_mask.sum()),
        "agent_slots": int(batch.agent_mask.shape[1]),
        "map_tokens": int(batch.map_mask.sum()),
        "map_slots": int(batch.map_mask.shape[1]),
        "parameters": int(model.net.num_parameters),
    }


def run(args: argparse.Namespace) -> int:
    rows = []
    for variant in args.variants:
        row = time_variant(args.overrides, variant, args.repeats)
        rows.append(row)
        print(
            f"{variant}: {row['step_s']:.3f} s per step "
            f"({row['batch_scenes']} scenes, {row['agents']} agents, "
            f"{row['map_tokens']} map tokens)",
            flush=True,
        )
    fastest = min(r["step_s"] for r in rows)
    command = (
        "drope-bench " + " ".join(sys.argv[1:]) if len(sys.argv) > 1 else "drope-bench train-step"
    )
    report = {
        "command": command,
        "machine": machine_line(),
        "torch": torch.__version__,
        "overrides": args.overrides,
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / args.name
    atomic_write_text(stem.with_suffix(".json"), json.dumps(report, indent=2) + "\n")
    first = rows[0]
    lines = [
        "# Training step wall time per attention variant",
        "",
        f"Command: `{command}`  ",
        f"Machine: {report['machine']}  ",
        f"Batch: the first training batch of `{' '.join(args.overrides)}` — "
        f"{first['batch_scenes']} scenes, "
        f"{first['agents']} agents in {first['agent_slots']} slots, "
        f"{first['map_tokens']} map tokens in {first['map_slots']} slots; "
        f"forward + backward + optimiser step, median of {args.repeats} after a warm-up.",
        "",
        "| variant | parameters | step (s) | vs fastest |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| `{r['variant']}` | {r['parameters']:,} | {r['step_s']:.3f} "
        f"| {r['step_s'] / fastest:.1f}x |"
        for r in rows
    ]
    atomic_write_text(stem.with_suffix(".md"), "\n".join(lines) + "\n")
    return 0
