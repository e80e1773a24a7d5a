"""``drope-bench kinematics``: how well quantised action labels reproduce logged futures.

For every object valid at the current step and at all 16 future 2 Hz steps, the closed-loop
labels (``infer_actions`` with a reset at the current step, exactly as preprocessing computes
them) are replayed from the logged current state, and the result is compared with the log:

* 2 Hz: ADE over the 16 future steps and FDE at 8 s;
* 10 Hz: ADE over WOSAC's 80 future steps after ``ActionSpace.integrate`` (constant action per
  0.5 s), against the logged 10 Hz positions that are valid;
* the label noise: the RMS over the 16 steps of each label's yaw rate minus the logged one
  (heading change over the step / 0.5 s), and of its acceleration minus the logged one (speed
  change / 0.5 s). A policy reads logged states, not the labeller's reconstruction, so it cannot
  see why a label turns or brakes to mend the reconstruction's centimetres
  (``results/kinematics.md``).

"Moving" means the object travels at least ``--moving-min-distance`` metres over the 8 s future.
The table is written as CSV plus a Markdown summary; ``--grid`` also sweeps bin layouts, which is
how the default bins were chosen.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import platform
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch

from drope_traj.core.fileio import atomic_write_text
from drope_traj.core.geometry import wrap_angle
from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_STRIDE, WOMD_CURRENT_INDEX
from drope_traj.core.progress import Progress
from drope_traj.data.scene import SceneConfig, build_scene
from drope_traj.kinematics import (
    ActionSpace,
    TypeDynamics,
    action_costs,
    infer_actions,
    speed_along_heading,
)
from drope_traj.womd import load_scenarios
from drope_traj.womd.arrays import ObjectType, ScenarioArrays

log = logging.getLogger(__name__)
#: Progress lines of this suite (set up by drope_traj.bench.cli).
LOG_FORMAT = "%(message)s"

_T = TypeVar("_T")


def _each(items: Sequence[_T], desc: str) -> Iterator[_T]:
    """``items`` with a progress line (done / total, rate, ETA) at the start, every 30 s and at
    the end: a pass over a few hundred scenes takes a minute or more."""
    with Progress(len(items), desc, "scene", log=log) as bar:
        for item in items:
            yield item
            bar.update()


#: Per-object figures of :func:`scenario_errors`, each summarised as a mean and a p95.
ERROR_KEYS = ("ade2", "fde2", "ade10", "yaw_noise", "accel_noise")

#: The object types with a kinematic model of their own, in table order.
MODELLED_TYPES = (ObjectType.VEHICLE, ObjectType.PEDESTRIAN, ObjectType.CYCLIST)


def scenario_errors(
    sc: ScenarioArrays, space: ActionSpace, heading_weight: float, speed_weight: float
) -> dict[str, np.ndarray]:
    """Per-object reconstruction errors of one scenario (objects with a fully valid future).

    Returns:
        dict of ``[N]`` arrays: ``type``, ``moved`` (m), ``ade2``, ``fde2``, ``ade10``,
        ``yaw_noise`` (rad/s), ``accel_noise`` (m/s^2).
    """
    cur = WOMD_CURRENT_INDEX
    idx = np.arange(cur % TOKEN_STRIDE, sc.num_steps, TOKEN_STRIDE)  # 2 Hz indices 0, 5, ..., 90
    c2 = int(np.searchsorted(idx, cur))
    x = torch.from_numpy(sc.x - sc.x[sc.sdc_index, cur])  # [A, 91] float64
    y = torch.from_numpy(sc.y - sc.y[sc.sdc_index, cur])
    heading = torch.from_numpy(sc.heading.astype(np.float64))
    speed = speed_along_heading(
        torch.from_numpy(sc.vx.astype(np.float64)),
        torch.from_numpy(sc.vy.astype(np.float64)),
        heading,
    )
    valid = torch.from_numpy(sc.valid)
    types = torch.from_numpy(sc.object_type.astype(np.int64))
    pos = torch.stack((x, y), dim=-1)  # [A, 91, 2]
    keep = valid[:, idx[c2:]].all(-1)  # current + all 16 future 2 Hz steps
    if not keep.any():
        return {k: np.zeros(0) for k in ("type", "moved", *ERROR_KEYS)}
    pos, heading, speed, valid, types = (
        pos[keep],
        heading[keep],
        speed[keep],
        valid[keep],
        types[keep],
    )
    reset = torch.zeros(len(idx), dtype=torch.bool)
    reset[c2] = True
    res = infer_actions(
        pos[:, idx],
        heading[:, idx],
        speed[:, idx],
        valid[:, idx],
        types,
        space,
        reset=reset,
        heading_weight=heading_weight,
        speed_weight=speed_weight,
    )
    state0 = torch.cat((pos[:, cur], heading[:, cur, None], speed[:, cur, None]), dim=-1)  # [N, 4]
    labels = res.action[:, c2:-1]  # [N, 16]
    coarse = space.replay(state0, labels, types)  # [N, 16, 4]
    err2 = (coarse[..., :2] - pos[:, idx[c2 + 1 :]]).norm(dim=-1)  # [N, 16]
    accel, yaw_rate = space.decode(labels, types[:, None], dtype=torch.float64)
    fine = space.integrate(state0, accel, yaw_rate, types)  # [N, 80, 4]
    future = slice(cur + 1, cur + 1 + fine.shape[1])
    err10 = (fine[..., :2] - pos[:, future]).norm(dim=-1)  # [N, 80]
    v10 = valid[:, future].double()
    moved = (pos[:, idx[-1]] - pos[:, cur]).norm(dim=-1)
    logged_yaw_rate = wrap_angle(torch.diff(heading[:, idx[c2:]], dim=-1)) / space.dt  # [N, 16]
    yaw_noise = (yaw_rate - logged_yaw_rate).square().mean(-1).sqrt()  # [N]
    logged_accel = torch.diff(speed[:, idx[c2:]], dim=-1) / space.dt  # [N, 16]
    accel_noise = (accel - logged_accel).square().mean(-1).sqrt()  # [N]
    return {
        "type": types.numpy(),
        "moved": moved.numpy(),
        "ade2": err2.mean(-1).numpy(),
        "fde2": err2[:, -1].numpy(),
        "ade10": ((err10 * v10).sum(-1) / v10.sum(-1).clamp(min=1)).numpy(),
        "yaw_noise": yaw_noise.numpy(),
        "accel_noise": accel_noise.numpy(),
    }


def control_quantiles(scenarios: list[ScenarioArrays], space: ActionSpace) -> list[dict]:
    """Quantiles of the logged 2 Hz controls (finite differences of speed and heading), and the
    share inside the type's bin range."""
    qs = (0.005, 0.025, 0.5, 0.975, 0.995)
    acc: dict[int, list] = {k: [] for k in MODELLED_TYPES}
    yaw: dict[int, list] = {k: [] for k in MODELLED_TYPES}
    for sc in scenarios:
        idx = np.arange(0, sc.num_steps, TOKEN_STRIDE)
        h = sc.heading[:, idx].astype(np.float64)
        v = (sc.vx[:, idx] * np.cos(h) + sc.vy[:, idx] * np.sin(h)).astype(np.float64)
        ok = sc.valid[:, idx][:, 1:] & sc.valid[:, idx][:, :-1]
        dh = (np.diff(h, axis=1) + np.pi) % (2 * np.pi) - np.pi
        for k in MODELLED_TYPES:
            sel = ok & (sc.object_type[:, None] == k)
            acc[k].append(np.diff(v, axis=1)[sel] / 0.5)
            yaw[k].append(dh[sel] / 0.5)
    rows = []
    dynamics = space.type_dynamics()
    for k in MODELLED_TYPES:
        limits = {
            "accel": space.accel_bins[-1] * dynamics[k].accel_scale,
            "yaw_rate": space.yaw_rate_bins[-1] * dynamics[k].yaw_rate_scale,
        }
        for label, values in (("accel", acc[k]), ("yaw_rate", yaw[k])):
            data = np.concatenate(values) if values else np.zeros(0)
            if len(data):
                rows.append(
                    {
                        "type": k.label,
                        "control": label,
                        "n": int(len(data)),
                        **{f"q{q}": float(np.quantile(data, q)) for q in qs},
                        "range": limits[label],
                        "frac_within_range": float(np.mean(np.abs(data) <= limits[label])),
                    }
                )
    return rows


