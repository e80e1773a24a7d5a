"""Closed-loop training targets in the manner of CAT-K (Zhang et al., CVPR 2025).

Teacher forcing trains the policy on logged states only; in a rollout it meets its own, slightly
wrong states, which it has never seen, and drifts (exposure bias: on the embedded data the
closed-loop realism stops improving while the teacher-forced loss still falls,
``results/learning_curve.md``). CAT-K trains on the policy's own rollouts instead, kept near the
log: at every step each simulated agent executes, among the policy's ``top_k`` most likely
actions, the one whose next state comes nearest to the logged next state, and the training label
is the action that, from the *simulated* state, leads back to the log. The network thus learns
to recover from its own errors while the rollout never leaves the logged scene far behind.

Agents simulated in a rollout (valid at the current step) get simulated tokens from the current
step on, valid at every step as in :func:`drope_traj.model.rollout.rollout`; every other agent
keeps its logged tokens and labels (teacher forcing). The label cost is the preprocessing's
(``drope_traj.kinematics.action_costs``; its weights are ``scene.heading_weight`` /
``scene.speed_weight`` of the shards: ``drope-train`` fills them in from the training manifest
and refuses a config that sets others).

Shapes: B scenes, A agents, T tokens (steps 0..17), V actions, K candidate actions.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from drope_traj.core.errors import ConfigValueError
from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_STEPS
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import (
    DEFAULT_HEADING_WEIGHT,
    DEFAULT_SPEED_WEIGHT,
    ActionSpace,
    action_costs,
)
from drope_traj.model.inputs import agent_inputs, map_inputs
from drope_traj.model.rollout import logged_states, state_tokens
from drope_traj.nn.encoders import AgentInputs
from drope_traj.nn.network import DRoPETraj


@dataclass(frozen=True)
class ClosedLoopTraining:
    """How closed-loop (CAT-K) training picks what it executes and what it trains on.

    Attributes:
        top_k: candidates per agent and step: the executed action is the one of the policy's
            ``top_k`` most likely whose result is nearest to the log (1: the policy's argmax,
            i.e. free-running; the full vocabulary: the log replayed, i.e. teacher forcing).
        heading_weight, speed_weight: weights of the label cost, those the shards were labelled
            with (``drope-train`` takes them from the training manifest when the config leaves
            them out, and refuses values that differ from it).
    """

    top_k: int = 5
    heading_weight: float = DEFAULT_HEADING_WEIGHT
    speed_weight: float = DEFAULT_SPEED_WEIGHT

    def __post_init__(self) -> None:
        if self.top_k < 1:
            raise ConfigValueError(f"model.closed_loop.top_k must be >= 1, got {self.top_k}")


@dataclass
class ClosedLoopTargets:
    """Tokens and labels of one closed-loop training batch."""

    #: ``[B, A, T]`` network inputs, simulated from the current step on for the rolled agents
    agents: AgentInputs
    #: ``[B, A, T]`` int64 action labels, -1 = none
    labels: torch.Tensor
    #: ``[B, A]`` bool, agents whose tokens were simulated
    rolled: torch.Tensor
    #: ``[]`` mean distance (m) of simulated to logged positions after the current step
    drift: torch.Tensor


def _overwrite_future(
    logged: AgentInputs, sim: list[AgentInputs], rolled: torch.Tensor
) -> AgentInputs:
    """Logged tokens with the simulated steps ``TOKEN_CURRENT_STEP + 1 ..`` of the rolled agents."""
    c = TOKEN_CURRENT_STEP
    mask = rolled[:, :, None]  # [B, A, 1]

    def merge(name: str) -> torch.Tensor:
        old = getattr(logged, name)  # [B, A, T, ...]
        new = torch.cat([getattr(s, name) for s in sim], dim=2)  # [B, A, T - c - 1, ...]
        m = mask.view(mask.shape + (1,) * (old.dim() - 3))
        return torch.cat((old[:, :, : c + 1], torch.where(m, new, old[:, :, c + 1 :])), dim=2)

    return replace(
        logged,
        **{n: merge(n) for n in AgentInputs.STEP_FIELDS},
    )


@torch.no_grad()
def closed_loop_targets(
    net: DRoPETraj, batch: SceneBatch, space: ActionSpace, config: ClosedLoopTraining
) -> ClosedLoopTargets:
    """Roll the policy out near the log and relabel its tokens (see the module docstring)."""
    # tokens 0..last; token t's label is the action t -> t + 1
    c, last = TOKEN_CURRENT_STEP, TOKEN_NUM_STEPS - 2
    logged = agent_inputs(batch, slice(0, last + 1))  # [B, A, T]
    labels = (
        batch.action[:, :, : last + 1].masked_fill(~batch.agent_mask[:, :, None], -1).clone()
    )  # [B, A, T]
    log_valid = batch.agent_valid & batch.agent_mask[:, :, None]  # [B, A, TOKEN_NUM_STEPS]
    # [B, A, TOKEN_NUM_STEPS, 4]
    log_state = logged_states(batch).masked_fill(~log_valid[..., None], 0.0)
    rolled = log_valid[:, :, c]  # [B, A]
    types = batch.agent_type

    map_ctx = net.encode_map(map_inputs(batch))
    caches = net.empty_caches()
    state = log_state[:, :, c]  # [B, A, 4]
    new = agent_inputs(batch, slice(0, c + 1))  # the logged history feeds the first decode
    sim: list[AgentInputs] = []
    drift, counted = state.new_zeros(()), state.new_zeros(())
    for t in range(c, last + 1):
        target = log_state[:, :, t + 1]  # [B, A, 4]
        has_target = rolled & log_valid[:, :, t + 1]  # [B, A]
        cost = action_costs(
            state, target, types, space, config.heading_weight, config.speed_weight
        )  # [B, A, V]
        labels[:, :, t] = torch.where(
            rolled, torch.where(has_target, cost.argmin(-1), -1), labels[:, :, t]
        )
        if t > c:
            here = rolled & log_valid[:, :, t]
            gap = (state[..., :2] - log_state[:, :, t, :2]).norm(dim=-1)  # [B, A]
            drift, counted = drift + gap[here].sum(), counted + here.sum()
        if t == last:
            break
        logits = net.decode(new, map_ctx, caches)[:, :, -1]  # [B, A, V]
        candidates = logits.topk(min(config.top_k, logits.shape[-1]), dim=-1).indices  # [B, A, K]
        nearest = cost.gather(-1, candidates).argmin(-1, keepdim=True)  # [B, A, 1]
        action = torch.where(
            has_target, candidates.gather(-1, nearest)[..., 0], candidates[..., 0]
        )  # [B, A]
        action = action.masked_fill(~rolled, -1)
        state = space.step(state, action, types)  # [B, A, 4]
        new = state_tokens(state, action.clamp(min=0), logged, rolled)  # token t + 1, T = 1
        sim.append(new)
    agents = _overwrite_future(logged, sim, rolled)
    return ClosedLoopTargets(
        agents=agents, labels=labels, rolled=rolled, drift=drift / counted.clamp(min=1)
    )


__all__ = ["ClosedLoopTargets", "ClosedLoopTraining", "closed_loop_targets"]
