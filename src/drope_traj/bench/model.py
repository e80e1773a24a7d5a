"""``drope-bench model``: the paper's efficiency figure for the whole DRoPE-Traj network.

The paper compares attention variants inside the full model: training memory, evaluation memory
and evaluation FLOPs against the QKV width (32..256) at batch size one scene, and shows that
DRoPE-RoPE costs about what scene-centric attention costs while RPE's memory surges with the
width and its FLOPs are several times larger. This suite rebuilds that comparison from the
project's own network (``conf/model/default.yaml`` with each ``model/net/attention`` variant) and
adds the same figures against the number of agents and of map tokens at a fixed width.

One *case* is a variant at one scene shape ``(width C, agents A, map tokens M)`` with T = 18 agent
tokens per agent (the 19 states at 2 Hz give 18 teacher-forced tokens; the last state needs no
action), all agents and map tokens valid. Two passes are measured per case:

* **eval**: ``net(agents, map)`` under ``torch.no_grad()`` -- peak of live tensor bytes, FLOPs;
* **train**: forward, then backward of ``logits.sum()`` into the parameters -- peak of live tensor
  bytes over forward + backward, bytes of the tensors autograd saves for backward, FLOPs.

Method (CPU, no allocator statistics):

* Everything runs under ``torch._subclasses.fake_tensor.FakeTensorMode``: every op runs its real
  shape logic and yields tensors of the true size and dtype, but no data is allocated or
  computed. Byte counts are therefore exact for the op sequence the model runs, and cases that
  would not fit in this machine's RAM (full RPE at large width needs hundreds of GB) are
  measured too. ``--real`` runs the same passes on real tensors; ``tests/bench`` checks that both
  give identical numbers. RPE only computes its real edges, a data-dependent count that fake
  tensors cannot know, so its cases always run on real tensors (``fake`` False in the rows).
* *Peak live bytes*: :class:`~drope_traj.bench.common.LiveBytes`, a ``TorchDispatchMode`` that
  adds the storage bytes of every tensor an op creates, subtracts them when the storage is freed
  (weakref finaliser) and keeps the maximum -- the CPU analogue of
  ``torch.cuda.max_memory_allocated`` minus what existed before the pass (parameters and inputs).
  It counts what ``torch.distributed._tools.mem_tracker``
  counts (``tests/bench`` compares them) at a cost linear in the number of ops; MemTracker rescans
  every live storage on each op, 70 s per large case here.
* *Saved for backward*: distinct storages packed by ``torch.autograd.graph.saved_tensors_hooks``,
  parameters and inputs excluded.
* *FLOPs*: ``torch.utils.flop_counter.FlopCounterMode`` with the CPU SDPA formulas of
  :mod:`drope_traj.bench.flops`; matmul-like ops only (elementwise ops, rotations and softmax
  count 0, as in torch's counter).

Outputs (``--out``, default ``results/``): ``efficiency.csv``, ``efficiency.json`` (machine, method,
rows) and ``efficiency.png``. The reading of the numbers lives in ``results/efficiency.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from torch._subclasses.fake_tensor import DynamicOutputShapeException, FakeTensorMode
from tqdm import tqdm

from drope_traj.apps.config import compose
from drope_traj.bench.common import (
    LiveBytes,
    run_meta,
    save_figure,
    saved_bytes,
    write_json_and_csv,
)
from drope_traj.bench.flops import flop_counter
from drope_traj.core.paths import PROJECT_ROOT
from drope_traj.nn.encoders import AgentInputs, MapInputs
from drope_traj.nn.network import DRoPETraj
from drope_traj.womd.arrays import MapKind

log = logging.getLogger(__name__)
#: Progress lines of this suite (set up by drope_traj.bench.cli).
LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"

DEFAULT_VARIANTS = ("scene_centric", "head_by_head", "intra_head", "rpe", "rpe_full")
DEFAULT_WIDTHS = (32, 64, 128, 192, 256)
DEFAULT_AGENTS = (32, 64, 128, 256)
DEFAULT_MAP_TOKENS = (256, 512, 1024, 2048)
QUICK_WIDTHS = (32, 64)
QUICK_AGENTS = (8, 16)
QUICK_MAP_TOKENS = (32, 64)
#: Agent tokens per agent in the teacher-forced forward (19 states -> 18 actions).
TOKENS_PER_AGENT = 18
POINTS_PER_TOKEN = 11


@dataclass
class Row:
    """One measured case: a variant at one scene shape, both passes."""

    sweep: str  # width | agents | map_tokens: which axis this row belongs to
    variant: str
    width: int
    agents: int
    map_tokens: int
    steps: int
    parameters: int
    eval_peak_bytes: int
    eval_flops: int
    train_peak_bytes: int
    train_saved_bytes: int
    train_flops: int
    train_forward_flops: int
    fake: bool


def network_config(variant: str, width: int) -> dict:
    """The network node of ``conf/model/default.yaml``, resolved, with one attention variant, width.

    Resolving builds the action space (for ``num_actions``), which reads tensor values, so it runs
    outside ``FakeTensorMode``; :func:`build_network` instantiates the result inside it.
    """
    cfg = compose("train", [f"model/net/attention={variant}", f"model.net.dim={width}"])
    return OmegaConf.to_container(cfg.model.net, resolve=True)


def build_network(net_cfg: dict) -> DRoPETraj:
    """Instantiate a resolved network node (seeded, so parameters are reproducible)."""
    torch.manual_seed(0)
    return instantiate(net_cfg)


def scene_inputs(
    agents: int, map_tokens: int, num_actions: int, steps: int = TOKENS_PER_AGENT, seed: int = 0
) -> tuple[AgentInputs, MapInputs]:
    """One scene of ``agents`` agents over ``steps`` tokens and ``map_tokens`` map segments.

    Agents and map segments are spread uniformly over a square whose side grows with the count
    (about 150 m^2 per agent, as in a busy WOMD scene), so kNN RPE sees realistic neighbourhoods.
    Values do not change any byte count or FLOP; only the shapes do.
    """
    g = torch.Generator().manual_seed(seed)
    side = math.sqrt(150.0 * agents)
    a, t, m = agents, steps, map_tokens
    agent_inputs = AgentInputs(
        agent_type=torch.randint(1, 4, (1, a), generator=g),
        size=torch.rand(1, a, 3, generator=g) * 4,
        speed=torch.rand(1, a, t, generator=g) * 15,
        vel_local=torch.rand(1, a, t, 2, generator=g) * 15,
        prev_action=torch.randint(0, num_actions, (1, a, t), generator=g),
        pos=torch.rand(1, a, t, 2, generator=g) * side,
        heading=(torch.rand(1, a, t, generator=g) * 2 - 1) * math.pi,
        valid=torch.ones(1, a, t, dtype=torch.bool),
    )
    kind = torch.randint(1, 4, (1, m), generator=g)
    map_inputs = MapInputs(
        points=torch.rand(1, m, POINTS_PER_TOKEN, 2, generator=g) * 25,
        kind=kind,
        is_lane=kind == MapKind.LANE,
        is_edge=kind == MapKind.ROAD_EDGE,
        subtype=torch.randint(0, 3, (1, m), generator=g),
        light=torch.randint(0, 9, (1, m), generator=g),
        pos=torch.rand(1, m, 2, generator=g) * side * 1.5,
        heading=(torch.rand(1, m, generator=g) * 2 - 1) * math.pi,
        mask=torch.ones(1, m, dtype=torch.bool),
    )
    return agent_inputs, map_inputs


def eval_pass(net: DRoPETraj, agent_inputs: AgentInputs, map_inputs: MapInputs) -> dict[str, int]:
    """``net(agents, map)`` under ``no_grad``: peak live bytes and FLOPs (``Row``'s ``eval_*``)."""
    net.eval()
    live, counter = LiveBytes(), flop_counter()
    with torch.no_grad(), live, counter:
        net(agent_inputs, map_inputs)
    return {"eval_peak_bytes": live.peak, "eval_flops": int(counter.get_total_flops())}


def train_pass(
    net: DRoPETraj,
    agent_inputs: AgentInputs,
    map_inputs: MapInputs,
    existing: tuple[torch.Tensor, ...],
) -> dict[str, int]:
    """Forward, then backward of ``logits.sum()``: peak live bytes, bytes saved for backward
    (``existing`` tensors left out), FLOPs of both and of the forward alone (``Row``'s ``train_*``).
    """
    net.train()
    live, counter = LiveBytes(), flop_counter()
    with live, counter, saved_bytes(*existing) as saved:
        logits = net(agent_inputs, map_inputs)  # [1, A, T, V]
        forward_flops = int(counter.get_total_flops())
        logits.sum().backward()
    return {
        "train_peak_bytes": live.peak,
        "train_saved_bytes": sum(saved.values()),
        "train_flops": int(counter.get_total_flops()),
        "train_forward_flops": forward_flops,
    }


def measure_case(
    variant: str,
    width: int,
    agents: int,
    map_tokens: int,
    sweep: str,
    fake: bool,
    steps: int = TOKENS_PER_AGENT,
) -> Row:
    """Eval and train passes of one variant at one shape (method: see the module docstring).

    A variant whose tensor sizes depend on the data (RPE's edge list holds as many rows as there
    are real edges) cannot run on fake tensors; its case runs on real ones (``Row.fake`` False).
    """
    net_cfg = network_config(variant, width)
    for on_fake in (True, False) if fake else (False,):
        try:
            with FakeTensorMode() if on_fake else contextlib.nullcontext():
                net = build_network(net_cfg)
                agent_inputs, map_inputs = scene_inputs(agents, map_tokens, net.num_actions, steps)
                existing = (  # parameters and inputs: not memory of the passes
                    *net.parameters(),
                    *net.buffers(),
                    *(getattr(agent_inputs, f.name) for f in fields(agent_inputs)),
                    *(getattr(map_inputs, f.name) for f in fields(map_inputs)),
                )
                measured = eval_pass(net, agent_inputs, map_inputs)
                measured |= train_pass(net, agent_inputs, map_inputs, existing)
        except DynamicOutputShapeException:
            if not on_fake:
                raise
            log.info("%s: data-dependent shapes, measured on real tensors", variant)
            continue
        # The case in Row's field order, then what the passes measured.
        case = (sweep, variant, width, agents, map_tokens, steps)
        return Row(*case, net.num_parameters, **measured, fake=on_fake)
    raise AssertionError("unreachable: the pass on real tensors returns or raises")


def cases(args: argparse.Namespace) -> list[tuple[str, int, int, int]]:
    """``(sweep, width, agents, map_tokens)`` of every shape (the width sweep at the base scene)."""
    widths = args.widths or (QUICK_WIDTHS if args.quick else DEFAULT_WIDTHS)
    agents = args.agents or (QUICK_AGENTS if args.quick else DEFAULT_AGENTS)
    map_tokens = args.map_tokens or (QUICK_MAP_TOKENS if args.quick else DEFAULT_MAP_TOKENS)
    base_agents = args.base_agents or (agents[-1] if args.quick else 128)
    base_map = args.base_map_tokens or (map_tokens[-1] if args.quick else 1024)
    out = [("width", w, base_agents, base_map) for w in widths]
    out += [("agents", args.fixed_width, a, base_map) for a in agents]
    out += [("map_tokens", args.fixed_width, base_agents, m) for m in map_tokens]
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``drope-bench model``."""
    parser.add_argument(
        "--variants",
        nargs="+",
        default=list(DEFAULT_VARIANTS),
        help="attention YAML names under conf/model/net/attention",
    )
    parser.add_argument(
        "--widths", type=int, nargs="+", default=None, help="QKV widths C (width sweep)"
    )
    parser.add_argument(
        "--agents", type=int, nargs="+", default=None, help="agent counts (agents sweep)"
    )
    parser.add_argument(
        "--map-tokens", type=int, nargs="+", default=None, help="map tokens (map sweep)"
    )
    parser.add_argument(
        "--fixed-width", type=int, default=64, help="width of the agents and map sweeps"
    )
    parser.add_argument(
        "--base-agents", type=int, default=None, help="agents of the width/map sweeps (128)"
    )
    parser.add_argument(
        "--base-map-tokens",
        type=int,
        default=None,
        help="map tokens of the width/agents sweeps (1024)",
    )
    parser.add_argument("--quick", action="store_true", help="tiny shapes (tests)")
    parser.add_argument(
        "--real", action="store_true", help="real tensors instead of FakeTensorMode (small shapes!)"
    )
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG")
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "results", help="output folder")
    parser.add_argument("--name", default="efficiency", help="output file stem")


PANELS = (
    ("train_peak_bytes", "training memory (peak live) [MiB]", 2.0**-20),
    ("eval_peak_bytes", "evaluation memory (peak live) [MiB]", 2.0**-20),
    ("eval_flops", "evaluation FLOPs [GFLOP]", 1e-9),
)
SWEEPS = (("width", "QKV width C"), ("agents", "agents A"), ("map_tokens", "map tokens M"))


def plot(path: Path, rows: list[Row]) -> None:
    """3 x 3 log-log panels: (train memory, eval memory, eval FLOPs) x (width, agents, map)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(dict.fromkeys(r.variant for r in rows))
    cmap = plt.get_cmap("tab10")
    fig, axes = plt.subplots(3, 3, figsize=(15, 12), constrained_layout=True)
    for col, (sweep, xlabel) in enumerate(SWEEPS):
        mine = [r for r in rows if r.sweep == sweep]
        if not mine:
            continue
        fixed = {k: getattr(mine[0], k) for k in ("width", "agents", "map_tokens") if k != sweep}
        for row_idx, (key, label, scale) in enumerate(PANELS):
            ax = axes[row_idx, col]
            for i, v in enumerate(variants):
                pts = sorted(
                    (getattr(r, sweep), getattr(r, key) * scale) for r in mine if r.variant == v
                )
                style = {"linestyle": "--"} if v.startswith("rpe") else {}
                ax.plot(
                    *zip(*pts, strict=True),
                    marker="o",
                    markersize=4,
                    color=cmap(i % 10),
                    label=v,
                    **style,
                )
            ax.set_xscale("log", base=2)
            ax.set_yscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label)
            ax.set_title(
                f"{label.split(' [')[0]} vs {xlabel.split()[-1]} ("
                + ", ".join(f"{k}={v}" for k, v in fixed.items())
                + ")",
                fontsize=9,
            )
            ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=11)
    fig.suptitle("DRoPE-Traj whole model, batch = 1 scene, T = 18 tokens per agent", fontsize=12)
    save_figure(fig, path, dpi=100)
    plt.close(fig)