def collect(
    scenarios: list[ScenarioArrays], space: ActionSpace, heading_weight: float, speed_weight: float
) -> dict[str, np.ndarray]:
    parts = [
        scenario_errors(sc, space, heading_weight, speed_weight)
        for sc in _each(scenarios, f"kinematics: label errors, heading weight {heading_weight:g}")
    ]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def summarise(errors: dict[str, np.ndarray], moving_min_distance: float) -> list[dict]:
    """Rows of the table: per type, all objects and the moving ones."""
    rows = []
    for code in MODELLED_TYPES:
        name = code.label
        for subset in ("all", "moving"):
            sel = errors["type"] == code
            if subset == "moving":
                sel &= errors["moved"] >= moving_min_distance
            n = int(sel.sum())
            row = {"type": name, "subset": subset, "objects": n}
            for key in ERROR_KEYS:
                row[f"{key}_mean"] = float(errors[key][sel].mean()) if n else float("nan")
                row[f"{key}_p95"] = (
                    float(np.quantile(errors[key][sel], 0.95)) if n else float("nan")
                )
            rows.append(row)
    return rows


def _grid_spaces(
    base: ActionSpace, sizes: list[int], powers: list[float], max_yaws: list[float]
) -> list[tuple[str, ActionSpace]]:
    """Bin layouts compared by ``--grid``: sizes x spacing x yaw range, same per-type settings."""
    out = []
    for n in sizes:
        for power in powers:
            for max_yaw in max_yaws:
                name = f"{n}x{n} power={power} accel=+-6 yaw=+-{max_yaw}"
                out.append(
                    (
                        name,
                        ActionSpace.from_grid(
                            num_accel=n,
                            max_accel=6.0,
                            accel_power=power,
                            num_yaw_rate=n,
                            max_yaw_rate=max_yaw,
                            yaw_rate_power=power,
                            vehicle=base.vehicle,
                            pedestrian=base.pedestrian,
                            cyclist=base.cyclist,
                        ),
                    )
                )
    return out


