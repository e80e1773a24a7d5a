"""``drope-bench attention``: time, memory and FLOPs of every attention variant vs tokens and width.

Every YAML in ``conf/model/net/attention`` is composed through Hydra and built with
``dim = width`` and ``num_heads = --heads``, so a new variant gets its row for free. Each case is
one self-attention call on ``B = --batch`` scenes (default 1) of ``N`` tokens (poses spread at
constant density, about one token per 25 m^2, headings uniform), all keys valid, followed by
backward of ``out.sum()`` into the parameters and the input tokens.

Measured per case:

* **time**: forward + backward time, the best of many runs after one warm-up, as CPU time of the
  calling thread with ``--threads 1`` (the default: immune to other processes' load on a shared
  machine) or wall time otherwise; the variants of one shape are timed round-robin (the median,
  the best wall time and the run count are kept too);
* **peak memory**: the peak of live tensor bytes during forward + backward, tracked per op by
  ``torch.distributed._tools.mem_tracker.MemTracker`` (activations, temporaries and gradients;
  parameters and the input tensors, which exist before the step, are excluded). CPU has no
  allocator statistics, and the process RSS only ever grows, so this is the CPU analogue of
  ``torch.cuda.max_memory_allocated`` minus the pre-existing tensors;
* **saved bytes**: distinct storages that autograd saves for backward
  (``torch.autograd.graph.saved_tensors_hooks``), excluding parameters and inputs;
* **FLOPs**: ``FlopCounterMode`` with CPU SDPA formulas (``drope_traj.bench.flops``);
* every figure also as a ratio to ``plain`` at the same ``(N, width)``.

Variants whose memory is not O(N) are capped, because their pair tensors are huge: a case runs
only if ``pairs x width <= --pair-budget`` (pairs = N^2 for O(N^2), N * K for O(N.K)) and, for
O(N^2), ``N <= --full-max-tokens``. Skipped cases are listed in the outputs.

Outputs (``--out``, default ``results/``): ``attention.json`` (machine, method, every row),
``attention.csv``, ``attention.png`` and ``attention.md`` (command, machine, method, target check).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from hydra.utils import instantiate
from tqdm import tqdm

from drope_traj.apps.config import compose
from drope_traj.bench.common import run_meta, save_figure, saved_bytes, write_json_and_csv
from drope_traj.bench.flops import flop_counter
from drope_traj.core.fileio import atomic_write_text
from drope_traj.core.paths import CONF_DIR, PROJECT_ROOT
from drope_traj.nn.attention import PoseAttention

log = logging.getLogger(__name__)
#: Progress lines of this suite (set up by drope_traj.bench.cli).
LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"

ATTENTION_DIR = CONF_DIR / "model" / "net" / "attention"
BASELINE = "plain"
DEFAULT_TOKENS = (64, 256, 1024, 4096)
DEFAULT_WIDTHS = (32, 64, 128, 256)
QUICK_TOKENS = (64, 256, 1024)
QUICK_WIDTHS = (32, 128)
#: Target from the issue: rotary variants within these factors of plain SDPA.
TIME_TARGET, MEMORY_TARGET = 1.15, 1.05
TARGET_VARIANTS = ("head_by_head", "intra_head")


@dataclass
class Row:
    """One measured (or skipped) case."""

    variant: str
    memory_class: str
    tokens: int
    width: int
    heads: int
    time_ms: float | None = None
    time_median_ms: float | None = None
    wall_ms: float | None = None
    timed_runs: int = 0
    peak_bytes: int | None = None
    saved_bytes: int | None = None
    flops: int | None = None
    time_ratio: float | None = None
    peak_ratio: float | None = None
    saved_ratio: float | None = None
    flops_ratio: float | None = None
    skipped: str = ""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``drope-bench attention``."""
    parser.add_argument("--tokens", type=int, nargs="+", default=None, help="token counts N")
    parser.add_argument("--widths", type=int, nargs="+", default=None, help="QKV widths C")
    parser.add_argument("--heads", type=int, default=4, help="attention heads H")
    parser.add_argument("--variants", nargs="+", default=None, help="YAML names (default: all)")
    parser.add_argument("--quick", action="store_true", help="small grid: N 64..1024, C 32 and 128")
    parser.add_argument("--max-repeats", type=int, default=30, help="most timed runs per case")
    parser.add_argument(
        "--case-budget",
        type=float,
        default=3.0,
        help="seconds of timed runs after which a variant stops repeating",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (1 = steadiest on a shared machine)",
    )
    parser.add_argument(
        "--pair-budget", type=int, default=2**25, help="max pairs x width for non-O(N) variants"
    )
    parser.add_argument(
        "--full-max-tokens", type=int, default=512, help="largest N for O(N^2) variants"
    )
    parser.add_argument("--batch", type=int, default=1, help="scenes per call B")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "results", help="output folder")
    parser.add_argument("--name", default="attention", help="output file stem")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--from-json",
        type=Path,
        default=None,
        help="re-render PNG/MD/CSV from an earlier JSON instead of measuring",
    )


