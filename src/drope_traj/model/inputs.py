"""Network inputs from a :class:`~drope_traj.data.batch.SceneBatch`.

``nn/`` takes plain tensors (:class:`~drope_traj.nn.encoders.AgentInputs`,
:class:`~drope_traj.nn.encoders.MapInputs`); choosing what of a batch the network may see is the
model's business, so it lives here — including the leakage rule for traffic lights.

Shapes: B scenes, A agents, T steps, M map tokens, P points per token.
"""

from __future__ import annotations

from drope_traj.data.batch import SceneBatch
from drope_traj.layout import TOKEN_CURRENT_STEP
from drope_traj.nn.encoders import AgentInputs, MapInputs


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
        subtype=batch.map_subtype,
        light=batch.map_light[:, :, TOKEN_CURRENT_STEP],
        pos=batch.map_pos,
        heading=batch.map_heading,
        mask=batch.map_mask,
    )


__all__ = ["agent_inputs", "map_inputs"]
