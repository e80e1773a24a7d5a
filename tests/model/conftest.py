"""Tiny synthetic scenes for the model tests: kinematically consistent, built in memory.

Agents start from random states and follow random actions through the real kinematic model, so
action labels, previous actions, speeds and poses agree exactly as preprocessing would make them.
"""

from __future__ import annotations

import math

import pytest
import torch

from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_STEPS
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace


def tiny_action_space() -> ActionSpace:
    """A 5 x 5 action grid: small vocabulary, fast tests."""
    return ActionSpace.from_grid(num_accel=5, max_accel=4.0, num_yaw_rate=5, max_yaw_rate=0.6)


def synthetic_batch(
    space: ActionSpace,
    batch_size: int = 2,
    num_agents: int = 6,
    num_map: int = 10,
    num_points: int = 5,
    seed: int = 0,
    dtype: torch.dtype = torch.float32,
) -> SceneBatch:
    """A random but self-consistent ``SceneBatch`` (last agent of scene 1 is padding)."""
    g = torch.Generator().manual_seed(seed)
    b, a, t, m, p = batch_size, num_agents, TOKEN_NUM_STEPS, num_map, num_points
    agent_type = torch.randint(1, 4, (b, a), generator=g)
    state0 = torch.cat(
        (
            torch.rand(b, a, 2, generator=g) * 60 - 30,
            torch.rand(b, a, 1, generator=g) * 2 * math.pi - math.pi,
            torch.rand(b, a, 1, generator=g) * 10,
        ),
        dim=-1,
    ).to(dtype)  # [B, A, 4]
    action = torch.randint(0, space.num_actions, (b, a, t - 1), generator=g)  # [B, A, T - 1]
    states = torch.cat(
        (state0[:, :, None], space.replay(state0, action, agent_type)), dim=2
    )  # [B, A, T, 4]
    agent_mask = torch.ones(b, a, dtype=torch.bool)
    agent_mask[-1, -1] = False
    valid = agent_mask[:, :, None].expand(b, a, t).clone()
    valid[0, 0, :TOKEN_CURRENT_STEP] = False  # appears at the current step
    labels = torch.cat((action, torch.full((b, a, 1), -1)), dim=2)
    labels = labels.masked_fill(~(valid & torch.roll(valid, -1, dims=2)), -1)
    labels[:, :, -1] = -1
    prev = torch.cat((torch.full((b, a, 1), -1), labels[:, :, :-1]), dim=2)
    speed = states[..., 3]
    map_points = torch.stack(
        (torch.linspace(-5, 5, p).expand(b, m, p), torch.zeros(b, m, p)), dim=-1
    ).to(dtype)
    map_mask = torch.ones(b, m, dtype=torch.bool)
    map_mask[1, -2:] = False
    return SceneBatch(
        agent_mask=agent_mask,
        agent_id=torch.arange(a).expand(b, a) + 100,
        agent_type=agent_type,
        agent_size=torch.tensor([4.5, 2.0, 1.6], dtype=dtype).expand(b, a, 3).clone(),
        agent_pos=states[..., :2].contiguous(),
        agent_heading=states[..., 2].contiguous(),
        agent_speed=speed,
        agent_vel_local=torch.stack((speed, torch.zeros_like(speed)), dim=-1),
        agent_log_pos=states[..., :2].clone(),
        agent_log_heading=states[..., 2].clone(),
        agent_log_speed=speed.clone(),
        agent_valid=valid,
        action=labels,
        prev_action=prev,
        agent_sim_mask=valid[:, :, TOKEN_CURRENT_STEP].clone(),
        agent_eval_mask=valid[:, :, TOKEN_CURRENT_STEP].clone(),
        agent_z=torch.zeros(b, a, dtype=dtype),
        sdc_index=torch.zeros(b, dtype=torch.long),
        map_mask=map_mask,
        map_points=map_points,
        map_pos=(torch.rand(b, m, 2, generator=g) * 60 - 30).to(dtype),
        map_heading=(torch.rand(b, m, generator=g) * 2 * math.pi - math.pi).to(dtype),
        map_kind=torch.randint(1, 4, (b, m), generator=g),
        map_subtype=torch.randint(0, 3, (b, m), generator=g),
        map_light=torch.randint(0, 9, (b, m, t), generator=g),
        map_feature=torch.arange(m).expand(b, m).clone(),
        origin=torch.zeros(b, 2, dtype=torch.float64),
        scenario_id=[f"synthetic-{seed}-{i}" for i in range(b)],
        source=["" for _ in range(b)],
        record_index=torch.arange(b),
    )


@pytest.fixture
def space() -> ActionSpace:
    return tiny_action_space()


@pytest.fixture
def batch(space: ActionSpace) -> SceneBatch:
    return synthetic_batch(space)