def load_variants(names: list[str] | None) -> dict[str, Callable[..., PoseAttention]]:
    """Compose each attention YAML (all of them by default) into its partial."""
    available = sorted(path.stem for path in ATTENTION_DIR.glob("*.yaml"))
    chosen = available if names is None else names
    unknown = sorted(set(chosen) - set(available))
    if unknown:
        raise ValueError(f"unknown attention variants {unknown}; {ATTENTION_DIR} has {available}")
    if BASELINE not in chosen:
        chosen = [BASELINE, *chosen]
    partials = {}
    for name in chosen:
        cfg = compose(None, [f"+model/net/attention={name}"])
        partials[name] = instantiate(cfg.model.net.attention)
    return partials


def scene(tokens: int, width: int, seed: int, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Tokens ``[B, N, C]`` and poses ``[B, N, 3]`` at ~25 m^2 per token."""
    g = torch.Generator().manual_seed(seed)
    side = math.sqrt(25.0 * tokens)
    xy = torch.rand(batch, tokens, 2, generator=g) * side  # [B, N, 2]
    heading = (torch.rand(batch, tokens, 1, generator=g) * 2 - 1) * math.pi  # [B, N, 1]
    x = torch.randn(batch, tokens, width, generator=g, requires_grad=True)  # [B, N, C]
    return x, torch.cat((xy, heading), dim=-1)


def skip_reason(module: PoseAttention, tokens: int, width: int, args: argparse.Namespace) -> str:
    """Why a case is too big to run, or "" (caps apply only to non-O(N) variants)."""
    if module.memory == "O(N)":
        return ""
    if module.memory == "O(N²)":
        if tokens > args.full_max_tokens:
            return f"N > --full-max-tokens={args.full_max_tokens}"
        pairs = tokens * tokens * args.batch
    else:
        pairs = tokens * min(module.k_neighbours, tokens) * args.batch
    if pairs * width > args.pair_budget:
        return f"pairs x width = {pairs * width} > --pair-budget={args.pair_budget}"
    return ""


def step(module: PoseAttention, x: torch.Tensor, pose: torch.Tensor) -> None:
    """One forward + backward of self-attention."""
    module.zero_grad(set_to_none=True)
    x.grad = None
    module(x, x, pose, pose).sum().backward()


def measure_once(
    module: PoseAttention, x: torch.Tensor, pose: torch.Tensor
) -> tuple[int, int, int, float]:
    """One instrumented step: (peak live bytes, bytes saved for backward, FLOPs, seconds).

    Parameters and the inputs exist before the step and are excluded from both byte counts.
    """
    from torch.distributed._tools.mem_tracker import MemTracker

    tracker, counter = MemTracker(), flop_counter()
    start = time.perf_counter()
    with tracker, counter, saved_bytes(*module.parameters(), x, pose, keep=False) as saved:
        step(module, x, pose)
    seconds = time.perf_counter() - start
    peak = tracker.get_tracker_snapshot("peak")
    flops = int(counter.get_total_flops())
    return int(peak[x.device]["Total"]), sum(saved.values()), flops, seconds


def time_interleaved(
    modules: dict[str, PoseAttention],
    x: torch.Tensor,
    pose: torch.Tensor,
    args: argparse.Namespace,
    warm_seconds: dict[str, float],
) -> dict[str, list[tuple[float, float]]]:
    """Forward + backward (cpu, wall) seconds per variant, timed round-robin.

    ``cpu`` is the calling thread's CPU time (``time.thread_time``): with one intra-op thread all
    kernels run on it, so time spent descheduled by other processes does not count.

    Each module gets a warm-up step (unless its instrumented step already took over a second).
    Rounds then continue up to ``--max-repeats``; a module leaves once its runs add up to
    ``--case-budget`` seconds (a slow RPE case stops after one run), so fast cases get many runs
    and their best time is a steady estimate.
    """
    for name, module in modules.items():
        if warm_seconds[name] < 1.0:
            step(module, x, pose)
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in modules}

    def done(name: str) -> bool:
        spent = sum(wall for _, wall in times[name])
        return len(times[name]) >= args.max_repeats or spent >= args.case_budget

    for _ in range(args.max_repeats):
        for name, module in modules.items():
            if done(name):
                continue
            cpu, wall = time.thread_time(), time.perf_counter()
            step(module, x, pose)
            times[name].append((time.thread_time() - cpu, time.perf_counter() - wall))
    return times


def measure_shape(
    variants: dict[str, Callable[..., PoseAttention]],
    tokens: int,
    width: int,
    args: argparse.Namespace,
) -> list[Row]:
    """Every variant at one ``(N, C)``: memory and FLOPs one by one, then interleaved timing."""
    x, pose = scene(tokens, width, args.seed, args.batch)
    rows, modules, warm_seconds = {}, {}, {}
    for name, build in variants.items():
        torch.manual_seed(args.seed)
        module = build(dim=width, num_heads=args.heads).train()
        row = Row(name, module.memory, tokens=tokens, width=width, heads=args.heads)
        row.skipped = skip_reason(module, tokens, width, args)
        rows[name] = row
        if row.skipped:
            continue
        peak, saved, flops, warm_seconds[name] = measure_once(module, x, pose)
        row.peak_bytes, row.saved_bytes, row.flops = peak, saved, flops
        modules[name] = module
    timings = time_interleaved(modules, x, pose, args, warm_seconds)
    use_cpu = args.threads == 1  # thread CPU time covers all the work only with one thread
    for name, runs in timings.items():
        cpu, wall = zip(*runs, strict=True)
        chosen = cpu if use_cpu else wall
        rows[name].time_ms = 1e3 * min(chosen)
        rows[name].time_median_ms = 1e3 * statistics.median(chosen)
        rows[name].wall_ms = 1e3 * min(wall)
        rows[name].timed_runs = len(runs)
    return list(rows.values())


def add_ratios(rows: list[Row]) -> None:
    """Fill the ``*_ratio`` fields against ``plain`` at the same (tokens, width)."""
    base = {(r.tokens, r.width): r for r in rows if r.variant == BASELINE}
    for r in rows:
        b = base.get((r.tokens, r.width))
        if r.skipped or b is None or b.skipped:
            continue
        r.time_ratio = r.time_ms / b.time_ms
        r.peak_ratio = r.peak_bytes / b.peak_bytes
        r.saved_ratio = r.saved_bytes / b.saved_bytes
        r.flops_ratio = r.flops / b.flops if b.flops else None


def plot(
    path: Path, rows: list[Row], tokens_axis_width: int, width_axis_tokens: int, batch: int
) -> None:
    """Two rows of log-log panels (vs N at one width, vs width at one N): time, time ratio to
    plain, peak memory, FLOPs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = sorted({r.variant for r in rows}, key=lambda v: (v != BASELINE, v))
    metrics = (
        ("time_ms", "fwd+bwd time [ms]", 1.0),
        ("time_ratio", "time / plain SDPA, O(N) variants", 1.0),
        ("peak_bytes", "peak memory [MiB]", 2.0**-20),
        ("flops", "FLOPs fwd+bwd [GFLOP]", 1e-9),
    )
    markers = "osD^v<>ph*"
    fig, axes = plt.subplots(2, 4, figsize=(19, 9), constrained_layout=True)
    cmap = plt.get_cmap("tab10")
    for col, (key, label, scale) in enumerate(metrics):
        for row_idx, (axis_key, fixed_key, fixed) in enumerate(
            (("tokens", "width", tokens_axis_width), ("width", "tokens", width_axis_tokens))
        ):
            ax = axes[row_idx, col]
            for i, v in enumerate(variants):
                pts = sorted(
                    (getattr(r, axis_key), getattr(r, key) * scale)
                    for r in rows
                    if r.variant == v
                    and getattr(r, fixed_key) == fixed
                    and not r.skipped
                    and (key != "time_ratio" or r.memory_class == "O(N)")
                )
                if not pts:
                    continue
                if v == BASELINE:
                    style = dict(color="black", linestyle="--", linewidth=2.2, marker="o")
                else:
                    marker = markers[i % len(markers)]
                    style = dict(color=cmap(i % 10), linewidth=1.4, marker=marker)
                ax.plot(*zip(*pts, strict=True), markersize=4.5, label=v, **style)
            ax.set_xscale("log", base=2)
            if key == "time_ratio":  # linear: the interesting range is 1 .. 2
                ax.axhline(
                    TIME_TARGET,
                    color="grey",
                    linewidth=1.2,
                    linestyle=":",
                    label=f"{TIME_TARGET}x target",
                )
                ax.text(
                    0.98,
                    TIME_TARGET,
                    f"{TIME_TARGET}x target",
                    ha="right",
                    va="bottom",
                    transform=ax.get_yaxis_transform(),
                    fontsize=8,
                    color="grey",
                )
            else:
                ax.set_yscale("log")
            ax.set_xlabel("tokens N" if axis_key == "tokens" else "QKV width C")
            ax.set_ylabel(label)
            ax.set_title(f"{label.split(' [')[0]}  ({fixed_key} = {fixed})", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 10), fontsize=10)
    fig.suptitle(
        f"Attention variants: one self-attention layer, forward + backward, B = {batch}, "
        f"{rows[0].heads} heads (CPU)",
        fontsize=12,
    )
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def growth_exponent(rows: list[Row], variant: str, key: str, width: int) -> float | None:
    """Slope of log(metric) vs log(N) between the two largest measured N at ``width``."""
    pts = sorted(
        (r.tokens, getattr(r, key))
        for r in rows
        if r.variant == variant and r.width == width and not r.skipped
    )
    if len(pts) < 2:
        return None
    (n1, m1), (n2, m2) = pts[-2], pts[-1]
    return math.log(m2 / m1) / math.log(n2 / n1)