def _pedestrian_spaces(base: ActionSpace) -> list[tuple[str, ActionSpace]]:
    """Pedestrian scalings compared by ``--pedestrian-grid`` (vehicle bins unchanged)."""
    out = []
    for accel_scale, yaw_scale, min_speed in (
        (1.0, 1.0, -math.inf),
        (0.5, 1.0, 0.0),
        (0.5, 3.0, 0.0),
        (1.0, 3.0, 0.0),
        (0.5, 3.0, -math.inf),
    ):
        ped = TypeDynamics(accel_scale=accel_scale, yaw_rate_scale=yaw_scale, min_speed=min_speed)
        out.append(
            (
                f"ped accel x{accel_scale} yaw x{yaw_scale} vmin={min_speed}",
                dataclasses.replace(base, pedestrian=ped),
            )
        )
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--input",
        nargs="+",
        default=["../shared/womd/motion_data_one_scenario.tfrecord"],
        help="TFRecord files or globs (real WOMD and/or generated)",
    )
    parser.add_argument("--label", default="womd", help="name of this data in the output files")
    parser.add_argument("--max-scenarios", type=int, default=200)
    labeller = SceneConfig()  # preprocessing's defaults
    parser.add_argument("--heading-weight", type=float, default=labeller.heading_weight)
    parser.add_argument("--speed-weight", type=float, default=labeller.speed_weight)
    parser.add_argument(
        "--moving-min-distance",
        type=float,
        default=2.0,
        help="metres travelled over the 8 s future to count as moving",
    )
    parser.add_argument("--grid", action="store_true", help="also sweep bin layouts (vehicles)")
    parser.add_argument("--grid-sizes", type=int, nargs="+", default=[13, 21, 33])
    parser.add_argument("--grid-powers", type=float, nargs="+", default=[1.0, 1.5, 2.0, 3.0])
    parser.add_argument("--grid-max-yaw", type=float, nargs="+", default=[1.0, 1.5])
    parser.add_argument(
        "--pedestrian-grid", action="store_true", help="also sweep pedestrian scalings"
    )
    parser.add_argument(
        "--tokens",
        action="store_true",
        help="instead: labels against the network's tokens (log vs reconstruction), per weight",
    )
    parser.add_argument(
        "--heading-weights", type=float, nargs="+", default=[1.0, 10.0], help="with --tokens"
    )
    parser.add_argument("--out", default="results/kinematics", help="output path stem")


