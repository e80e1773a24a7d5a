"""``drope-bench train-step``: wall time of one training step per attention variant, on real shards.

``drope-bench model`` counts bytes and FLOPs on synthetic scenes; this suite answers the
practical question behind them: how long does one optimiser step of the model the training app
builds take, per variant, on the batches the training app loads? The train config is composed
with ``--overrides`` (e.g. ``experiment=paper_ablation``) plus ``model/net/attention=<variant>``,
the data module and model are instantiated as ``drope-train`` does, and the forward + backward +
optimiser step on the first training batch is timed (median of ``--repeats`` after a warm-up).
With ``--batches N`` the step is timed once on each of the first ``N`` training batches instead
(after a warm-up on the first), so what the loader's batching does to padding shows in the mean
(e.g. ``--overrides ... data.size_batches=true``); the report then also gives the time per scene
and the share of agent slots that hold an agent.
Peak resident memory of the process only grows, so one process cannot tell the variants apart by
it; ``--memory`` instead runs one more step under :class:`~drope_traj.bench.common.LiveBytes`
and reports the peak of live tensor bytes that step creates (activations, saved tensors,
gradients; parameters and optimiser state existed before it), on real tensors, beside the step's
process CPU time (with one torch thread: the work done, which other processes' load on a shared
machine stretches less than the wall time; the JSON always has it).

A variant is a ``model/net/attention`` choice, or ``LABEL=CHOICE;OVERRIDE;...`` for a labelled
row with extra train-config overrides of its own, e.g. a reference implementation beside the
production one: ``rpe_padded=rpe;model.net.attention._target_=test_rpe.PaddedRPEAttention``
(with ``tests/nn`` on ``PYTHONPATH``).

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

from drope_traj.bench.common import VARIANT_ORDER, machine_line
from drope_traj.core.fileio import atomic_write_text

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
    parser.add_argument(
        "--batches",
        type=int,
        default=1,
        help="time one step on each of the first N training batches (mean reported)",
    )
    parser.add_argument(
        "--memory",
        action="store_true",
        help="also report the peak live tensor bytes of one more step (LiveBytes)",
    )
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    parser.add_argument("--name", default="train_step", help="output file stem")


def compose_train(overrides: list[str], config_name: str = "train"):
    """The ``drope-train`` config (or ``conf/<config_name>.yaml``) for ``overrides`` (no run
    directory is made)."""
    from drope_traj.apps.config import compose

    return compose(config_name, overrides)


def parse_variant(variant: str) -> tuple[str, list[str]]:
    """``rpe`` -> ``("rpe", ["model/net/attention=rpe"])``; ``LABEL=CHOICE;OVERRIDE;...`` ->
    ``(LABEL, ["model/net/attention=CHOICE", OVERRIDE, ...])``."""
    if "=" not in variant:
        return variant, [f"model/net/attention={variant}"]
    label, spec = variant.split("=", 1)
    choice, *extra = spec.split(";")
    return label, [f"model/net/attention={choice}", *extra]


def time_variant(
    overrides: list[str], variant: str, repeats: int, batches: int = 1, memory: bool = False
) -> dict:
    """Build data and model as the train app does and time optimiser steps: ``repeats`` on the
    first batch, or (``batches > 1``) one on each of the first ``batches`` batches; with
    ``memory``, the peak live tensor bytes of one more step on the first batch."""
    import hydra

    label, choice = parse_variant(variant)
    cfg = compose_train([*overrides, *choice, "data.num_workers=0"])
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup("fit")
    model = hydra.utils.instantiate(cfg.model)
    model.train()
    optimizer = model.optimizer_factory(params=model.parameters())
    loader = iter(datamodule.train_dataloader())
    batch = next(loader)

    cpu_times: list[float] = []

    def step(b) -> float:
        start, cpu_start = time.perf_counter(), time.process_time()
        optimizer.zero_grad(set_to_none=True)
        loss, _ = model.loss(b)
        loss.backward()
        optimizer.step()
        cpu_times.append(time.process_time() - cpu_start)
        return time.perf_counter() - start

    step(batch)  # warm-up
    if batches > 1:
        timed = [batch, *(next(loader) for _ in range(batches - 1))]
        times = [step(b) for b in timed]
    else:
        timed, times = [batch], [step(batch) for _ in range(repeats)]
    cpu_times = cpu_times[1:]  # not the warm-up
    peak = None
    if memory:
        from drope_traj.bench.common import LiveBytes

        live = LiveBytes()
        with live:
            step(batch)
        peak = live.peak
    scenes = sum(int(b.batch_size) for b in timed)
    agents = sum(int(b.agent_mask.sum()) for b in timed)
    slots = sum(b.agent_mask.numel() for b in timed)
    return {
        "variant": label,
        "peak_bytes": peak,
        "step_s": statistics.median(times) if batches == 1 else statistics.fmean(times),
        "times_s": times,
        "cpu_s": statistics.median(cpu_times) if batches == 1 else statistics.fmean(cpu_times),
        "cpu_times_s": cpu_times,
        "batches": len(timed),
        "scene_s": sum(times) / scenes,
        "agent_fill": agents / slots,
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
        row = time_variant(args.overrides, variant, args.repeats, args.batches, args.memory)
        rows.append(row)
        print(
            f"{row['variant']}: {row['step_s']:.3f} s per step "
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
    if args.batches > 1:
        timing = (
            f"forward + backward + optimiser step once on each of the first {args.batches} "
            f"training batches after a warm-up, mean; the first batch: "
        )
        header = [
            "| variant | parameters | step (s) | per scene (s) | agent slots filled | vs fastest |"
        ]
        header.append("|---|---|---|---|---|---|")
        body = [
            f"| `{r['variant']}` | {r['parameters']:,} | {r['step_s']:.3f} | {r['scene_s']:.3f} "
            f"| {r['agent_fill']:.0%} | {r['step_s'] / fastest:.1f}x |"
            for r in rows
        ]
    elif args.memory:
        timing = "the first training batch of "
        least_cpu = min(r["cpu_s"] for r in rows)
        header = [
            "| variant | parameters | step (s) | vs fastest | step CPU (s) | vs least CPU "
            "| peak step memory (MiB) |",
            "|---|---|---|---|---|---|---|",
        ]
        body = [
            f"| `{r['variant']}` | {r['parameters']:,} | {r['step_s']:.3f} "
            f"| {r['step_s'] / fastest:.1f}x | {r['cpu_s']:.3f} | {r['cpu_s'] / least_cpu:.1f}x "
            f"| {r['peak_bytes'] / 2**20:,.0f} |"
            for r in rows
        ]
    else:
        timing = "the first training batch of "
        header = ["| variant | parameters | step (s) | vs fastest |", "|---|---|---|---|"]
        body = [
            f"| `{r['variant']}` | {r['parameters']:,} | {r['step_s']:.3f} "
            f"| {r['step_s'] / fastest:.1f}x |"
            for r in rows
        ]
    lines = [
        "# Training step wall time per attention variant",
        "",
        f"Command: `{command}`  ",
        f"Machine: {report['machine']}  ",
        f"Batch: {timing}`{' '.join(args.overrides)}` — "
        f"{first['batch_scenes']} scenes, "
        f"{first['agents']} agents in {first['agent_slots']} slots, "
        f"{first['map_tokens']} map tokens in {first['map_slots']} slots"
        + (
            ""
            if args.batches > 1
            else f"; forward + backward + optimiser step, median of {args.repeats} after a warm-up"
        )
        + ".",
        "",
        *header,
        *body,
    ]
    atomic_write_text(stem.with_suffix(".md"), "\n".join(lines) + "\n")
    return 0
