"""Lateral perturbations with recovery labels, in the manner of ChauffeurNet (Bansal et al., 2018).

Why: the SUMO-generated logs drive every vehicle on its lane centre (median offset 0.00 m on the
embedded data), so teacher forcing never shows a vehicle that has drifted off its line and comes
back. In closed loop the policy's small errors then compound: after 8 s its vehicles sit 3.2 m
from the lane centre on average, twice as far as constant velocity (``results/learning_curve.md``,
"Map anchor"). CAT-K's one-step relabelling (:mod:`drope_traj.model.closed_loop`) corrects within
0.5 s, with actions the log's kinematics never show.

This synthesises the missing examples instead. A moving vehicle's or cyclist's logged path is
shifted sideways up to step ``t0`` and eased back onto the log over ``D`` steps, its heading
turned to follow the new path; its action labels are inferred again from the shifted states with
the preprocessing's labeller (:func:`drope_traj.kinematics.infer_actions`). How the offset arises
is the config's choice: :class:`LateralRecovery` holds a parallel offset ``delta`` (raised-cosine
return), :class:`HeadingRecovery` drifts into it with a heading error (cubic return from the
drift's rate). The labels of the steps before ``t0`` are masked: there the agent only holds or
builds its offset, which the network should not learn to do; their tokens stay as context. From
``t0`` on the labels steer back, smoothly, to the logged path; ``label_weight`` can weigh those
relabelled tokens up in the loss.

Shapes: B scenes, A agents, T token steps (2 Hz), N perturbed agents.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace

import torch

from drope_traj.core.errors import ConfigValueError
from drope_traj.core.geometry import wrap_angle
from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_DT
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import (
    DEFAULT_HEADING_WEIGHT,
    DEFAULT_SPEED_WEIGHT,
    ActionSpace,
    infer_actions,
)
from drope_traj.womd.arrays import ObjectType

__all__ = [
    "HeadingRecovery",
    "LateralRecovery",
    "drift_profile",
    "perturb_lateral",
    "recovery_profile",
]


@dataclass(frozen=True, kw_only=True)
class _Recovery(ABC):
    """What every perturbation shares: who is picked, how fast it comes back, how it is labelled.

    Attributes:
        probability: chance that an eligible agent of a training batch is perturbed (eligible:
            a vehicle or cyclist valid at every step and moving at least ``min_speed_mps`` at
            ``t0``).
        min_recovery_steps, max_recovery_steps: range of ``D`` in 2 Hz steps (4..8 = 2..4 s).
        min_speed_mps: slower agents are left alone (a sideways shift of a queued car is not a
            drift).
        heading_weight, speed_weight: weights of the label cost, those the shards were labelled
            with (``drope-train`` takes them from the training manifest when the config leaves
            them out, and refuses values that differ from it).
        label_weight: weight in the loss of the relabelled tokens (those whose label now differs
            from the log's); 1 = every token alike. They are ~2 % of a batch's labels at
            probability 0.25.
        seed: seed of the draws; the draw of training step ``s`` uses ``seed + s``, so a
            resumed run perturbs exactly as an uninterrupted one.
    """

    probability: float = 0.25
    min_recovery_steps: int = 4
    max_recovery_steps: int = 8
    min_speed_mps: float = 2.0
    heading_weight: float = DEFAULT_HEADING_WEIGHT
    speed_weight: float = DEFAULT_SPEED_WEIGHT
    label_weight: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.label_weight <= 0.0:
            raise ConfigValueError(
                f"model.recovery.label_weight must be > 0, got {self.label_weight}"
            )
        if not 0.0 <= self.probability <= 1.0:
            raise ConfigValueError(
                f"model.recovery.probability must be in [0, 1], got {self.probability}"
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

    @abstractmethod
    def profile(
        self,
        start: torch.Tensor,
        speed: torch.Tensor,
        num_steps: int,
        draw: dict,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sideways ``(offset [N, T] m, rate [N, T] m/s)`` of ``N`` picked agents, given their
        ``t0`` (``start [N]``) and speed there (``speed [N]``); ``draw`` holds the generator."""

    def _durations(self, count: int, draw: dict) -> torch.Tensor:
        return torch.randint(
            self.min_recovery_steps, self.max_recovery_steps + 1, (count,), **draw
        )  # [N]

    @staticmethod
    def _sides(count: int, draw: dict) -> torch.Tensor:
        return torch.where(torch.rand(count, **draw) < 0.5, -1.0, 1.0)  # [N]


@dataclass(frozen=True, kw_only=True)
class LateralRecovery(_Recovery):
    """A parallel shift: the offset is held, heading along the log, up to ``t0``, then eased back.

    Attributes:
        min_offset_m, max_offset_m: range of ``|delta|``; the side is drawn at random.
        (the others: :class:`_Recovery`)
    """

    min_offset_m: float = 0.5
    max_offset_m: float = 1.5

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.min_offset_m <= self.max_offset_m:
            raise ConfigValueError(
                "model.recovery needs 0 <= min_offset_m <= max_offset_m, got "
                f"{self.min_offset_m}, {self.max_offset_m}"
            )

    def profile(
        self, start: torch.Tensor, speed: torch.Tensor, num_steps: int, draw: dict
    ) -> tuple[torch.Tensor, torch.Tensor]:
        count = start.shape[0]
        side = self._sides(count, draw)  # [N]
        size = self.min_offset_m + (self.max_offset_m - self.min_offset_m) * torch.rand(
            count, **draw
        )
        offset = (side * size).to(device=speed.device, dtype=speed.dtype)  # [N]
        duration = self._durations(count, draw).to(speed.device)
        return recovery_profile(start, offset, duration, num_steps)


@dataclass(frozen=True, kw_only=True)
class HeadingRecovery(_Recovery):
    """A drift: the agent veers off the log with a growing offset over ``drift_steps`` before
    ``t0``, reaches ``t0`` with a heading error, and steers back from there.

    Why: the closed-loop policy does not sit beside its lane with the heading along it (what
    :class:`LateralRecovery` shows); its sampled actions leave a heading error that keeps the
    offset growing. This shows that state and its correction. The offset before ``t0`` is
    quadratic in time (a constant turn away), so at ``t0`` it is
    ``v tan(e) * drift_steps * dt / 2`` for a heading error ``e`` at speed ``v``; the return is
    a cubic that starts with the drift's rate, so the agent first drifts a little further, as a
    vehicle that starts to steer back does.

    Attributes:
        min_heading_error_deg, max_heading_error_deg: range of ``|e|`` at ``t0``; random side.
        drift_steps: 2 Hz steps over which the offset grows (4 = 2 s).
        (the others: :class:`_Recovery`)
    """

    min_heading_error_deg: float = 2.0
    max_heading_error_deg: float = 8.0
    drift_steps: int = 4

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.min_heading_error_deg <= self.max_heading_error_deg < 45.0:
            raise ConfigValueError(
                "model.recovery needs 0 <= min_heading_error_deg <= max_heading_error_deg < 45, "
                f"got {self.min_heading_error_deg}, {self.max_heading_error_deg}"
            )
        if self.drift_steps < 1:
            raise ConfigValueError(
                f"model.recovery.drift_steps must be >= 1, got {self.drift_steps}"
            )

    def profile(
        self, start: torch.Tensor, speed: torch.Tensor, num_steps: int, draw: dict
    ) -> tuple[torch.Tensor, torch.Tensor]:
        count = start.shape[0]
        lo, hi = math.radians(self.min_heading_error_deg), math.radians(self.max_heading_error_deg)
        error = (self._sides(count, draw) * (lo + (hi - lo) * torch.rand(count, **draw))).to(
            device=speed.device, dtype=speed.dtype
        )  # [N] rad
        slope = speed.clamp_min(self.min_speed_mps) * torch.tan(error)  # [N] m/s sideways at t0
        duration = self._durations(count, draw).to(speed.device)
        return drift_profile(start, slope, self.drift_steps, duration, num_steps)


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


def drift_profile(
    start: torch.Tensor,
    slope: torch.Tensor,
    drift_steps: int,
    duration: torch.Tensor,
    num_steps: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sideways offset and its rate of a drift that grows into ``t0`` and is steered back after.

    Before ``t0`` the offset is ``delta * ((s - t0 + R) / R)^2`` (0 before ``t0 - R``), whose rate
    at ``t0`` is ``slope``, so ``delta = slope * R * dt / 2``. From ``t0`` a cubic Hermite curve
    leaves with that offset and rate and arrives at 0 with rate 0 after ``D`` steps.

    Args:
        start: ``[N]`` long, ``t0``.
        slope: ``[N]`` m/s, signed sideways rate at ``t0`` (positive = to the agent's left).
        drift_steps: ``R``, steps over which the offset grows.
        duration: ``[N]`` long, ``D``, steps from ``t0`` back onto the log.
        num_steps: T.

    Returns:
        ``(offset [N, T] m, rate [N, T] m/s)``.
    """
    s = torch.arange(num_steps, dtype=slope.dtype, device=slope.device)  # [T]
    t0 = start.to(slope.dtype)[:, None]  # [N, 1]
    span = duration.to(slope.dtype)[:, None]  # [N, 1]
    delta = slope[:, None] * drift_steps * TOKEN_DT / 2.0  # [N, 1] m at t0
    v = ((s - t0 + drift_steps) / drift_steps).clamp(0.0, 1.0)  # [N, T], 0 -> 1 at t0
    drift, drift_rate = delta * v * v, 2.0 * delta * v / (drift_steps * TOKEN_DT)  # [N, T]
    u = ((s - t0) / span).clamp(0.0, 1.0)  # [N, T], 0 at t0 -> 1 back on the log
    m0 = slope[:, None] * span * TOKEN_DT  # [N, 1] leaving rate in metres per unit of u
    back = delta * (2 * u**3 - 3 * u**2 + 1) + m0 * (u**3 - 2 * u**2 + u)  # [N, T]
    back_rate = (delta * (6 * u**2 - 6 * u) + m0 * (3 * u**2 - 4 * u + 1)) / (span * TOKEN_DT)
    back_rate = torch.where(u < 1.0, back_rate, torch.zeros_like(back_rate))
    before = s[None, :] <= t0  # [N, T]
    return torch.where(before, drift, back), torch.where(before, drift_rate, back_rate)


def _eligible(batch: SceneBatch, start: torch.Tensor, cfg: _Recovery) -> torch.Tensor:
    """``[B, A]`` agents that may be shifted, with ``start [B, A]`` their draw of ``t0``."""
    kind = batch.agent_type
    moving_kind = (kind == ObjectType.VEHICLE) | (kind == ObjectType.CYCLIST)  # [B, A]
    always = batch.agent_valid.all(-1)  # [B, A]
    speed_t0 = batch.agent_log_speed.gather(-1, start[..., None])[..., 0]  # [B, A]
    return batch.agent_mask & moving_kind & always & (speed_t0 >= cfg.min_speed_mps)


def perturb_lateral(
    batch: SceneBatch, space: ActionSpace, cfg: _Recovery, generator: torch.Generator
) -> tuple[SceneBatch, int]:
    """``batch`` with some agents shifted sideways and relabelled towards the log.

    The logged path is shifted and relabelled; the perturbed agents' tokens (pose, speed,
    velocity) become the new labels' reconstruction, as preprocessing writes them, and their
    ``action`` / ``prev_action`` the new labels. Their logged states stay as they are.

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
    t0 = start[pick]  # [N]
    speed = batch.agent_log_speed[pick]  # [N, T]
    speed_t0 = speed.gather(-1, t0[:, None])[:, 0]  # [N]
    shift, rate = cfg.profile(t0, speed_t0, t, draw)  # [N, T]

    heading = batch.agent_log_heading[pick]  # [N, T]
    normal = torch.stack((-torch.sin(heading), torch.cos(heading)), dim=-1)  # [N, T, 2]
    pos = batch.agent_log_pos[pick] + shift[..., None] * normal  # [N, T, 2]
    forward = speed.clamp_min(cfg.min_speed_mps)  # [N, T]
    heading = wrap_angle(heading + torch.atan2(rate, forward))  # [N, T]

    reset = torch.zeros(t, dtype=torch.bool, device=device)
    reset[TOKEN_CURRENT_STEP] = True  # as preprocessing labels: a rollout restarts there
    inferred = infer_actions(
        pos,
        heading,
        speed,
        batch.agent_valid[pick],
        batch.agent_type[pick],
        space,
        reset=reset,
        heading_weight=cfg.heading_weight,
        speed_weight=cfg.speed_weight,
    )
    labels = inferred.action  # [N, T]
    token = inferred.state  # [N, T, 4]: the tokens are the labels' reconstruction, as in shards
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
            agent_pos=put(batch.agent_pos, token[..., :2]),
            agent_heading=put(batch.agent_heading, token[..., 2]),
            agent_speed=put(batch.agent_speed, token[..., 3]),
            agent_vel_local=put(
                batch.agent_vel_local,
                torch.stack((token[..., 3], torch.zeros_like(token[..., 3])), -1),
            ),
            action=put(batch.action, labels.masked_fill(holding, -1)),
            prev_action=put(batch.prev_action, prev),
        ),
        count,
    )
