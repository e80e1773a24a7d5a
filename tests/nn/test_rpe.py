"""RPE's own claims: kNN == full when K >= N, kNN == full restricted to the neighbours, geometry,
and, inside the network, one relative-pose embedding per relation shared by its layers (QCNet)."""

from __future__ import annotations

import dataclasses
import functools
import math

import pytest
import torch

from drope_traj.bench.model import scene_inputs
from drope_traj.kinematics import wrap_angle
from drope_traj.nn.attention import RPEAttention
from drope_traj.nn.attention import rpe as rpe_module
from drope_traj.nn.attention.rpe import FourierEmbedding, nearest_keys, relative_pose
from drope_traj.nn.network import Block, DRoPETraj


def pair(k_neighbours: int) -> tuple[RPEAttention, RPEAttention]:
    torch.manual_seed(0)
    knn = RPEAttention(dim=32, num_heads=4, k_neighbours=k_neighbours, num_frequencies=8).double()
    full = RPEAttention(dim=32, num_heads=4, k_neighbours=None, num_frequencies=8).double()
    full.load_state_dict(knn.state_dict())
    return knn.eval(), full.eval()


def scene(b: int, n: int, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, n, 32, generator=g, dtype=torch.float64)
    pose = torch.cat(
        (
            torch.rand(b, n, 2, generator=g, dtype=torch.float64) * 50,
            torch.rand(b, n, 1, generator=g, dtype=torch.float64) * 6,
        ),
        -1,
    )
    return x, pose


@pytest.mark.parametrize("k_neighbours", [9, 50])
def test_knn_equals_full_when_k_covers_all_keys(k_neighbours):
    knn, full = pair(k_neighbours)
    x, pose = scene(2, 9)
    kpm = torch.ones(2, 9, dtype=torch.bool)
    kpm[1, 6:] = False
    for causal in (False, True):
        torch.testing.assert_close(
            knn(x, x, pose, pose, key_padding_mask=kpm, causal=causal),
            full(x, x, pose, pose, key_padding_mask=kpm, causal=causal),
        )


def test_knn_equals_full_restricted_to_the_nearest_keys():
    knn, full = pair(3)
    x, pose = scene(2, 10)
    kpm = torch.ones(2, 10, dtype=torch.bool)
    kpm[0, :4] = False
    dist = torch.cdist(pose[..., :2], pose[..., :2])  # [B, N, N]
    dist = dist.masked_fill(~kpm[:, None], math.inf)  # [B, N, N]
    order = dist.argsort(-1)[..., :3]  # [B, N, 3]
    neighbours = torch.zeros(2, 10, 10, dtype=torch.bool).scatter_(-1, order, True) & kpm[:, None]
    torch.testing.assert_close(
        knn(x, x, pose, pose, key_padding_mask=kpm),
        full(x, x, pose, pose, attn_mask=neighbours),
    )
    assert knn.memory == "O(N·K)" and full.memory == "O(N²)"


def test_nearest_keys_blocks_match_one_shot(monkeypatch):
    g = torch.Generator().manual_seed(2)
    xy_q, xy_k = torch.rand(2, 37, 2, generator=g), torch.rand(2, 23, 2, generator=g)
    allowed = torch.rand(2, 37, 23, generator=g) > 0.5
    one_shot = nearest_keys(xy_q, xy_k, allowed, 5)
    monkeypatch.setattr(rpe_module, "_KNN_BLOCK", 23 * 4)  # blocks of 4 queries
    blocked = nearest_keys(xy_q, xy_k, allowed, 5)
    torch.testing.assert_close(one_shot[0], blocked[0])
    torch.testing.assert_close(one_shot[1], blocked[1])
    assert torch.equal(one_shot[1], torch.gather(allowed, -1, one_shot[0]))


def test_relative_pose_in_query_frame():
    pose_q = torch.tensor([1.0, 1.0, math.pi / 2], dtype=torch.float64)
    pose_k = torch.tensor([1.0, 3.0, math.pi], dtype=torch.float64)
    # The key lies 2 m straight ahead of a query facing +y; its heading is +90 degrees relative.
    expected = torch.tensor([2.0, 0.0, math.pi / 2], dtype=torch.float64)
    torch.testing.assert_close(relative_pose(pose_q, pose_k), expected)
    same = relative_pose(pose_q, pose_q.clone())
    torch.testing.assert_close(same, torch.zeros(3, dtype=torch.float64))


def test_wrap_angle_range():
    angles = torch.linspace(-20, 20, 101, dtype=torch.float64)
    wrapped = wrap_angle(angles)
    assert (wrapped >= -math.pi).all() and (wrapped < math.pi).all()
    torch.testing.assert_close(torch.cos(wrapped), torch.cos(angles))


