"""Which agents move, the static-token weight of the training loss, and ``val/moving_loss``."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from drope_traj.core.errors import ConfigValueError
from drope_traj.model.inputs import moving_agents, moving_vehicles
from drope_traj.model.losses import evaluation_loss
from drope_traj.womd.arrays import ObjectType
from tests.factories import synthetic_batch, tiny_net


def tiny_module(space, **kwargs):
    import functools

    import pytorch_optimizer

    from drope_traj.model.module import DRoPETrajModule

    return DRoPETrajModule(
        tiny_net(space), space, functools.partial(pytorch_optimizer.Adan, lr=1e-3), **kwargs
    )


def test_parked_and_creeping_agents_are_told_apart(space) -> None:
    batch = synthetic_batch(space)
    pos = batch.agent_log_pos.clone()
    speed = batch.agent_log_speed.clone()
    pos[0, 0], speed[0, 0] = pos[0, 0, :1], 0.0  # parked
    pos[0, 1] = pos[0, 1, :1] + torch.linspace(0, 2.0, pos.shape[2])[:, None]  # creeps 2 m
    speed[0, 1] = 0.2
    batch = replace(batch, agent_log_pos=pos, agent_log_speed=speed)
    moving = moving_agents(batch)
    assert not moving[0, 0] and moving[0, 1]
    assert not moving[~batch.agent_mask].any()  # padding never moves
    vehicles = moving_vehicles(batch)
    assert torch.equal(vehicles, moving & (batch.agent_type == ObjectType.VEHICLE))


def test_static_weight_zero_drops_the_parked_tokens_from_the_loss(space) -> None:
    batch = synthetic_batch(space)
    speed = batch.agent_log_speed.clone()
    pos = batch.agent_log_pos.clone()
    pos[0, 1], speed[0, 1] = pos[0, 1, :1], 0.0  # agent 1 of scene 0 parks
    batch = replace(batch, agent_log_pos=pos, agent_log_speed=speed)
    module = tiny_module(space, static_weight=0.0)
    weight = module._static_weighted(batch, None)  # [B, A, T]
    assert torch.all(weight[0, 1] == 0) and torch.all(weight[0, 0] == 1)
    # the parked agent's labels no longer change the loss
    relabelled = batch.action.clone()
    relabelled[0, 1] = (relabelled[0, 1] + 1).where(relabelled[0, 1] >= 0, relabelled[0, 1])
    a, _ = module.loss(batch, weight)
    b, _ = module.loss(replace(batch, action=relabelled), weight)
    torch.testing.assert_close(a, b)
    with pytest.raises(ConfigValueError, match="static_weight"):
        tiny_module(space, static_weight=-1.0)


def test_moving_loss_is_the_cross_entropy_of_moving_vehicles(space) -> None:
    batch = synthetic_batch(space)
    module = tiny_module(space).eval()
    loss, _, moving = evaluation_loss(module.net, batch)
    full, _ = module.loss(batch)
    torch.testing.assert_close(loss, full)
    assert moving is not None and moving[1] > 0
    parked = replace(
        batch,
        agent_log_pos=batch.agent_log_pos[:, :, :1].expand_as(batch.agent_log_pos).clone(),
        agent_log_speed=torch.zeros_like(batch.agent_log_speed),
    )
    assert evaluation_loss(module.net, parked)[2] is None
