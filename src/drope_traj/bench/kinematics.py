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
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from drope_traj.data.scene import SceneConfig
from drope_traj.kinematics import (
    ActionSpace,
    TypeDynamics,
    infer_actions,
    speed_along_heading,
    wrap_angle,
)
from drope_traj.layout import TOKEN_STRIDE, WOMD_CURRENT_INDEX
from drope_traj.womd import load_scenarios
from drope_traj.womd.arrays import ObjectType, ScenarioArrays

log = logging.getLogger(__name__)

#: Per-object figures of :func:`scenario_errors`, each summarised as a mean and a p95.
ERROR_KEYS = ("ade2", "fde2", "ade10", "yaw_noise", "accel_noise")

TYPE_NAMES = {
    ObjectType.VEHICLE: "vehicle",
    ObjectType.PEDESTRIAN: "pedestrian",
    ObjectType.CYCLIST: "cyclist",
}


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
    acc: dict[int, list] = {k: [] for k in TYPE_NAMES}
    yaw: dict[int, list] = {k: [] for k in TYPE_NAMES}
    for sc in scenarios:
        idx = np.arange(0, sc.num_steps, TOKEN_STRIDE)
        h = sc.heading[:, idx].astype(np.float64)
        v = (sc.vx[:, idx] * np.cos(h) + sc.vy[:, idx] * np.sin(h)).astype(np.float64)
        ok = sc.valid[:, idx][:, 1:] & sc.valid[:, idx][:, :-1]
        dh = (np.diff(h, axis=1) + np.pi) % (2 * np.pi) - np.pi
        for k in TYPE_NAMES:
            sel = ok & (sc.object_type[:, None] == k)
            acc[k].append(np.diff(v, axis=1)[sel] / 0.5)
            yaw[k].append(dh[sel] / 0.5)
    rows = []
    dynamics = space.type_dynamics()
    for k, name in TYPE_NAMES.items():
        limits = {
            "accel": space.accel_bins[-1] * dynamics[k].accel_scale,
            "yaw_rate": space.yaw_rate_bins[-1] * dynamics[k].yaw_rate_scale,
        }
        for label, values in (("accel", acc[k]), ("yaw_rate", yaw[k])):
            data = np.concatenate(values) if values else np.zeros(0)
            if len(data):
                rows.append(
                    {
                        "type": name,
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
    parts = [scenario_errors(sc, space, heading_weight, speed_weight) for sc in scenarios]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def summarise(errors: dict[str, np.ndarray], moving_min_distance: float) -> list[dict]:
    """Rows of the table: per type, all objects and the moving ones."""
    rows = []
    for code, name in TYPE_NAMES.items():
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
    parser.add_argument("--out", default="results/kinematics", help="output path stem")


def run(args: argparse.Namespace) -> int:
    space = ActionSpace.from_grid()
    scenarios = []
    for sc in load_scenarios(args.input):
        scenarios.append(sc)
        if len(scenarios) >= args.max_scenarios:
            break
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