METHOD = (
    "Whole DRoPE-Traj network from conf/model/default.yaml (4 layers, 4 heads, ff x4) with one "
    "attention variant; batch 1 scene, T = 18 agent tokens per agent, every agent and map token "
    "valid. Eval = forward under no_grad; train = forward + backward of logits.sum(). Passes run "
    "under FakeTensorMode (true shapes and dtypes, no data; --real runs real tensors, and the "
    "tests check both agree). Peak memory = peak of live tensor-storage bytes created during the "
    "pass (LiveBytes dispatch mode; parameters and inputs excluded). Saved = distinct storages "
    "packed by saved_tensors_hooks. FLOPs = FlopCounterMode + CPU SDPA formulas (matmul-like ops "
    "only)."
)


def run(args: argparse.Namespace) -> int:
    """Measure every case and write CSV, JSON and PNG into ``args.out``."""
    logging.getLogger("drope_traj.nn.network").setLevel(logging.WARNING)
    started = time.perf_counter()
    rows = []
    todo = [(c, v) for c in cases(args) for v in args.variants]
    for (sweep, width, agents, map_tokens), variant in tqdm(todo, desc="model cases", unit="case"):
        rows.append(measure_case(variant, width, agents, map_tokens, sweep, fake=not args.real))
    stem = args.out / args.name
    meta = {**run_meta("model", started, METHOD), "rows": [asdict(r) for r in rows]}
    write_json_and_csv(stem, meta, rows, Row, end="\n")
    if not args.no_plot:
        plot(stem.with_suffix(".png"), rows)
    log.info(
        "wrote %s.{csv,json%s} in %.0f s",
        stem,
        "" if args.no_plot else ",png",
        meta["wall_seconds"],
    )
    for r in rows:
        print(
            f"{r.sweep:10s} {r.variant:14s} C={r.width:4d} A={r.agents:4d} M={r.map_tokens:5d} "
            f"train {r.train_peak_bytes / 2**20:10.1f} MiB  "
            f"eval {r.eval_peak_bytes / 2**20:9.1f} MiB  "
            f"eval {r.eval_flops / 1e9:9.2f} GFLOP"
        )
    return 0