def run(args: argparse.Namespace) -> int:
    space = ActionSpace.from_grid()
    scenarios = []
    with Progress(None, "kinematics: read", "scenario", log=log) as bar:
        for sc in load_scenarios(args.input):
            scenarios.append(sc)
            bar.update()
            if len(scenarios) >= args.max_scenarios:
                break
    if args.tokens:
        return run_tokens(args, scenarios)
    t0 = time.perf_counter()
    rows = summarise(
        collect(scenarios, space, args.heading_weight, args.speed_weight), args.moving_min_distance
    )
    elapsed = time.perf_counter() - t0
    for row in rows:
        row["data"] = args.label
        row["scenarios"] = len(scenarios)
        row["space"] = "default"
    if args.grid:
        for name, cand in _grid_spaces(space, args.grid_sizes, args.grid_powers, args.grid_max_yaw):
            errs = collect(scenarios, cand, args.heading_weight, args.speed_weight)
            for row in summarise(errs, args.moving_min_distance):
                if row["type"] == "vehicle" and row["subset"] == "moving":
                    row.update(data=args.label, scenarios=len(scenarios), space=name)
                    rows.append(row)
    if args.pedestrian_grid:
        for name, cand in _pedestrian_spaces(space):
            errs = collect(scenarios, cand, args.heading_weight, args.speed_weight)
            for row in summarise(errs, args.moving_min_distance):
                if row["type"] == "pedestrian":
                    row.update(data=args.label, scenarios=len(scenarios), space=name)
                    rows.append(row)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    suffix = "_pedestrians" if args.pedestrian_grid and not args.grid else ""
    csv_path = out.with_name(f"{out.name}_{args.label}{suffix}.csv")
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    meta = {
        "control_quantiles": control_quantiles(scenarios, space),
        "action_space": asdict(space),
        "num_actions": space.num_actions,
        "input": args.input,
        "scenarios": len(scenarios),
        "heading_weight": args.heading_weight,
        "speed_weight": args.speed_weight,
        "seconds_default_space": elapsed,
        "machine": platform.platform(),
        "torch": torch.__version__,
    }
    with open(out.with_name(f"{out.name}_{args.label}{suffix}.json"), "w") as fh:
        json.dump(meta, fh, indent=1, default=str)
    header = (
        f"{'space':<40} {'type':<11} {'subset':<7} {'n':>5} {'ADE2':>7} {'FDE2':>7} {'ADE10':>7} "
        f"{'yaw noise':>9} {'acc noise':>9}"
    )
    print(header)
    for row in rows:
        print(
            f"{row['space']:<40} {row['type']:<11} {row['subset']:<7} {row['objects']:>5} "
            f"{row['ade2_mean']:7.4f} {row['fde2_mean']:7.4f} {row['ade10_mean']:7.4f} "
            f"{row['yaw_noise_mean']:9.4f} {row['accel_noise_mean']:9.4f}"
        )
    print(f"wrote {csv_path}")
    return 0


# --- tokens against labels (issue: train on the states the policy will drive) ------------------

#: Logged yaw rates (rad/s) below this are "straight", above ``_TURN`` a turn.
_STRAIGHT, _TURN = 0.02, 0.1


def _lag1(x: np.ndarray, pair: np.ndarray) -> float:
    """Correlation of ``x[:, t]`` with ``x[:, t + 1]`` over the pairs where ``pair [N, T-1]``."""
    a, b = x[:, :-1][pair], x[:, 1:][pair]
    if len(a) < 3 or a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def labelled_scenes(
    scenarios: list[ScenarioArrays], space: ActionSpace, heading_weight: float, speed_weight: float
) -> list[dict[str, np.ndarray]]:
    """``scenarios`` as preprocessing makes them (``build_scene``) with these label weights."""
    config = SceneConfig(heading_weight=heading_weight, speed_weight=speed_weight)
    desc = f"kinematics: label scenes, heading weight {heading_weight:g}"
    return [build_scene(sc, space, config, "", 0) for sc in _each(scenarios, desc)]