def summary_markdown(rows: list[Row], meta: dict) -> str:
    """Command, machine, method, per-variant ratios and the target check."""
    ok = [r for r in rows if not r.skipped]
    lines = [
        "# Attention variants: time, memory, FLOPs",
        "",
        f"Command: `{meta['command']}`  ",
        f"Date: {meta['date']}  ",
        f"Sweep wall time: {meta['wall_seconds']} s  ",
        "Machine: " + ", ".join(f"{k} {v}" for k, v in meta["machine"].items()),
        "",
        "## Method",
        "",
        meta["method"],
        "",
        "## Ratios to plain SDPA (same N and width)",
        "",
        "median [min, max] over all measured shapes; `N>=1024` = shapes with N >= 1024 only.",
        "",
        "| variant | memory class | time | time N>=1024 | peak memory | saved for bwd | FLOPs |",
        "|---|---|---|---|---|---|---|",
    ]

    def span(values: list[float]) -> str:
        if not values:
            return "-"
        return f"{statistics.median(values):.2f} [{min(values):.2f}, {max(values):.2f}]"

    for v in sorted({r.variant for r in ok}, key=lambda v: (v != BASELINE, v)):
        mine = [r for r in ok if r.variant == v]
        lines.append(
            "| "
            + " | ".join(
                [
                    v,
                    mine[0].memory_class,
                    span([r.time_ratio for r in mine if r.time_ratio]),
                    span([r.time_ratio for r in mine if r.time_ratio and r.tokens >= 1024]),
                    span([r.peak_ratio for r in mine if r.peak_ratio]),
                    span([r.saved_ratio for r in mine if r.saved_ratio]),
                    span([r.flops_ratio for r in mine if r.flops_ratio]),
                ]
            )
            + " |"
        )
    lines += ["", "## Targets", ""]
    for v in TARGET_VARIANTS:
        mine = [r for r in ok if r.variant == v]
        if not mine:
            continue
        t_ok = sum(r.time_ratio <= TIME_TARGET for r in mine)
        m_ok = sum(r.peak_ratio <= MEMORY_TARGET for r in mine)
        worst_t = max(mine, key=lambda r: r.time_ratio)
        worst_m = max(mine, key=lambda r: r.peak_ratio)
        lines.append(
            f"- `{v}`: time <= {TIME_TARGET}x plain at {t_ok}/{len(mine)} shapes (worst "
            f"{worst_t.time_ratio:.2f}x at N={worst_t.tokens}, C={worst_t.width}); peak memory <= "
            f"{MEMORY_TARGET}x at {m_ok}/{len(mine)} (worst {worst_m.peak_ratio:.3f}x at "
            f"N={worst_m.tokens}, C={worst_m.width})."
        )
    for v in TARGET_VARIANTS:
        mine = [r for r in ok if r.variant == v]
        passing = [
            n
            for n in sorted({r.tokens for r in mine})
            if all(r.time_ratio <= TIME_TARGET for r in mine if r.tokens >= n)
        ]
        if mine:
            lines.append(
                f"- `{v}` meets the time target at every measured shape with N >= "
                f"{passing[0] if passing else '(none)'}. Below that, its extra work (building the "
                "rotation tables and rotating q and k, forward and again in backward) is "
                "elementwise and O(N.D), memory-bound on CPU, against SDPA's O(N^2.D), so the "
                "ratio falls roughly as 1/N; memory stays at the target everywhere because the "
                "tables are recomputed in backward instead of saved."
            )
    for v in sorted({r.variant for r in ok if r.memory_class != "O(N)"}):
        widths = sorted({r.width for r in ok if r.variant == v})
        slopes = [(w, growth_exponent(rows, v, "peak_bytes", w)) for w in widths]
        text = ", ".join(f"C={w}: {s:.2f}" for w, s in slopes if s is not None)
        lines.append(
            f"- `{v}` ({ok[[r.variant for r in ok].index(v)].memory_class}): peak-memory "
            f"growth exponent d log M / d log N between its two largest N: {text or '-'}."
        )
    skipped = [r for r in rows if r.skipped]
    if skipped:
        lines += ["", "## Skipped cases", ""]
        lines += [f"- `{r.variant}` N={r.tokens} C={r.width}: {r.skipped}" for r in skipped]
    stem = meta["name"]
    lines += ["", f"Full rows: `{stem}.csv` / `{stem}.json`; figure: `{stem}.png`.", ""]
    return "\n".join(lines)


