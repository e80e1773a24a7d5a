"""Lateral perturbations with recovery labels, in the manner of ChauffeurNet (Bansal et al., 2018).

Why: the SUMO-generated logs drive every vehicle on its lane centre (median offset 0.00 m on the
embedded data), so teacher forcing never shows a vehicle that has drifted off its line and comes
back. In closed loop the policy's small errors then compound: after 8 s its vehicles sit 3.2 m
from the lane centre on average, twice as far as constant velocity (``results/learning_curve.md``,
"Map anchor"). CAT-K's one-step relabelling (:mod:`drope_traj.model.closed_loop`) corrects within
0.5 s, with actions the log's kinematics never show.

This synthesises the missing examples instead. A moving vehicle's or cyclist's logged path is
shifted sideways by ``delta`` up to step ``t0`` and eased back onto the log over ``D`` steps
(a raised cosine), its heading turned to follow the new path; its action labels are inferred
again from the shifted states with the preprocessing's labeller
(:func:`drope_traj.kinematics.infer_actions`). The labels of the steps before ``t0`` are masked:
there the agent only holds its offset, which the network should not learn to do; their tokens
stay as context. From ``t0`` on the labels steer back, smoothly, to the logged path.

Shapes: B scenes, A agents, T token steps (2 Hz), N perturbed agents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from drope_traj.data.batch import SceneBatch
from drope_traj.errors import ConfigValueError
from drope_traj.kinematics import ActionSpace, infer_actions, wrap_angle
from drope_traj.layout import TOKEN_CURRENT_STEP, TOKEN_DT
from drope_traj.womd.arrays import ObjectType

__all__ = ["LateralRecovery", "perturb_lateral", "recovery_profile"]


@dataclass(frozen=True)
class LateralRecovery:
    """Which agents are shifted, how far, and how fast they come back.

    Attributes:
        probability: chance that an eligible agent of a training batch is perturbed (eligible:
            a vehicle or cyclist valid at every step and moving at least ``min_speed_mps`` at
            ``t0``).
        min_offset_m, max_offset_m: range of ``|delta|``; the side is drawn at random.
        min_recovery_steps, max_recovery_steps: range of ``D`` in 2 Hz steps (4..8 = 2..4 s).
        min_speed_mps: slower agents are left alone (a sideways shift of a queued car is not a
            drift).
        heading_weight, speed_weight: weights of the label cost (as in preprocessing).
        seed: seed of the draws; the draw of training step ``s`` uses ``seed + s``, so a
            resumed run perturbs exactly as an uninterrupted one.
    """

    probability: float = 0.25
    min_offset_m: float = 0.5
    max_offset_m: float = 1.5
    min_recovery_steps: int = 4
    max_recovery_steps: int = 8
    min_speed_mps: float = 2.0
    heading_weight: float = 1.0
    speed_weight: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ConfigValueError(
                f"model.recovery.probability must be in [0, 1], got {self.probability}"
            )
        if not 0.0 <= self.min_offset_m <= self.max_offset_m:
            raise ConfigValueError(
                "model.recovery needs 0 <= min_offset_m <= max_offset_m, got "
                f"{self.min_offset_m}, {self.max_offset_m}"
            )
        if not 1 <= self.min_recovery_steps <= self.max_recovery_steps:
            raise ConfigValueError(
                "model.recovery needs 1 <= min_recovery_steps <= max_recovery_steps, got "
                f"{self.min_recovery_steps}, {self.max_recovery_steps}"
            )
        if self.min_speed_mps <= 0.0:
            raise ConfigValueError(
                f"model.recovery.min_speed_mps must be > 0, got {self.min_speed_mps}"
            )


def recovery_profile(
    start: torch.Tensor, offset: torch.Tensor, duration: torch.Tensor, num_steps: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sideways offset and its rate: ``offset`` up to step ``start``, eased to 0 over ``duration``.

    Args:
        start: ``[N]`` long, the last step at the full offset (``t0``).
        offset: ``[N]`` metres, signed (positive = to the agent's left).
        duration: ``[N]`` long, steps from ``t0`` until the path is back on the log (``D``).
        num_steps: T.

    Returns:
        ``(offset [N, T] m, rate [N, T] m/s)``, the rate being the time derivative of the offset.
    """
    s = torch.arange(num_steps, dtype=offset.dtype, device=offset.device)  # [T]
    span = duration.to(offset.dtype)[:, None]  # [N, 1]
    u = ((s - start.to(offset.dtype)[:, None]) / span).clamp(0.0, 1.0)  # [N, T], 0 -> 1
    shift = offset[:, None] * 0.5 * (1.0 + torch.cos(math.pi * u))  # [N, T]
    inside = (u > 0.0) & (u < 1.0)
    rate = -offset[:, None] * 0.5 * math.pi * torch.sin(math.pi * u) / (span * TOKEN_DT)  # [N, T]
    return shift, torch.where(inside, rate, torch.zeros_like(rate))