def token_diagnostics(
    scenes: list[dict[str, np.ndarray]],
    space: ActionSpace,
    heading_weight: float,
    speed_weight: float,
    seed: int = 0,
) -> dict[str, float]:
    """What the network's tokens say about its labels, on moving vehicles, for both contracts.

    ``scenes`` are preprocessing's own (:func:`labelled_scenes`). For the tokens of shard format 2
    (the logged states) and of format 3 (the labels' reconstruction, ``agent_pos`` & co):

    * ``best_<tokens>_{straight,turn}``: share of labels that are the best action (the labeller's
      cost) from the token's own state towards the next logged state;
    * ``chained_<tokens>``: share of chained transitions where stepping the token with its label
      lands within 1 cm and 1 mrad of the next token.

    Of the labels themselves (the same under both contracts): the lag-1 autocorrelation of the
    yaw-rate label minus the logged yaw rate, and the drift of replaying a moving vehicle's future
    labels from the current step at 4 / 8 s, as labelled (the feedback visible: what a policy that
    reads the reconstruction can reproduce) and with each agent's yaw residuals in a random order
    (the feedback hidden: what a policy that cannot see why a label turns samples).
    """
    rng = np.random.default_rng(seed)
    counts: dict[str, list[float]] = {}

    def add(key: str, values: np.ndarray) -> None:
        counts.setdefault(key, []).extend(np.asarray(values, dtype=np.float64).ravel().tolist())

    residuals, pairs, visible, hidden = [], [], [], []
    c = TOKEN_CURRENT_STEP
    for s in _each(scenes, f"kinematics: token diagnostics, heading weight {heading_weight:g}"):
        valid, label = s["agent_valid"], s["action"].astype(np.int64)  # [A, T]
        log_pos = s["agent_log_pos"].astype(np.float64)
        log_heading = s["agent_log_heading"].astype(np.float64)
        first = valid.argmax(-1)
        last = valid.shape[1] - 1 - valid[:, ::-1].argmax(-1)
        rows = np.arange(len(valid))
        moved = np.linalg.norm(log_pos[rows, last] - log_pos[rows, first], axis=-1)
        moving = (s["agent_type"] == ObjectType.VEHICLE) & (moved >= 2.0) & valid.any(-1)
        types = torch.from_numpy(
            np.broadcast_to(s["agent_type"][:, None], label.shape).astype(np.int64)
        )
        log_yaw = np.angle(np.exp(1j * np.diff(log_heading, axis=1))) / space.dt  # [A, T - 1]
        labelled = (label[:, :-1] >= 0) & moving[:, None]  # [A, T - 1]
        accel, yaw = space.decode(torch.from_numpy(label[:, :-1]), types[:, :-1], torch.float64)
        log_state = np.concatenate(
            (log_pos, log_heading[..., None], s["agent_log_speed"][..., None]), axis=-1
        ).astype(np.float64)
        token_state = np.concatenate(
            (s["agent_pos"], s["agent_heading"][..., None], s["agent_speed"][..., None]), axis=-1
        ).astype(np.float64)
        a_idx, t_idx = np.nonzero(labelled)
        if len(a_idx) == 0:
            continue
        straight = np.abs(log_yaw[a_idx, t_idx]) < _STRAIGHT
        turn = np.abs(log_yaw[a_idx, t_idx]) > _TURN
        chained = t_idx + 1 != c
        target = torch.from_numpy(log_state[a_idx, t_idx + 1])
        kinds = types[a_idx, t_idx]
        for name, states in (("log", log_state), ("reconstruction", token_state)):
            here = torch.from_numpy(states[a_idx, t_idx])
            cost = action_costs(here, target, kinds, space, heading_weight, speed_weight)
            best = cost.argmin(-1).numpy() == label[a_idx, t_idx]
            add(f"best_{name}_straight", best[straight])
            add(f"best_{name}_turn", best[turn])
            stepped = space.step(here, torch.from_numpy(label[a_idx, t_idx]), kinds).numpy()
            nxt = states[a_idx, t_idx + 1]
            close = (np.linalg.norm(stepped[:, :2] - nxt[:, :2], axis=-1) < 0.01) & (
                np.abs(np.angle(np.exp(1j * (stepped[:, 2] - nxt[:, 2])))) < 1e-3
            )
            add(f"chained_{name}", close[chained])
        residual = np.where(labelled, yaw.numpy() - log_yaw, 0.0)  # [A, T - 1]
        residuals.append(residual)
        pairs.append(labelled[:, :-1] & labelled[:, 1:])
        # replay of the future labels from the current step
        full = moving & valid[:, c:].all(-1)
        for a in np.nonzero(full)[0]:
            state0 = torch.from_numpy(log_state[a, c])
            future = torch.from_numpy(label[a, c:-1])
            kind = types[a, 0]
            acc_f, yaw_f = space.decode(future, kind, torch.float64)
            truth = log_pos[a, c + 1 :]
            path = space.integrate(state0, acc_f[None], yaw_f[None], kind[None])[0]
            path = path[space.substeps - 1 :: space.substeps, :2].numpy()
            visible.append(np.linalg.norm(path - truth, axis=-1))
            shuffled = torch.from_numpy(
                log_yaw[a, c:] + rng.permutation(residual[a, c:])
            )  # hidden feedback
            path = space.integrate(state0, acc_f[None], shuffled[None], kind[None])[0]
            path = path[space.substeps - 1 :: space.substeps, :2].numpy()
            hidden.append(np.linalg.norm(path - truth, axis=-1))
    out = {key: float(np.mean(v)) if v else float("nan") for key, v in counts.items()}
    out.update({f"n_{key}": len(v) for key, v in counts.items()})
    if residuals:
        res = np.concatenate(residuals)
        out["yaw_residual_lag1"] = _lag1(res, np.concatenate(pairs))
    for name, drift in (("visible", visible), ("hidden", hidden)):
        d = np.stack(drift) if drift else np.full((1, 16), np.nan)  # [N, 16]
        out[f"drift_{name}_4s"] = float(d[:, 7].mean())
        out[f"drift_{name}_8s"] = float(d[:, 15].mean())
    out["n_replayed"] = len(visible)
    return out


