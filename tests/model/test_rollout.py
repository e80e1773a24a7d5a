"""Closed-loop rollout, sampling, constant-velocity baseline and conversion to WOSAC arrays."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch

from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_FUTURE, WOMD_NUM_FUTURE
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.baselines import constant_velocity
from drope_traj.model.conversion import to_scenario_rollouts
from drope_traj.model.module import DRoPETrajModule
from drope_traj.model.rollout import RolloutResult, current_state, logged_states, rollout
from drope_traj.model.sampling import Sampler, invert_cdf, outside_nucleus
from drope_traj.nn.network import DRoPETraj
from tests.factories import PAPER_NET, synthetic_batch, tiny_net

DEFAULT_SAMPLER = Sampler(top_p=None)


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
    assert set(Sampler(top_k=2, top_p=None)(logits, g).tolist()) == {0, 1}
    assert set(Sampler(top_p=0.7)(logits, g).tolist()) == {0, 1}  # 0.5 < 0.7 <= 0.8
    assert set(Sampler(top_p=0.85)(logits, g).tolist()) == {0, 1, 2}
    assert (Sampler(temperature=0, top_p=None)(logits) == 0).all()
    freq = torch.bincount(Sampler(top_p=None)(logits, g), minlength=4).float() / 2000
    torch.testing.assert_close(freq, torch.tensor([0.5, 0.3, 0.15, 0.05]), atol=0.04, rtol=0)
    cold = (
        torch.bincount(Sampler(temperature=0.25, top_p=None)(logits, g), minlength=4).float() / 2000
    )
    assert cold[0] > 0.85


def test_inverse_cdf_draws_follow_the_distribution_and_skip_zero_mass() -> None:
    g = torch.Generator().manual_seed(1)
    probs = torch.softmax(torch.randn(1, 1089, generator=g) * 3, -1)
    probs[0, ::2] = 0.0  # every even action impossible
    probs = (probs / probs.sum()).expand(200_000, -1)
    draws = invert_cdf(probs, torch.rand(len(probs), 1, generator=g, dtype=torch.float64))
    assert draws.dtype == torch.int64 and draws.shape == (200_000,)
    assert (draws % 2 == 1).all()
    freq = torch.bincount(draws, minlength=1089).double() / draws.numel()
    expected = probs[0].double()
    # each frequency within 5 binomial standard deviations of its probability
    sigma = (expected * (1 - expected) / draws.numel()).sqrt()
    assert ((freq - expected).abs() <= 5 * sigma + 5 / draws.numel()).all()
    one_hot = torch.zeros(3, 5)
    one_hot[torch.arange(3), torch.tensor([4, 0, 2])] = 1.0
    u = torch.rand(3, 1, generator=g, dtype=torch.float64)
    assert invert_cdf(one_hot, u).tolist() == [4, 0, 2]


def _nucleus_by_full_sort(probs: torch.Tensor, top_p: float) -> torch.Tensor:
    """The definition: sort every row, drop an action once the mass before it reaches top_p."""
    p, order = probs.sort(dim=-1, descending=True)
    drop = p.cumsum(dim=-1) - p >= top_p
    return drop.scatter(-1, order, drop)


@pytest.mark.parametrize("candidates", [1, 8, 64, 2000])
@pytest.mark.parametrize("top_p", [0.5, 0.95, 0.999])
def test_nucleus_from_candidates_equals_the_full_sort(candidates: int, top_p: float) -> None:
    g = torch.Generator().manual_seed(3)
    # peaked rows (nucleus of a few actions) and flat ones (wider than the candidates)
    scale = torch.tensor([0.1, 1.0, 4.0, 12.0]).repeat_interleave(64)[:, None]  # [256, 1]
    probs = torch.softmax(torch.randn(256, 1089, generator=g) * scale, dim=-1)
    probs[:8, 500:] = 0.0  # rows with impossible actions, renormalised below
    probs = probs / probs.sum(-1, keepdim=True)
    drop = outside_nucleus(probs, top_p, candidates)
    assert torch.equal(drop, _nucleus_by_full_sort(probs, top_p))
    assert not drop.all(dim=-1).any()  # every row keeps its most likely action


def test_sampler_draws_only_the_rows_asked_for_and_leaves_the_others_unchanged() -> None:
    g = torch.Generator().manual_seed(5)
    logits = torch.randn(300, 1089, generator=g) * 3
    rows = torch.rand(300, generator=g) < 0.6
    for sampler in (
        Sampler(top_p=None),
        Sampler(top_p=0.9),
        Sampler(top_k=5, top_p=None),
        Sampler(temperature=0),
    ):
        everything = sampler(logits, torch.Generator().manual_seed(0))
        some = sampler(logits, torch.Generator().manual_seed(0), rows=rows)
        assert torch.equal(some[rows], everything[rows])  # the same draw for each asked row
        assert (some[~rows] == -1).all()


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


def _frame_module(space: ActionSpace, attention, shift: float | None) -> DRoPETrajModule:
    import pytorch_optimizer

    torch.manual_seed(0)
    net = DRoPETraj(
        attention=functools.partial(attention),
        num_actions=space.num_actions,
        dim=16,
        num_heads=2,
        num_layers=1,
        **{**PAPER_NET, "map_anchor": True},
    )
    return DRoPETrajModule(
        net.double().eval(),
        space,
        functools.partial(pytorch_optimizer.Adan, lr=1e-3),
        random_frame_shift=shift,
    )


def test_moving_a_batch_and_its_rollouts_back_is_the_identity(space: ActionSpace) -> None:
    batch = synthetic_batch(space, dtype=torch.float64)
    angle = torch.tensor([2.5, -1.0], dtype=torch.float64)
    shift = torch.tensor([[300.0, -20.0], [-5.0, 800.0]], dtype=torch.float64)
    moved = batch.moved(angle, shift)
    d = moved.agent_pos[:, :, None] - moved.agent_pos[:, None]  # pairwise distances are kept
    torch.testing.assert_close(
        d.norm(dim=-1), (batch.agent_pos[:, :, None] - batch.agent_pos[:, None]).norm(dim=-1)
    )
    torch.testing.assert_close(moved.agent_vel_local, batch.agent_vel_local)
    res = RolloutResult(
        state0=logged_states(batch)[:, :, 2],
        state=logged_states(batch)[:, None, :, 3:].expand(-1, 3, -1, -1, -1),
        action=batch.action[:, None, :, 3:].expand(-1, 3, -1, -1),
        sim_mask=batch.agent_sim_mask,
    )
    back = res.moved(angle, shift).moved(angle, shift, inverse=True)
    torch.testing.assert_close(back.state[..., :2], res.state[..., :2])
    torch.testing.assert_close(torch.cos(back.state[..., 2]), torch.cos(res.state[..., 2]))


def test_a_random_frame_leaves_a_frame_free_policy_unchanged_and_moves_a_scene_centric_one(
    space: ActionSpace,
) -> None:
    """The frame test of ``model.random_frame_shift``: plain attention reads no pose, so its
    rollouts (moved back) do not change; scene-centric attention reads absolute poses."""
    from drope_traj.nn.attention.plain import PlainAttention
    from drope_traj.nn.attention.scene_centric import SceneCentricAttention

    batch = synthetic_batch(space, dtype=torch.float64)
    for attention, invariant in ((PlainAttention, True), (SceneCentricAttention, False)):
        runs = [
            _frame_module(space, attention, s).simulate(batch, 2, seed=3) for s in (None, 500.0)
        ]
        same = torch.allclose(runs[0].state, runs[1].state, atol=1e-6)
        assert same == invariant, attention.__name__