def _eligible(batch: SceneBatch, start: torch.Tensor, cfg: LateralRecovery) -> torch.Tensor:
    """``[B, A]`` agents that may be shifted, with ``start [B, A]`` their draw of ``t0``."""
    kind = batch.agent_type
    moving_kind = (kind == ObjectType.VEHICLE) | (kind == ObjectType.CYCLIST)  # [B, A]
    always = batch.agent_valid.all(-1)  # [B, A]
    speed_t0 = batch.agent_speed.gather(-1, start[..., None])[..., 0]  # [B, A]
    return batch.agent_mask & moving_kind & always & (speed_t0 >= cfg.min_speed_mps)


def perturb_lateral(
    batch: SceneBatch, space: ActionSpace, cfg: LateralRecovery, generator: torch.Generator
) -> tuple[SceneBatch, int]:
    """``batch`` with some agents shifted sideways and relabelled towards the log.

    Only ``agent_pos``, ``agent_heading``, ``action`` and ``prev_action`` of the perturbed
    agents change; speeds and velocities in the agent's frame are kept (the shift turns the path
    by a few degrees at most, and the velocity turns with the heading).

    Returns:
        ``(batch, N)``: the perturbed batch and how many agents were perturbed.
    """
    b, a, t = batch.agent_valid.shape
    device = batch.agent_pos.device
    draw = {"generator": generator, "device": generator.device}
    start = torch.randint(1, t - 2, (b, a), **draw).to(device)  # [B, A], t0 in 1..T-3
    pick = _eligible(batch, start, cfg) & (torch.rand(b, a, **draw).to(device) < cfg.probability)
    count = int(pick.sum())
    if count == 0:
        return batch, 0
    dtype = batch.agent_pos.dtype
    side = torch.where(torch.rand(count, **draw) < 0.5, -1.0, 1.0)  # [N]
    size = cfg.min_offset_m + (cfg.max_offset_m - cfg.min_offset_m) * torch.rand(count, **draw)
    offset = (side * size).to(device=device, dtype=dtype)  # [N]
    duration = torch.randint(
        cfg.min_recovery_steps, cfg.max_recovery_steps + 1, (count,), **draw
    ).to(device)  # [N]
    t0 = start[pick]  # [N]
    shift, rate = recovery_profile(t0, offset, duration, t)  # [N, T]

    heading = batch.agent_heading[pick]  # [N, T]
    speed = batch.agent_speed[pick]  # [N, T]
    normal = torch.stack((-torch.sin(heading), torch.cos(heading)), dim=-1)  # [N, T, 2]
    pos = batch.agent_pos[pick] + shift[..., None] * normal  # [N, T, 2]
    forward = speed.clamp_min(cfg.min_speed_mps)  # [N, T]
    heading = wrap_angle(heading + torch.atan2(rate, forward))  # [N, T]

    reset = torch.zeros(t, dtype=torch.bool, device=device)
    reset[TOKEN_CURRENT_STEP] = True  # as preprocessing labels: a rollout restarts there
    labels = infer_actions(
        pos,
        heading,
        speed,
        batch.agent_valid[pick],
        batch.agent_type[pick],
        space,
        reset=reset,
        heading_weight=cfg.heading_weight,
        speed_weight=cfg.speed_weight,
    ).action  # [N, T]
    prev = torch.cat((torch.full_like(labels[:, :1], -1), labels[:, :-1]), dim=1)  # [N, T]
    steps = torch.arange(t, device=device)
    holding = steps[None, :] < t0[:, None]  # [N, T], the offset is only held there

    def put(field: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        out = field.clone()
        out[pick] = rows.to(field.dtype)
        return out

    return (
        replace(
            batch,
            agent_pos=put(batch.agent_pos, pos),
            agent_heading=put(batch.agent_heading, heading),
            action=put(batch.action, labels.masked_fill(holding, -1)),
            prev_action=put(batch.prev_action, prev),
        ),
        count,
    )