def run_tokens(args: argparse.Namespace, scenarios: list[ScenarioArrays]) -> int:
    """``--tokens``: :func:`token_diagnostics` per heading weight, as JSON and a Markdown table."""
    space = ActionSpace.from_grid()
    started = time.perf_counter()
    rows = {}
    for weight in args.heading_weights:
        scenes = labelled_scenes(scenarios, space, weight, args.speed_weight)
        rows[f"{weight:g}"] = token_diagnostics(scenes, space, weight, args.speed_weight)
        rows[f"{weight:g}"].update(
            {f"anchor_{k}": v for k, v in anchor_diagnostics(scenes).items()}
        )
    out = Path(args.out)
    stem = out.with_name(f"{out.name}_tokens_{args.label}")
    stem.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "command": "drope-bench kinematics " + " ".join(sys.argv[2:]),
        "scenarios": len(scenarios),
        "speed_weight": args.speed_weight,
        "seconds": round(time.perf_counter() - started, 1),
        "machine": platform.platform(),
        "by_heading_weight": rows,
    }
    atomic_write_text(stem.with_suffix(".json"), json.dumps(payload, indent=1) + "\n")
    lines = [
        f"Command: `{payload['command']}` ({len(scenarios)} scenarios, moving vehicles).",
        "",
        "| heading weight | label = best from the token, straight / turn: log tokens (format 2) "
        "| reconstruction tokens (format 3) | token + label = next token within 1 cm / 1 mrad: "
        "log | reconstruction | yaw-residual lag-1 autocorrelation | replay drift 4 / 8 s, "
        "feedback visible (m) | hidden (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for weight, r in rows.items():
        lines.append(
            f"| {weight} | {r['best_log_straight']:.1%} / {r['best_log_turn']:.1%} "
            f"| {r['best_reconstruction_straight']:.1%} / {r['best_reconstruction_turn']:.1%} "
            f"| {r['chained_log']:.1%} | {r['chained_reconstruction']:.1%} "
            f"| {r['yaw_residual_lag1']:+.2f} "
            f"| {r['drift_visible_4s']:.3f} / {r['drift_visible_8s']:.3f} "
            f"| {r['drift_hidden_4s']:.3f} / {r['drift_hidden_8s']:.3f} |"
        )
    lines += [
        "",
        "The map anchor's lane for the valid tokens of moving vehicles (reconstruction / log):",
        "",
        "| heading weight | tokens | bike lane | other direction | mean abs lateral offset (m) "
        "| mean abs heading error (rad) |",
        "|---|---|---|---|---|---|",
    ]
    for weight, r in rows.items():
        cells = [
            f"{r[f'anchor_{k}_reconstruction']:.{d}} / {r[f'anchor_{k}_log']:.{d}}"
            for k, d in (
                ("bike_lane", "2%"),
                ("other_direction", "2%"),
                ("abs_lateral_m", "3f"),
                ("abs_heading_error_rad", "4f"),
            )
        ]
        lines.append(f"| {weight} | {r['anchor_n_tokens']} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    atomic_write_text(stem.with_suffix(".md"), text)
    print(text)
    return 0


#: WOMD ``LaneCenter.LaneType`` of bike lanes.
_BIKE_LANE = 3


def anchor_diagnostics(scenes: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Which lane the map anchor picks for moving vehicles' tokens, and what ``lane_error`` reads.

    Over the valid tokens of moving vehicles: the share whose anchor lane is a bike lane, runs
    the other way (direction more than 90 degrees off the token's heading), and the mean absolute
    lateral offset and heading error against it (what ``model.net.lane_error`` feeds, before its
    tanh), for the reconstruction tokens and for the log.
    """
    from drope_traj.data.collate import collate_scenes
    from drope_traj.model.inputs import map_inputs
    from drope_traj.nn.map_anchor import MapPoints, nearest_lane

    sums: dict[str, list[float]] = {}
    for scene in _each(scenes, "kinematics: map anchor"):
        batch = collate_scenes([scene])
        mp = MapPoints.from_map_inputs(map_inputs(batch))
        valid = batch.agent_valid[0]  # [A, T]
        log_pos = batch.agent_log_pos[0]
        moved = (log_pos[:, -1] - log_pos[:, 0]).norm(dim=-1)
        moving = (batch.agent_type[0] == ObjectType.VEHICLE) & (moved >= 2.0) & valid.all(-1)
        if not moving.any():
            continue
        for name, pos, heading in (
            ("reconstruction", batch.agent_pos[0], batch.agent_heading[0]),
            ("log", log_pos, batch.agent_log_heading[0]),
        ):
            p, h = pos[moving].reshape(1, -1, 2), heading[moving].reshape(1, -1)
            lane = nearest_lane(p, h, mp)
            ok = lane.found[0]
            own = torch.stack((torch.cos(h[0]), torch.sin(h[0])), -1)  # [Q, 2]
            d = lane.direction[0]
            lateral = d[:, 0] * (p[0, :, 1] - lane.point[0, :, 1]) - d[:, 1] * (
                p[0, :, 0] - lane.point[0, :, 0]
            )
            turned = torch.atan2(d[:, 0] * own[:, 1] - d[:, 1] * own[:, 0], (d * own).sum(-1))
            bike = batch.map_subtype[0].gather(0, lane.token[0]) == _BIKE_LANE
            for key, v in (
                ("bike_lane", bike.double()),
                ("other_direction", ((d * own).sum(-1) < 0).double()),
                ("abs_lateral_m", lateral.abs()),
                ("abs_heading_error_rad", turned.abs()),
            ):
                sums.setdefault(f"{key}_{name}", []).extend(v[ok].tolist())
    return {k: float(np.mean(v)) for k, v in sums.items()} | {
        "n_tokens": len(sums.get("bike_lane_log", []))
    }
