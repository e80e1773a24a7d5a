"""RPE's own claims: kNN == full when K >= N, kNN == full restricted to the neighbours, geometry,
and, inside the network, one relative-pose embedding per relation shared by its layers (QCNet).

The edge-list kernel is checked against :class:`PaddedRPEAttention`, the padded ``[B, Nq, K]``
implementation it replaced (issue 31), kept here as the reference: same parameters, same loss and
gradients, on batches with padding, radius cuts and a binding neighbour cap.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import pytest
import torch
from einops import rearrange
from torch import Tensor

from drope_traj.bench.model import scene_inputs
from drope_traj.core.geometry import wrap_angle
from drope_traj.nn.attention import RPEAttention
from drope_traj.nn.attention import rpe as rpe_module
from drope_traj.nn.attention.rpe import (
    FourierEmbedding,
    edge_blocks,
    nearest_keys,
    real_edges,
    relative_pose,
    segment_softmax,
)
from drope_traj.nn.network import Block, DRoPETraj
from tests.factories import PAPER_NET

# --- the reference: the padded implementation before issue 31 ----------------------------------


def gather_keys(x: Tensor, index: Tensor) -> Tensor:
    """Per-query gather: ``x [B, Nk, ...]`` with ``index [B, Nq, K]`` -> ``[B, Nq, K, ...]``."""
    batch = torch.arange(x.shape[0], device=x.device)[:, None, None]  # [B, 1, 1]
    return x[batch, index]  # [B, Nq, K, ...]


def padded_fourier(embed: FourierEmbedding, x: Tensor) -> Tensor:
    """``FourierEmbedding`` as it was computed: ``[..., I] -> [..., C]`` with einsums."""
    phase = 2.0 * math.pi * x[..., None] * embed.frequencies  # [..., I, F]
    feats = torch.cat((phase.cos(), phase.sin(), x[..., None]), dim=-1)  # [..., I, 2F+1]
    h = torch.einsum("...if,ifc->...ic", feats, embed.w1) + embed.b1  # [..., I, C]
    h = torch.relu(embed.norm1(h))  # [..., I, C]
    h = torch.einsum("...ic,icd->...d", h, embed.w2) + embed.b2.sum(0)  # [..., C]
    return embed.out(h)  # [..., C]


@dataclass
class Neighbours:
    """Padded relation: ``K = Nk`` and ``index = None`` in full mode."""

    index: Tensor | None  # [B, Nq, K] long
    valid: Tensor  # [B, Nq, K] bool, False = a slot without an allowed key
    pose: Tensor  # [B, Nq, K, 3]
    embedding: Tensor | None  # [B, Nq, K, C] r_ij (not normalised), or None


class PaddedRPEAttention(RPEAttention):
    """RPE as it was: every ``[B, Nq, K]`` neighbour slot of every query, padded or not, is
    embedded and scored (``LayerNorm`` of ``r`` and ``W_k`` / ``W_v`` applied per slot). Same
    parameters as :class:`RPEAttention`; ignores ``query_mask`` in the kernel."""

    def relate(self, pose_q, pose_kv, mask, query_mask):
        enc = self.relation
        b, nq, nk = pose_q.shape[0], pose_q.shape[1], pose_kv.shape[1]
        if mask is None:
            allowed = torch.ones(1, 1, 1, dtype=torch.bool, device=pose_q.device)
        else:
            allowed = mask[:, 0]  # [B|1, Nq|1, Nk]
        if enc.k_neighbours is None:
            index, valid, pose_sel = None, allowed.expand(b, nq, nk), pose_kv[:, None]
        else:
            index, valid = nearest_keys(
                pose_q[..., :2], pose_kv[..., :2], allowed, min(enc.k_neighbours, nk)
            )
            pose_sel = gather_keys(pose_kv, index)  # [B, Nq, K, 3]
        rel = relative_pose(pose_q[:, :, None], pose_sel)  # [B, Nq, K, 3]
        embedding = None
        if enc.embed is not None:
            embedding = padded_fourier(enc.embed, rel.to(enc.embed.frequencies.dtype))
        return Neighbours(index, valid, rel, embedding)  # embedding: [B, Nq, K, C]

    def attend(self, q, k, v, pose_q, pose_kv, mask, relation=None):
        h, d = q.shape[1], q.shape[3]
        nb = self.relate(pose_q, pose_kv, mask, None) if relation is None else relation
        k = rearrange(k, "b h n d -> b n h d")  # [B, Nk, H, D]
        v = rearrange(v, "b h n d -> b n h d")  # [B, Nk, H, D]
        if nb.index is None:
            k_sel, v_sel = k[:, None], v[:, None]  # [B, 1, Nk, H, D]
        else:
            k_sel, v_sel = gather_keys(k, nb.index), gather_keys(v, nb.index)  # [B, Nq, K, H, D]
        if nb.embedding is None:
            r = padded_fourier(self.relative_embed, nb.pose.to(q.dtype))  # [B, Nq, K, C]
        else:
            r = self.norm_r(nb.embedding)  # [B, Nq, K, C]
        k_r = rearrange(self.to_k_r(r), "b q k (h d) -> b q k h d", h=h)  # [B, Nq, K, H, D]
        v_r = rearrange(self.to_v_r(r), "b q k (h d) -> b q k h d", h=h)  # [B, Nq, K, H, D]
        scores = torch.einsum("bhqd,bqkhd->bhqk", q, k_sel + k_r) / math.sqrt(d)  # [B, H, Nq, K]
        scores = scores.masked_fill(~nb.valid[:, None], -math.inf)  # [B, H, Nq, K]
        row_ok = nb.valid.any(-1)[:, None, :, None]  # [B, 1, Nq, 1]
        attn = torch.softmax(scores.masked_fill(~row_ok, 0.0), dim=-1) * row_ok  # [B, H, Nq, K]
        attn = self.attn_drop(attn)  # [B, H, Nq, K]
        return torch.einsum("bhqk,bqkhd->bhqd", attn, v_sel + v_r)  # [B, H, Nq, D]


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
        DRoPETraj(
            attention=attention,
            num_actions=9,
            dim=32,
            num_heads=4,
            num_layers=num_layers,
            **PAPER_NET,
        )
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
    caches = net.empty_caches()
    pieces = [net.decode(agents.steps(0, 2), map_ctx, caches)]
    pieces += [net.decode(agents.steps(t, t + 1), map_ctx, caches) for t in range(2, 5)]
    torch.testing.assert_close(torch.cat(pieces, dim=2), full, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("max_edges", [1, 3, 4, 7, 100])
def test_edge_blocks_partition_edges_into_whole_queries(max_edges):
    query = torch.tensor([0, 0, 0, 2, 2, 3, 5, 5, 5, 5, 6])  # queries 1 and 4 have no edges
    blocks = edge_blocks(query, 8, max_edges)
    assert blocks[0][0] == 0 and blocks[0][2] == 0 and blocks[-1][3] == query.numel()
    for (q0, q1, e0, e1), nxt in zip(blocks, [*blocks[1:], None], strict=True):
        assert ((query[e0:e1] >= q0) & (query[e0:e1] < q1)).all()  # a block owns its queries
        assert e1 - e0 <= max_edges or len(set(query[e0:e1].tolist())) == 1  # one big query
        if nxt is not None:
            assert (nxt[0], nxt[2]) == (q1, e1)  # contiguous: no edge lost or repeated


@pytest.mark.parametrize("share_embedding", [True, False])
def test_blocked_inference_equals_one_block(monkeypatch, share_embedding):
    """Without gradients RPE embeds and attends in edge blocks (bounded rollout memory); the
    output is the one-block kernel's, in full decoding and with the rollout's KV cache."""
    net, (agents, maps) = rpe_net(share_embedding), net_inputs(agents=9, map_tokens=13, steps=4)
    with torch.no_grad():
        whole = net.decode(agents, net.encode_map(maps))  # [B, A, T, V]
        monkeypatch.setattr(rpe_module, "_EDGE_BLOCK", 7)
        blocked = net.decode(agents, net.encode_map(maps))
        caches, map_ctx = net.empty_caches(), net.encode_map(maps)
        steps = [net.decode(agents.steps(t, t + 1), map_ctx, caches) for t in range(4)]
    torch.testing.assert_close(blocked, whole, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(torch.cat(steps, dim=2), whole, rtol=1e-10, atol=1e-10)


# --- the edge-list kernel against the padded reference -----------------------------------------


def test_segment_softmax_matches_padded_softmax():
    g = torch.Generator().manual_seed(5)
    scores = torch.randn(3, 4, 2, generator=g, dtype=torch.float64)  # [Q, K, H]
    keep = torch.rand(3, 4, generator=g) > 0.3
    keep[1] = False  # a query without edges
    qi, kj = keep.nonzero(as_tuple=True)
    out = segment_softmax(scores[qi, kj], qi, 3)  # [E, H]
    padded = torch.softmax(scores.masked_fill(~keep[..., None], -math.inf), dim=1)  # [Q, K, H]
    torch.testing.assert_close(out, padded[qi, kj])


def test_real_edges_are_the_real_queries_allowed_nearest_keys():
    g = torch.Generator().manual_seed(6)
    xy_q, xy_k = torch.rand(2, 9, 2, generator=g) * 10, torch.rand(2, 7, 2, generator=g) * 10
    allowed = torch.rand(2, 9, 7, generator=g) > 0.4
    query_mask = torch.rand(2, 9, generator=g) > 0.3
    query, key = real_edges(xy_q, xy_k, allowed, query_mask, 3)
    index, valid = nearest_keys(xy_q, xy_k, allowed, 3)
    expected = set()
    for b, i, s in (valid & query_mask[..., None]).nonzero().tolist():
        expected.add((b * 9 + i, b * 7 + int(index[b, i, s])))
    assert set(zip(query.tolist(), key.tolist(), strict=True)) == expected
    assert len(expected) == query.numel() and bool((query[1:] >= query[:-1]).all())
    full_q, full_k = real_edges(xy_q, xy_k, allowed, query_mask, None)
    assert full_q.numel() == int((allowed & query_mask[..., None]).sum())


def twin(cls_args: dict, dtype: torch.dtype = torch.float64) -> tuple[RPEAttention, RPEAttention]:
    """The edge-list RPE and the padded reference with the same seeded parameters."""
    torch.manual_seed(0)
    new = RPEAttention(dim=32, num_heads=4, **cls_args).to(dtype)
    ref = PaddedRPEAttention(dim=32, num_heads=4, **cls_args).to(dtype)
    ref.load_state_dict(new.state_dict())
    return new.eval(), ref.eval()


@pytest.mark.parametrize("k_neighbours", [3, None])
@pytest.mark.parametrize("share_embedding", [True, False])
@pytest.mark.parametrize("causal", [False, True])
def test_edge_list_equals_padded_reference(k_neighbours, share_embedding, causal):
    new, ref = twin(
        {"k_neighbours": k_neighbours, "num_frequencies": 8, "share_embedding": share_embedding}
    )
    x, pose = scene(2, 10)
    kpm = torch.ones(2, 10, dtype=torch.bool)
    kpm[0, 7:] = False
    kpm[1, ::4] = False
    radius = torch.cdist(pose[..., :2], pose[..., :2]) < 30.0  # [B, N, N]
    out = new(x, x, pose, pose, key_padding_mask=kpm, causal=causal, attn_mask=radius)
    expected = ref(x, x, pose, pose, key_padding_mask=kpm, causal=causal, attn_mask=radius)
    torch.testing.assert_close(out, expected)
    # With query_mask the real rows are unchanged and the padded ones are zero (no edges).
    masked = new(x, x, pose, pose, kpm, causal, radius, query_mask=kpm)
    torch.testing.assert_close(masked[kpm], expected[kpm])
    torch.testing.assert_close(masked[~kpm], new.out_proj.bias.expand(int((~kpm).sum()), -1))


def padded_batch(dtype: torch.dtype = torch.float64, agents: int = 12, map_tokens: int = 24):
    """Two scenes of a batch: padded agents (one that appears late, one slot empty), padded map
    segments, agents and map spread so that the radii cut and a cap of 5 neighbours binds."""

    def one(seed: int):
        return scene_inputs(agents, map_tokens, num_actions=9, steps=4, seed=seed)

    (a0, m0), (a1, m1) = one(4), one(5)

    def cat(x, y):
        x = torch.cat((x, y))
        return x.to(dtype) if x.is_floating_point() else x

    a = type(a0)(
        **{f.name: cat(getattr(a0, f.name), getattr(a1, f.name)) for f in dataclasses.fields(a0)}
    )
    m = type(m0)(
        **{f.name: cat(getattr(m0, f.name), getattr(m1, f.name)) for f in dataclasses.fields(m0)}
    )
    a.valid[0, -1, :2] = False  # appears late
    a.valid[1, -3:] = False  # padded agent slots
    a.pos[1, -3:] = 0.0
    m.mask[1, -7:] = False  # padded map slots
    m.pos[1, -7:] = 0.0
    return a, m


def twin_nets(dtype: torch.dtype, share_embedding: bool = True) -> tuple[DRoPETraj, DRoPETraj]:
    def net(cls):
        attention = functools.partial(
            cls, k_neighbours=5, num_frequencies=8, share_embedding=share_embedding
        )
        torch.manual_seed(0)
        return DRoPETraj(
            attention=attention,
            num_actions=9,
            dim=32,
            num_heads=4,
            num_layers=2,
            a2a_radius=20.0,
            a2m_radius=15.0,
            m2m_radius=20.0,
            map_anchor=False,
        ).to(dtype)

    new, ref = net(RPEAttention), net(PaddedRPEAttention)
    ref.load_state_dict(new.state_dict())
    return new.train(), ref.train()


def loss_and_grads(net: DRoPETraj, agents, maps) -> tuple[Tensor, dict[str, Tensor]]:
    """Cross-entropy of seeded labels on the real agent tokens (as the training loss selects)."""
    net.zero_grad(set_to_none=True)
    logits = net(agents, maps, select=agents.valid)  # [N, V]
    labels = torch.randint(0, 9, (logits.shape[0],), generator=torch.Generator().manual_seed(3))
    loss = torch.nn.functional.cross_entropy(logits, labels)
    loss.backward()
    return loss.detach(), {n: p.grad for n, p in net.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("share_embedding", [True, False])
def test_network_loss_and_gradients_equal_padded_reference(dtype, share_embedding):
    """Issue 31's parity: loss within 1e-6, every parameter's gradient within 1e-4 relative."""
    agents, maps = padded_batch(dtype)
    new, ref = twin_nets(dtype, share_embedding)
    loss, grads = loss_and_grads(new, agents, maps)
    ref_loss, ref_grads = loss_and_grads(ref, agents, maps)
    assert abs(float(loss - ref_loss)) <= 1e-6
    assert grads.keys() == ref_grads.keys()
    flat, ref_flat = (torch.cat([g[n].flatten() for n in grads]) for g in (grads, ref_grads))
    assert float((flat - ref_flat).norm() / ref_flat.norm()) <= 1e-4
    tiny = 1e-6 * ref_flat.norm()
    for name, grad in grads.items():
        ref_grad = ref_grads[name]
        if ref_grad.norm() < tiny:
            # Zero in exact arithmetic (the key bias: a softmax ignores a shift shared by a
            # query's keys), rounding noise in both.
            assert grad.norm() < tiny, name
        else:
            assert float((grad - ref_grad).norm() / ref_grad.norm()) <= 1e-4, name


def test_the_parity_batch_has_padding_radius_cuts_and_a_binding_cap(monkeypatch):
    """The batch above exercises what the edge list skips: padded queries, out-of-radius keys and
    neighbours beyond K; the network embeds only the real edges."""
    agents, maps = padded_batch()
    new, _ = twin_nets(torch.float64)
    sizes = []
    real_embed = FourierEmbedding.forward

    def embed(self, x):
        sizes.append(x.shape[:-1].numel())
        return real_embed(self, x)

    monkeypatch.setattr(FourierEmbedding, "forward", embed)
    new(agents, maps)
    b, a, t = agents.valid.shape
    m = maps.mask.shape[1]
    pad_m2m, pad_a2a, pad_a2m = b * m * 5, b * t * a * 5, b * a * t * 5  # padded slots, K = 5
    assert len(sizes) == 3 and sizes[0] < pad_m2m and sizes[1] < pad_a2a and sizes[2] < pad_a2m
    assert not agents.valid.all() and not maps.mask.all()
    radius = torch.cdist(maps.pos, maps.pos) < 20.0  # [B, M, M]
    assert not radius[maps.mask].all()  # the m2m radius cuts
    reach = (radius & maps.mask[:, None]).sum(-1)[maps.mask]  # [real M]
    assert (reach > 5).any()  # the cap of 5 binds


def test_fourier_embedding_equals_its_einsum_form_with_gradients():
    torch.manual_seed(0)
    embed = FourierEmbedding(3, 16, 8).double()
    x = (torch.randn(5, 4, 3, dtype=torch.float64) * 3).requires_grad_(True)
    out = embed(x)
    torch.testing.assert_close(out, padded_fourier(embed, x))
    assert torch.autograd.gradcheck(lambda x, *p: embed(x), (x, embed.frequencies))
    grads = torch.autograd.grad(out.square().sum(), [x, *embed.parameters()])
    ref = torch.autograd.grad(padded_fourier(embed, x).square().sum(), [x, *embed.parameters()])
    for g, r in zip(grads, ref, strict=True):
        torch.testing.assert_close(g, r)