METHOD = (
    "One self-attention call per case (B = `--batch` scenes, all keys valid, poses at ~25 m^2 per "
    "token), then "
    "backward of `out.sum()` into parameters and input tokens; torch intra-op threads fixed by "
    "`--threads`. *Time*: best forward+backward run after a warm-up, measured as CPU time of the "
    "calling thread (`time.thread_time`) when `--threads 1` (all kernels then run on that thread, "
    "and time lost to other processes on a shared machine is not counted), else wall time; the "
    "variants of a shape are timed round-robin, each until its runs add up to `--case-budget` "
    "seconds or `--max-repeats` runs; ratios use the best, the CSV also has the median, the best "
    "wall time (`wall_ms`) and the run count. *Peak "
    "memory*: peak of live tensor bytes over forward+backward as tracked per op by "
    "`torch.distributed._tools.mem_tracker.MemTracker` (activations, temporaries, gradients; "
    "parameters and inputs, which exist before the step, excluded). *Saved for bwd*: distinct "
    "storages packed by `torch.autograd.graph.saved_tensors_hooks`, parameters and inputs "
    "excluded. *FLOPs*: `torch.utils.flop_counter.FlopCounterMode` plus formulas for CPU SDPA "
    "(`drope_traj.bench.flops`); elementwise ops (rotations, softmax) count 0, as in torch. "
    "Non-O(N) variants run only where pairs x width <= `--pair-budget` (pairs = N^2 full, N*K "
    "kNN) and O(N^2) ones only for N <= `--full-max-tokens`."
)


