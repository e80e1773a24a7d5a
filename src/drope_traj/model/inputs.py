"""Network inputs from a :class:`~drope_traj.data.batch.SceneBatch`.

``nn/`` takes plain tensors (:class:`~drope_traj.nn.encoders.AgentInputs`,
:class:`~drope_traj.nn.encoders.MapInputs`); choosing what of a batch the network may see is the
model's business, so it lives here — including the leakage rule for traffic lights.

Shapes: B scenes, A agents, T steps, M map tokens, P points per token.
"""

from __future__ import annotations

import torch

from drope_traj.core.layout import TOKEN_CURRENT_STEP
from drope_traj.data.batch import SceneBatch
from drope_traj.nn.encoders import AgentInputs, MapInputs
from drope_traj.womd.arrays import MapKind, ObjectType


def agent_inputs(batch: SceneBatch, steps: slice) -> AgentInputs:
    """Ground-truth agent inputs of ``batch`` at ``steps``; padded agents are invalid everywhere."""
    valid = batch.agent_valid[:, :, steps] & batch.agent_mask[:, :, None]  # [B, A, T]
    return AgentInputs(
        agent_type=batch.agent_type,
        size=batch.agent_size,
        speed=batch.agent_speed[:, :, steps],
        vel_local=batch.agent_vel_local[:, :, steps],
        prev_action=batch.prev_action[:, :, steps],
        pos=batch.agent_pos[:, :, steps],
        heading=batch.agent_heading[:, :, steps],
        valid=valid,
    )


def map_inputs(batch: SceneBatch) -> MapInputs:
    """Map of ``batch``. Lights are taken at the current step: a simulator does not know the
    future signal phases (WOSAC gives none), so training must not see them either."""
    return MapInputs(
        points=batch.map_points,
        kind=batch.map_kind,
        is_lane=batch.map_kind == MapKind.LANE,
        is_edge=batch.map_kind == MapKind.ROAD_EDGE,
        subtype=batch.map_subtype,
        light=batch.map_light[:, :, TOKEN_CURRENT_STEP],
        pos=batch.map_pos,
        heading=batch.map_heading,
        mask=batch.map_mask,
    )


def moving_agents(
    batch: SceneBatch, min_speed_mps: float = 0.5, min_travel_m: float = 1.0
) -> torch.Tensor:
    """``[B, A]`` real agents that move somewhere in their logged window: a logged speed of at
    least ``min_speed_mps`` at a valid step, or a valid position ``min_travel_m`` from their first.

    Parked cars are ~65 % of the labelled tokens of the generated data, and their labels (hold
    still) are easy; the loss over the others is the one that says how well the policy drives.
    """
    valid = batch.agent_valid & batch.agent_mask[:, :, None]  # [B, A, T]
    fast = (batch.agent_log_speed.abs() >= min_speed_mps) & valid  # [B, A, T]
    first = valid.float().argmax(-1)  # [B, A], the first valid step
    start = batch.agent_log_pos.gather(
        2, first[..., None, None].expand(-1, -1, 1, 2)
    )  # [B, A, 1, 2]
    far = ((batch.agent_log_pos - start).norm(dim=-1) >= min_travel_m) & valid  # [B, A, T]
    return (fast | far).any(-1)


def moving_vehicles(batch: SceneBatch) -> torch.Tensor:
    """``[B, A]`` vehicles among :func:`moving_agents` (what ``val/moving_loss`` averages over)."""
    return moving_agents(batch) & (batch.agent_type == ObjectType.VEHICLE)


__all__ = ["agent_inputs", "map_inputs", "moving_agents", "moving_vehicles"]