def test_rejects_bad_neighbour_count():
    with pytest.raises(ValueError, match="k_neighbours"):
        RPEAttention(dim=32, num_heads=4, k_neighbours=0)


# --- inside the network: one relative-pose embedding per relation, shared by its layers ---------


def rpe_net(share_embedding: bool = True, num_layers: int = 3) -> DRoPETraj:
    attention = functools.partial(
        RPEAttention, k_neighbours=5, num_frequencies=8, share_embedding=share_embedding
    )
    torch.manual_seed(0)
    return (
        DRoPETraj(attention=attention, num_actions=9, dim=32, num_heads=4, num_layers=num_layers)
        .double()
        .eval()
    )


def net_inputs(agents: int = 7, map_tokens: int = 11, steps: int = 4):
    a, m = scene_inputs(agents, map_tokens, num_actions=9, steps=steps, seed=4)

    def cast(x):
        return x.double() if x.is_floating_point() else x

    a = type(a)(**{f.name: cast(getattr(a, f.name)) for f in dataclasses.fields(a)})
    m = type(m)(**{f.name: cast(getattr(m, f.name)) for f in dataclasses.fields(m)})
    a.valid[0, -1, :2] = False  # an agent that appears late
    return a, m


@pytest.mark.parametrize("share_embedding", [True, False])
def test_network_finds_neighbours_once_per_relation(monkeypatch, share_embedding):
    """3 relations (map-map, agent-agent, agent->map): kNN 3 times per forward, not 3 x layers;
    the Fourier embedding 3 times when shared, once per layer and relation when not."""
    net, (agents, maps) = rpe_net(share_embedding), net_inputs()
    calls = {"knn": 0, "embed": 0}
    real_knn, real_embed = rpe_module.nearest_keys, FourierEmbedding.forward

    def knn(*args, **kwargs):
        calls["knn"] += 1
        return real_knn(*args, **kwargs)

    def embed(self, x):
        calls["embed"] += 1
        return real_embed(self, x)

    monkeypatch.setattr(rpe_module, "nearest_keys", knn)
    monkeypatch.setattr(FourierEmbedding, "forward", embed)
    net(agents, maps)
    assert calls == {"knn": 3, "embed": 3 if share_embedding else 3 * 3}
    embeddings = {id(m) for m in net.modules() if isinstance(m, FourierEmbedding)}
    assert len(embeddings) == (3 if share_embedding else 3 * 3)


def test_shared_relation_equals_each_layer_relating_itself(monkeypatch):
    """Computing the relation once and handing it to every layer is only a saving: with the
    layers' tied encoders relating their own poses the logits are the same."""
    net, (agents, maps) = rpe_net(), net_inputs()
    once = net(agents, maps)
    monkeypatch.setattr(Block, "map_relation", lambda self, pose, mask, pair_mask=None: None)
    monkeypatch.setattr(
        Block,
        "agent_relations",
        lambda self, pose, valid, ctx, pair_masks=(None, None): (None, None),
    )
    torch.testing.assert_close(net(agents, maps), once, rtol=0, atol=0)


def test_shared_parameters_are_counted_once_and_survive_a_checkpoint():
    shared, per_layer = rpe_net(True), rpe_net(False)
    embed = sum(p.numel() for p in FourierEmbedding(3, 32, 8).parameters())
    norm = 2 * 32
    assert per_layer.num_parameters - shared.num_parameters == 3 * (3 - 1) * embed - 3 * 3 * norm
    agents, maps = net_inputs()
    state = {k: v.clone() for k, v in shared.state_dict().items()}
    torch.manual_seed(1)
    fresh = rpe_net(True)
    for p in fresh.parameters():
        torch.nn.init.normal_(p)
    fresh.load_state_dict(state)
    torch.testing.assert_close(fresh(agents, maps), shared(agents, maps), rtol=0, atol=0)
    layers = [block.a2a_attn for block in fresh.blocks]
    assert all(layer.relation is layers[0].relation for layer in layers)


def test_rpe_network_cached_decoding_matches_full_sequence():
    net, (agents, maps) = rpe_net(), net_inputs(steps=5)
    map_ctx = net.encode_map(maps)
    full = net.decode(agents, map_ctx)  # [B, A, T, V]

    def window(t0, t1):
        fields = ("speed", "vel_local", "prev_action", "pos", "heading", "valid")
        return dataclasses.replace(agents, **{f: getattr(agents, f)[:, :, t0:t1] for f in fields})

    caches = net.empty_caches()
    pieces = [net.decode(window(0, 2), map_ctx, caches)]
    pieces += [net.decode(window(t, t + 1), map_ctx, caches) for t in range(2, 5)]
    torch.testing.assert_close(torch.cat(pieces, dim=2), full, rtol=1e-10, atol=1e-10)
