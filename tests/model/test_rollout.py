"""Closed-loop rollout, sampling, constant-velocity baseline and conversion to WOSAC arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_FUTURE, WOMD_NUM_FUTURE
from drope_traj.model.baselines import constant_velocity
from drope_traj.model.conversion import to_scenario_rollouts
from drope_traj.model.rollout import current_state, rollout
from drope_traj.model.sampling import Sampler, sample_categorical

from .conftest import synthetic_batch
from .test_network import tiny_net

DEFAULT_SAMPLER = Sampler()


def run(net, batch, space, seed, use_cache, r=3, sampler=DEFAULT_SAMPLER):
    return rollout(
        net, batch, space, sampler, r, torch.Generator().manual_seed(seed), use_cache=use_cache
    )


def test_cached_and_uncached_rollouts_agree_exactly(space: ActionSpace) -> None:
    batch = synthetic_batch(space, dtype=torch.float64)
    net = tiny_net(space).double()
    cached, uncached = run(net, batch, space, 7, True), run(net, batch, space, 7, False)
    assert torch.equal(cached.action, uncached.action)
    torch.testing.assert_close(cached.state, uncached.state, rtol=0, atol=1e-9)


def test_rollout_shapes_masks_and_seeding(space: ActionSpace, batch: SceneBatch) -> None:
    net = tiny_net(space)
    a, b = run(net, batch, space, 1, True), run(net, batch, space, 1, True)
    c = run(net, batch, space, 2, True)
    assert a.state.shape == (2, 3, 6, TOKEN_NUM_FUTURE, 4) and a.action.shape == (
        2,
        3,
        6,
        TOKEN_NUM_FUTURE,
    )
    assert torch.equal(a.action, b.action) and not torch.equal(a.action, c.action)
    sim = batch.agent_sim_mask & batch.agent_mask
    assert (a.action[~sim[:, None].expand(-1, 3, -1)] == -1).all()
    assert (a.action[sim[:, None].expand(-1, 3, -1)] >= 0).all()


def test_rollout_states_follow_the_kinematic_model(space: ActionSpace, batch: SceneBatch) -> None:
    res = run(tiny_net(space), batch, space, 3, True)
    state0 = current_state(batch)[:, None].expand(-1, 3, -1, -1)  # [B, R, A, 4]
    types = batch.agent_type[:, None].expand(-1, 3, -1)
    replayed = space.replay(state0, res.action, types)  # [B, R, A, S, 4]
    sim = res.sim_mask[:, None].expand(-1, 3, -1)
    torch.testing.assert_close(res.state[sim], replayed[sim])


def test_sampler_top_k_top_p_and_greedy() -> None:
    logits = torch.log(torch.tensor([[0.5, 0.3, 0.15, 0.05]])).expand(2000, 4)
    g = torch.Generator().manual_seed(0)
    assert set(Sampler(top_k=2)(logits, g).tolist()) == {0, 1}
    assert set(Sampler(top_p=0.7)(logits, g).tolist()) == {0, 1}  # 0.5 < 0.7 <= 0.8
    assert set(Sampler(top_p=0.85)(logits, g).tolist()) == {0, 1, 2}
    assert (Sampler(temperature=0)(logits) == 0).all()
    freq = torch.bincount(Sampler()(logits, g), minlength=4).float() / 2000
    torch.testing.assert_close(freq, torch.tensor([0.5, 0.3, 0.15, 0.05]), atol=0.04, rtol=0)
    cold = torch.bincount(Sampler(temperature=0.25)(logits, g), minlength=4).float() / 2000
    assert cold[0] > 0.85


def test_inverse_cdf_draws_follow_the_distribution_and_skip_zero_mass() -> None:
    g = torch.Generator().manual_seed(1)
    probs = torch.softmax(torch.randn(1, 1089, generator=g) * 3, -1)
    probs[0, ::2] = 0.0  # every even action impossible
    probs = (probs / probs.sum()).expand(200_000, -1)
    draws = sample_categorical(probs, g)
    assert draws.dtype == torch.int64 and draws.shape == (200_000,)
    assert (draws % 2 == 1).all()
    freq = torch.bincount(draws, minlength=1089).double() / draws.numel()
    expected = probs[0].double()
    # each frequency within 5 binomial standard deviations of its probability
    sigma = (expected * (1 - expected) / draws.numel()).sqrt()
    assert ((freq - expected).abs() <= 5 * sigma + 5 / draws.numel()).all()
    one_hot = torch.zeros(3, 5)
    one_hot[torch.arange(3), torch.tensor([4, 0, 2])] = 1.0
    assert sample_categorical(one_hot, g).tolist() == [4, 0, 2]


@pytest.mark.parametrize(
    "kwargs", [{"temperature": -1.0}, {"top_k": 0}, {"top_p": 0.0}, {"top_p": 1.5}]
)
def test_sampler_rejects_bad_arguments(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="Expected"):
        Sampler(**kwargs)


def test_constant_velocity_keeps_speed_and_heading(space: ActionSpace, batch: SceneBatch) -> None:
    cv = constant_velocity(batch, space)
    s0 = current_state(batch)
    sim = cv.sim_mask
    t = torch.arange(1, TOKEN_NUM_FUTURE + 1, dtype=s0.dtype) * space.dt  # [S]
    heading, speed = s0[..., 2:3], s0[..., 3:4]
    expected = s0[..., None, :2] + (speed * t)[..., None] * torch.stack(
        (heading.cos(), heading.sin()), -1
    )
    torch.testing.assert_close(cv.pos[:, 0][sim], expected[sim], atol=1e-4, rtol=1e-5)


def test_conversion_to_scenario_rollouts(space: ActionSpace) -> None:
    batch = synthetic_batch(space)
    batch.origin = torch.tensor([[1000.0, -2000.0], [5.0, 6.0]], dtype=torch.float64)
    batch.agent_z = torch.full_like(batch.agent_z, 3.5)
    res = run(tiny_net(space), batch, space, 0, True, r=2)
    out = to_scenario_rollouts(batch, res, space)
    assert [o.scenario_id for o in out] == batch.scenario_id
    for b, o in enumerate(out):
        sim = res.sim_mask[b]
        assert o.x.shape == (2, int(sim.sum()), WOMD_NUM_FUTURE) and o.x.dtype == np.float32
        np.testing.assert_array_equal(o.object_id, batch.agent_id[b, sim].numpy())
        # every fifth 10 Hz step is the 2 Hz state, shifted back into the scenario frame
        np.testing.assert_allclose(
            o.x[:, :, 4::5],
            res.state[b][:, sim, :, 0].numpy() + batch.origin[b, 0].item(),
            atol=1e-3,
        )
        np.testing.assert_allclose(
            o.y[:, :, 4::5],
            res.state[b][:, sim, :, 1].numpy() + batch.origin[b, 1].item(),
            atol=1e-3,
        )
        assert (o.z == 3.5).all() and np.all(np.abs(o.heading) <= math.pi + 1e-6)


def test_history_is_ground_truth(space: ActionSpace, batch: SceneBatch) -> None:
    """The rollout starts from the logged current state for every rollout."""
    res = run(tiny_net(space), batch, space, 0, True)
    c = TOKEN_CURRENT_STEP  # the logged state, read straight from the batch (not current_state)
    assert res.state0[..., :2].equal(batch.agent_pos[:, :, c])
    assert res.state0[..., 2].equal(batch.agent_heading[:, :, c]) and res.state0[..., 3].equal(
        batch.agent_speed[:, :, c]
    )
