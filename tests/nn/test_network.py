"""DRoPE-Traj network: shapes, masking, translation invariance, cached decoding."""

from __future__ import annotations

import functools

import pytest
import torch

from drope_traj.core.layout import TOKEN_NUM_STEPS
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.inputs import agent_inputs, map_inputs
from drope_traj.nn.network import DRoPETraj
from tests.factories import PAPER_NET, synthetic_batch, tiny_net


def logits(net: DRoPETraj, batch: SceneBatch) -> torch.Tensor:
    return net(agent_inputs(batch, slice(0, TOKEN_NUM_STEPS - 1)), map_inputs(batch))


def test_logits_shape_and_finite(space: ActionSpace, batch: SceneBatch) -> None:
    out = logits(tiny_net(space), batch)
    assert out.shape == (2, 6, TOKEN_NUM_STEPS - 1, space.num_actions)
    assert torch.isfinite(out).all()


def test_gradients_are_finite_with_padding(space: ActionSpace, batch: SceneBatch) -> None:
    net = tiny_net(space).train()
    logits(net, batch).logsumexp(-1).sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name


ANCHORS = [
    {},
    {"map_anchor": True},
    {"map_anchor": True, "neighbour_anchor": True},
    {"map_anchor": True, "lane_error": True},
]


def test_lane_error_needs_the_map_anchor(space: ActionSpace) -> None:
    with pytest.raises(ValueError, match="lane_error=True needs map_anchor=True"):
        tiny_net(space, lane_error=True)
    assert tiny_net(space, map_anchor=True, lane_error=True).anchors["lane_error"] is True


@pytest.mark.parametrize("anchors", ANCHORS)
def test_translation_of_whole_scene_leaves_head_by_head_logits_unchanged(
    space: ActionSpace, anchors: dict
) -> None:
    batch = synthetic_batch(space, dtype=torch.float64)
    net = tiny_net(space, **anchors).double()
    shift = torch.tensor([1234.5, -987.25], dtype=torch.float64)
    moved = SceneBatch(
        **{**batch.__dict__, "agent_pos": batch.agent_pos + shift, "map_pos": batch.map_pos + shift}
    )
    torch.testing.assert_close(logits(net, moved), logits(net, batch), rtol=1e-9, atol=1e-9)


def test_translation_changes_scene_centric_logits(space: ActionSpace) -> None:
    """Control for the test above: a variant that reads absolute pose does move."""
    from drope_traj.nn.attention.scene_centric import SceneCentricAttention

    batch = synthetic_batch(space, dtype=torch.float64)
    torch.manual_seed(0)
    net = (
        DRoPETraj(
            attention=functools.partial(SceneCentricAttention),
            num_actions=space.num_actions,
            dim=32,
            num_heads=4,
            num_layers=2,
            **PAPER_NET,
        )
        .double()
        .eval()
    )
    shift = torch.tensor([50.0, -20.0], dtype=torch.float64)
    moved = SceneBatch(
        **{**batch.__dict__, "agent_pos": batch.agent_pos + shift, "map_pos": batch.map_pos + shift}
    )
    assert not torch.allclose(logits(net, moved), logits(net, batch), atol=1e-6)


def test_padded_agents_do_not_influence_real_ones(space: ActionSpace, batch: SceneBatch) -> None:
    net = tiny_net(space)
    changed = SceneBatch(
        **{
            **batch.__dict__,
            "agent_pos": batch.agent_pos.clone(),
            "agent_speed": batch.agent_speed.clone(),
        }
    )
    changed.agent_pos[-1, -1] += 7.0  # the padded agent of scene 1
    changed.agent_speed[-1, -1] += 3.0
    torch.testing.assert_close(logits(net, changed)[-1, :-1], logits(net, batch)[-1, :-1])


def test_future_tokens_do_not_influence_past_logits(space: ActionSpace, batch: SceneBatch) -> None:
    net = tiny_net(space)
    changed = SceneBatch(**{**batch.__dict__, "agent_speed": batch.agent_speed.clone()})
    changed.agent_speed[:, :, 10:] += 5.0
    torch.testing.assert_close(logits(net, changed)[:, :, :10], logits(net, batch)[:, :, :10])


@pytest.mark.parametrize("anchors", ANCHORS)
def test_incremental_decoding_with_kv_cache_matches_full_sequence(
    space: ActionSpace, anchors: dict
) -> None:
    batch = synthetic_batch(space, dtype=torch.float64)
    net = tiny_net(space, **anchors).double()
    agents = agent_inputs(batch, slice(0, TOKEN_NUM_STEPS - 1))
    map_ctx = net.encode_map(map_inputs(batch))
    full = net.decode(agents, map_ctx)  # [B, A, T, V]
    caches = net.empty_caches()
    pieces = [net.decode(agent_inputs(batch, slice(0, 3)), map_ctx, caches)]
    for t in range(3, TOKEN_NUM_STEPS - 1):
        pieces.append(net.decode(agent_inputs(batch, slice(t, t + 1)), map_ctx, caches))
    torch.testing.assert_close(torch.cat(pieces, dim=2), full, rtol=1e-10, atol=1e-10)


def test_cache_overflow_is_an_error(space: ActionSpace, batch: SceneBatch) -> None:
    net = tiny_net(space, max_steps=4)
    map_ctx = net.encode_map(map_inputs(batch))
    caches = net.empty_caches()
    net.decode(agent_inputs(batch, slice(0, 4)), map_ctx, caches)
    with pytest.raises(ValueError, match="KV cache holds 4 steps"):
        net.decode(agent_inputs(batch, slice(4, 5)), map_ctx, caches)