def run(args: argparse.Namespace) -> int:
    """Measure every case (or reload them), then write JSON, CSV, PNG and Markdown."""
    if args.from_json is not None:
        saved = json.loads(args.from_json.read_text())
        meta, rows = saved["meta"], [Row(**r) for r in saved["rows"]]
    else:
        meta, rows = sweep(args)
    stem = args.out / meta["name"]
    write_json_and_csv(stem, {"meta": meta, "rows": [asdict(r) for r in rows]}, rows, Row)
    tokens = sorted({r.tokens for r in rows})
    widths = sorted({r.width for r in rows})
    plot(
        stem.with_suffix(".png"),
        rows,
        tokens_axis_width=max(w for w in widths if w <= 128 or w == widths[0]),
        width_axis_tokens=max(n for n in tokens if n <= 1024 or n == tokens[0]),
        batch=meta["batch"],
    )
    atomic_write_text(stem.with_suffix(".md"), summary_markdown(rows, meta))
    for r in rows:
        if not r.skipped:
            print(
                f"{r.variant:16s} N={r.tokens:5d} C={r.width:4d}  {r.time_ms:9.2f} ms "
                f"({r.time_ratio:6.2f}x)  peak {r.peak_bytes / 2**20:9.2f} MiB "
                f"({r.peak_ratio:7.2f}x)  "
                f"{r.flops / 1e9:8.3f} GFLOP ({r.flops_ratio:6.2f}x)"
            )
    print(f"wrote {stem}.{{json,csv,png,md}}")
    return 0


def sweep(args: argparse.Namespace) -> tuple[dict, list[Row]]:
    """Run every (N, C) shape for every variant; returns (meta, rows with ratios)."""
    torch.set_num_threads(args.threads)
    tokens = args.tokens or (QUICK_TOKENS if args.quick else DEFAULT_TOKENS)
    widths = args.widths or (QUICK_WIDTHS if args.quick else DEFAULT_WIDTHS)
    variants = load_variants(args.variants)
    rows: list[Row] = []
    started = time.perf_counter()
    shapes = [(n, c) for n in tokens for c in widths]
    for n, c in tqdm(shapes, desc="attention shapes", unit="shape"):
        rows.extend(measure_shape(variants, n, c, args))
    add_ratios(rows)
    meta = {
        **run_meta("attention", started, METHOD),
        "heads": args.heads,
        "batch": args.batch,
        "name": args.name,
        "max_repeats": args.max_repeats,
        "case_budget_s": args.case_budget,
        "pair_budget": args.pair_budget,
        "full_max_tokens": args.full_max_tokens,
    }
    return meta, rows
