"""Constant-velocity rollout: the floor a learnt policy has to clear.

Every simulated agent keeps its current speed and heading (zero acceleration, zero yaw rate
through the same kinematic model the policy uses), which is the standard sanity baseline of
motion forecasting: a model that does not beat it has learnt nothing about the scene.

Shapes: B scenes, A agents, S simulated steps.
"""

from __future__ import annotations

import torch

from drope_traj.core.layout import TOKEN_NUM_FUTURE
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.rollout import RolloutResult, current_state


def constant_velocity(
    batch: SceneBatch, space: ActionSpace, num_steps: int = TOKEN_NUM_FUTURE
) -> RolloutResult:
    """One deterministic rollout (R = 1) at constant speed and heading.

    Args:
        batch: scenes with a logged current state.
        space: action space (its speed bounds and step length apply).
        num_steps: S, 2 Hz steps to simulate.

    Returns:
        :class:`~drope_traj.model.rollout.RolloutResult` with ``[B, 1, A, S, ...]`` states; the
        action is the index of (0 m/s², 0 rad/s) if the vocabulary holds it, else -1.
    """
    state0 = current_state(batch)  # [B, A, 4]
    hold = torch.full(
        (*state0.shape[:2], num_steps), -1, device=state0.device
    )  # [B, A, S], -1 = (0, 0)
    states = space.replay(state0, hold, batch.agent_type)  # [B, A, S, 4]
    sim = batch.agent_sim_mask & batch.agent_mask
    action = hold.masked_fill(sim[..., None], _idle_action(space))
    return RolloutResult(state0=state0, state=states[:, None], action=action[:, None], sim_mask=sim)


def _idle_action(space: ActionSpace) -> int:
    """Index of the (0, 0) action, or -1 when the grid has no zero bins."""
    if 0.0 in space.accel_bins and 0.0 in space.yaw_rate_bins:
        return space.accel_bins.index(0.0) * space.num_yaw_rates + space.yaw_rate_bins.index(0.0)
    return -1