def test_parameter_count_at_paper_width(space: ActionSpace) -> None:
    net = tiny_net(space, dim=64, num_layers=4)
    assert net.num_parameters == sum(p.numel() for p in net.parameters())
    assert 500_000 < net.num_parameters < 5_000_000


RADII = dict(a2a_radius=40.0, a2m_radius=30.0, m2m_radius=40.0)


def test_radius_larger_than_the_scene_changes_nothing(
    space: ActionSpace, batch: SceneBatch
) -> None:
    dense = logits(tiny_net(space), batch)
    limited = logits(tiny_net(space, a2a_radius=1e6, a2m_radius=1e6, m2m_radius=1e6), batch)
    torch.testing.assert_close(limited, dense)


def test_map_token_beyond_the_radii_is_ignored(space: ActionSpace) -> None:
    """A map token farther than a2m_radius from every agent state and m2m_radius from every other
    map token cannot reach any logit, whatever it holds; without the radius it does."""
    batch = synthetic_batch(space)
    far = batch.agent_pos.abs().amax().item() + 500.0
    map_pos = batch.map_pos.clone()
    map_pos[:, 0] = torch.tensor([far, far])
    batch = SceneBatch(**{**batch.__dict__, "map_pos": map_pos})
    kind = batch.map_kind.clone()
    kind[:, 0] = (kind[:, 0] % 3) + 1  # a different kind, same place
    changed = SceneBatch(**{**batch.__dict__, "map_kind": kind})
    net = tiny_net(space, **RADII)
    torch.testing.assert_close(logits(net, changed), logits(net, batch))
    dense = tiny_net(space)
    assert not torch.allclose(logits(dense, changed), logits(dense, batch))


def test_agent_beyond_the_radius_does_not_influence_others(space: ActionSpace) -> None:
    batch = synthetic_batch(space)
    agent_pos = batch.agent_pos.clone()
    agent_pos[:, 1] += 1000.0  # agent 1 drives its own path, far from everybody at every step
    batch = SceneBatch(**{**batch.__dict__, "agent_pos": agent_pos})
    speed = batch.agent_speed.clone()
    speed[:, 1] += 3.0
    changed = SceneBatch(**{**batch.__dict__, "agent_speed": speed})
    net = tiny_net(space, **RADII)
    others = [i for i in range(batch.agent_pos.shape[1]) if i != 1]
    torch.testing.assert_close(logits(net, changed)[:, others], logits(net, batch)[:, others])
    assert not torch.allclose(logits(net, changed)[:, 1], logits(net, batch)[:, 1])


def test_radius_keeps_translation_invariance_and_cached_decoding(space: ActionSpace) -> None:
    batch = synthetic_batch(space, dtype=torch.float64)
    net = tiny_net(space, **RADII).double()
    shift = torch.tensor([1234.5, -987.25], dtype=torch.float64)
    moved = SceneBatch(
        **{**batch.__dict__, "agent_pos": batch.agent_pos + shift, "map_pos": batch.map_pos + shift}
    )
    full = logits(net, batch)
    torch.testing.assert_close(logits(net, moved), full, rtol=1e-9, atol=1e-9)
    map_ctx = net.encode_map(map_inputs(batch))
    caches = net.empty_caches()
    pieces = [net.decode(agent_inputs(batch, slice(0, 3)), map_ctx, caches)]
    for t in range(3, TOKEN_NUM_STEPS - 1):
        pieces.append(net.decode(agent_inputs(batch, slice(t, t + 1)), map_ctx, caches))
    torch.testing.assert_close(torch.cat(pieces, dim=2), full, rtol=1e-9, atol=1e-9)


def test_radius_must_be_positive(space: ActionSpace) -> None:
    with pytest.raises(ValueError, match="a2m_radius > 0"):
        tiny_net(space, a2m_radius=0.0)


def test_map_anchor_reads_the_lane_under_each_agent(space: ActionSpace) -> None:
    """With map-anchor features, moving one lane segment (the map tokens' attention cannot see
    this: its radius is tiny) changes the logits; without them it does not."""
    batch = synthetic_batch(space, dtype=torch.float64)
    batch.map_kind[:] = 1  # every token a lane
    moved_pos = batch.map_pos.clone()
    moved_pos[:, 0] += torch.tensor([3.0, -2.0], dtype=torch.float64)
    moved = SceneBatch(**{**batch.__dict__, "map_pos": moved_pos})
    for anchor in (False, True):
        net = tiny_net(space, map_anchor=anchor, a2m_radius=1e-3, m2m_radius=1e-3).double()
        same = torch.allclose(logits(net, moved), logits(net, batch), atol=1e-9)
        assert same != anchor


def test_neighbour_anchor_reads_the_agent_ahead(space: ActionSpace) -> None:
    """With neighbour features, moving one agent changes the others' logits even when
    agent-agent attention cannot see it (a tiny radius); without them it does not."""
    batch = synthetic_batch(space, dtype=torch.float64)
    moved_pos = batch.agent_pos.clone()
    moved_pos[:, 1] += torch.tensor([3.0, -2.0], dtype=torch.float64)
    moved = SceneBatch(**{**batch.__dict__, "agent_pos": moved_pos})
    others = torch.arange(batch.agent_pos.shape[1]) != 1
    for anchor in (False, True):
        net = tiny_net(space, neighbour_anchor=anchor, a2a_radius=1e-3).double()
        same = torch.allclose(
            logits(net, moved)[:, others], logits(net, batch)[:, others], atol=1e-9
        )
        assert same != anchor
