"""``drope-bench rollout``: closed-loop rollout time and the temporal KV cache's speed-up.

Two measurements on the paper-sized network (64-dim, head-by-head, the default 33 x 33 action
vocabulary) and a synthetic scene of ``--agents`` agents and ``--map-tokens`` map tokens:

* **KV-cache speed-up**: 16 rollout steps with the cache (one new token per agent per step) vs
  without it (the whole history re-run every step), one rollout, same seed, same actions;
* **time per scene for 32 rollouts** (WOSAC's count), with the cache, batched on the batch axis.

Each timing is the median of ``--repeats`` runs after one warm-up. Results go to
``<out>/rollout.json`` and ``<out>/rollout.md`` with the command and the machine.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import sys
import time
from pathlib import Path

import torch

from drope_traj.bench.common import machine_line
from drope_traj.core.layout import TOKEN_NUM_STEPS
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.rollout import rollout
from drope_traj.model.sampling import Sampler
from drope_traj.nn.attention.head_by_head import HeadByHeadAttention
from drope_traj.nn.network import DRoPETraj


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=int, nargs="+", default=[32, 128], help="agents per scene")
    parser.add_argument(
        "--map-tokens", type=int, default=1024, help="map tokens per scene (paper: 1024)"
    )
    parser.add_argument(
        "--rollouts", type=int, default=32, help="rollouts per scene for the per-scene time"
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="timed runs per case (median reported)"
    )
    parser.add_argument(
        "--top-p",
        type=float,
        default=None,
        help="nucleus sampling (its sort costs the same with or without the cache)",
    )
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder")


def synthetic_scene(space: ActionSpace, num_agents: int, num_map: int, seed: int = 0) -> SceneBatch:
    """One scene of vehicles on random kinematic paths and random straight map segments."""
    g = torch.Generator().manual_seed(seed)
    a, t, m, p = num_agents, TOKEN_NUM_STEPS, num_map, 11
    types = torch.ones(1, a, dtype=torch.long)
    state0 = torch.cat(
        (
            torch.rand(1, a, 2, generator=g) * 200 - 100,
            torch.rand(1, a, 1, generator=g) * 6.28 - 3.14,
            torch.rand(1, a, 1, generator=g) * 12,
        ),
        -1,
    )
    action = torch.randint(0, space.num_actions, (1, a, t - 1), generator=g)
    states = torch.cat((state0[:, :, None], space.replay(state0, action, types)), 2)  # [1, A, T, 4]
    ones = torch.ones(1, a, t, dtype=torch.bool)
    speed = states[..., 3]
    line = torch.stack((torch.linspace(-12.5, 12.5, p), torch.zeros(p)), -1)  # [P, 2]
    return SceneBatch(
        agent_mask=torch.ones(1, a, dtype=torch.bool),
        agent_id=torch.arange(a)[None],
        agent_type=types,
        agent_size=torch.tensor([4.5, 2.0, 1.6]).expand(1, a, 3),
        agent_pos=states[..., :2],
        agent_heading=states[..., 2],
        agent_speed=speed,
        agent_vel_local=torch.stack((speed, 0 * speed), -1),
        agent_log_pos=states[..., :2],
        agent_log_heading=states[..., 2],
        agent_log_speed=speed,
        agent_valid=ones,
        action=torch.cat((action, torch.full((1, a, 1), -1)), 2),
        prev_action=torch.cat((torch.full((1, a, 1), -1), action), 2),
        agent_sim_mask=ones[:, :, 0],
        agent_eval_mask=ones[:, :, 0],
        agent_z=torch.zeros(1, a),
        sdc_index=torch.zeros(1, dtype=torch.long),
        map_mask=torch.ones(1, m, dtype=torch.bool),
        map_points=line.expand(1, m, p, 2),
        map_pos=torch.rand(1, m, 2, generator=g) * 300 - 150,
        map_heading=torch.rand(1, m, generator=g) * 6.28 - 3.14,
        map_kind=torch.ones(1, m, dtype=torch.long),
        map_subtype=torch.full((1, m), 2),
        map_light=torch.zeros(1, m, t, dtype=torch.long),
        map_feature=torch.arange(m)[None],
        origin=torch.zeros(1, 2, dtype=torch.float64),
        scenario_id=["bench"],
        source=[""],
        record_index=torch.zeros(1, dtype=torch.long),
    )


def _time(fn, repeats: int, device: str) -> float:
    def once() -> float:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - start

    once()
    return statistics.median(once() for _ in range(repeats))


def run(args: argparse.Namespace) -> int:
    space = ActionSpace.from_grid()
    torch.manual_seed(0)
    net = DRoPETraj(  # the paper's network: no radii, no map anchor
        attention=functools.partial(HeadByHeadAttention),
        num_actions=space.num_actions,
        a2a_radius=None,
        a2m_radius=None,
        m2m_radius=None,
        map_anchor=False,
    ).to(args.device)
    net.eval()
    sampler = Sampler(top_p=args.top_p)
    rows = []
    for agents in args.agents:
        batch = synthetic_scene(space, agents, args.map_tokens).to(args.device)

        def go(cache: bool, r: int, batch: SceneBatch = batch) -> None:
            g = torch.Generator(device=args.device).manual_seed(0)
            rollout(net, batch, space, sampler, r, g, use_cache=cache)

        cached, uncached = (
            _time(lambda: go(True, 1), args.repeats, args.device),
            _time(lambda: go(False, 1), args.repeats, args.device),
        )
        per_scene = _time(lambda: go(True, args.rollouts), args.repeats, args.device)
        rows.append(
            {
                "agents": agents,
                "map_tokens": args.map_tokens,
                "steps": 16,
                "cached_s": cached,
                "uncached_s": uncached,
                "speedup": uncached / cached,
                "rollouts": args.rollouts,
                "scene_s": per_scene,
            }
        )
        print(
            f"agents={agents}: cached {cached:.3f}s, uncached {uncached:.3f}s, "
            f"speed-up {uncached / cached:.1f}x; "
            f"{args.rollouts} rollouts per scene {per_scene:.3f}s"
        )
    report = {
        "command": "drope-bench " + " ".join(sys.argv[2:])
        if len(sys.argv) > 1
        else "drope-bench rollout",
        "machine": machine_line(args.device),
        "device": args.device,
        "params": net.num_parameters,
        "torch": torch.__version__,
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    suffix = "" if args.device == "cpu" else f"_{args.device.split(':')[0]}"
    (args.out / f"rollout{suffix}.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [
        f"# Closed-loop rollout speed ({args.device})",
        "",
        f"Command: `drope-bench rollout {' '.join(sys.argv[2:])}`  ",
        f"Machine: {report['machine']}  ",
        "Network: default DRoPE-Traj, head-by-head, 64-dim, 4 layers, "
        f"{net.num_parameters:,} parameters, "
        f"{space.num_actions} actions; {args.map_tokens} map tokens; sampler top_p={args.top_p}; "
        f"median of {args.repeats} runs.",
        "",
        "| agents | 16 steps, KV cache (s) | 16 steps, no cache (s) | speed-up | "
        f"{args.rollouts} rollouts / scene, cached (s) |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['agents']} | {r['cached_s']:.3f} | {r['uncached_s']:.3f} | {r['speedup']:.1f}x "
        f"| {r['scene_s']:.3f} |"
        for r in rows
    ]
    (args.out / f"rollout{suffix}.md").write_text("\n".join(lines) + "\n")
    return 0 if all(math.isfinite(r["speedup"]) for r in rows) else 1
