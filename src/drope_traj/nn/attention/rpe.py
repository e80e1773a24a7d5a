"""RPE attention (QCNet style): Fourier-embedded relative pose added to keys and values.

For each query ``i`` and key ``j`` the relative pose is (distance, direction of ``j`` seen from
``i``'s frame, heading of ``j`` relative to ``i``). A Fourier embedding with learnable frequencies
and an MLP turn it into ``r_ij [C]``; the score is ``q_i . (k_j + W_k r_ij)`` and the value
``v_j + W_v r_ij``. The kernel therefore needs one ``C``-wide tensor per *pair*: O(N^2) memory in
full mode. As in the paper, ``k_neighbours`` (default 50) limits each query to its K nearest
allowed keys, which makes it O(N.K). This is the only variant that leaves SDPA.

Only **real edges** are computed: a real query (``query_mask``), an allowed key (key padding,
radius, causality) and, with ``k_neighbours``, one of its K nearest. They form a flat edge list
(:class:`Edges`, sorted by query) on which the embedding, the scores and a segment softmax run,
as QCNet's radius graph does; a padded ``[B, Nq, K]`` layout would embed and attend over every
slot (on a converge batch about a third of the slots are real edges). Each layer's ``LayerNorm``
of ``r`` is folded into its key / value weights: the relation normalises ``r`` once (no affine),
and ``W [LN(r)] = (W diag(gamma)) n + W beta`` gives the layer's key and value terms in one
matmul. Same function and parameters as the padded form (``tests/nn/attention/test_rpe.py`` keeps
that one as the reference). Without gradients (closed-loop rollouts) the embedding and the
kernel run over blocks of whole queries' edges (:func:`edge_blocks`), so a rollout's memory holds
one block's intermediates, not every edge's.

As QCNet builds it, ``r_ij`` belongs to the *relation* (agent-agent, map-map, agent->map), not to
a layer: the edges, the relative poses and their embedding are computed once per forward
(:class:`RelativePoseEncoder`, the ``relate`` hook) and every layer of the relation reads them
(``share_relation``: the network hands the first layer's encoder to the others). Each layer keeps
its own ``LayerNorm`` of ``r`` and its ``W_k`` / ``W_v`` (QCNet's ``attn_prenorm_r``, ``to_k_r``,
``to_v_r``). ``share_embedding=False`` is the earlier variant: one embedding per layer (the
edges are still found once per relation; they depend on the poses only).

Reference: ZikangZhou/QCNet ``layers/attention_layer.py`` (``to_k_r`` / ``to_v_r``),
``layers/fourier_embedding.py`` and ``modules/qcnet_agent_encoder.py`` (``r_a2a_emb`` etc.,
embedded once before the layer loop); Zhao et al. 2025 use it with 50 neighbours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import Tensor, nn

from drope_traj.core.geometry import wrap_angle
from drope_traj.nn.attention.base import PoseAttention

__all__ = [
    "Edges",
    "FourierEmbedding",
    "FourierFeatures",
    "RPEAttention",
    "RelativePoseEncoder",
    "nearest_keys",
    "real_edges",
    "relative_pose",
    "segment_softmax",
]

#: Entries of the [chunk, Nk] distance block scanned at once when picking neighbours.
_KNN_BLOCK = 1 << 22
#: Edges embedded and attended at once when no gradient is taken (closed-loop rollouts): every
#: per-edge intermediate (Fourier features ``[3, E, 2F+1]``, keys, values, scores) is then held
#: for one block only. A rollout of 8 scenes x 32 rollouts without radii has ~10^6 edges per
#: relation, and its per-edge intermediates (~5 kB each) passed 17 GB (issue 31).
_EDGE_BLOCK = 1 << 16


def edge_blocks(query: Tensor, num_queries: int, max_edges: int) -> list[tuple[int, int, int, int]]:
    """Split edges sorted by query into blocks of whole queries, about ``max_edges`` each.

    Returns ``(q0, q1, e0, e1)`` per block: queries ``[q0, q1)`` own exactly edges ``[e0, e1)``
    (a query's edges are never split, so each block's softmax is the full one). A single query
    with more than ``max_edges`` edges is a block of its own.
    """
    num_edges = query.numel()
    blocks, q0, e0 = [], 0, 0
    while e0 < num_edges:
        if e0 + max_edges >= num_edges:
            blocks.append((q0, num_queries, e0, num_edges))
            break
        first_out = int(query[e0 + max_edges])  # the query of the first edge past the block
        q1 = first_out if first_out > int(query[e0]) else first_out + 1  # whole queries only
        e1 = int(torch.searchsorted(query, q1))
        blocks.append((q0, q1, e0, e1))
        q0, e0 = q1, e1
    return blocks


def relative_pose(pose_q: Tensor, pose_k: Tensor) -> Tensor:
    """Relative pose of keys seen from queries: distance, direction, relative heading.

    The direction of a key at the query's own position is set to 0 (it is undefined), and the
    distance is computed so that its gradient stays finite there.

    Args:
        pose_q: ``[..., 3]`` query poses.
        pose_k: ``[..., 3]`` key poses, broadcastable against ``pose_q``.

    Returns:
        ``[..., 3]``: ``(|p_k - p_q|, wrap(atan2(dp) - theta_q), wrap(theta_k - theta_q))``.
    """
    delta = pose_k[..., :2] - pose_q[..., :2]  # [..., 2]
    sq = (delta * delta).sum(-1)  # [...]
    apart = sq > 1e-12  # [...]
    dist = torch.sqrt(torch.where(apart, sq, torch.ones_like(sq))) * apart  # [...]
    dx = torch.where(apart, delta[..., 0], torch.ones_like(sq))  # [...]
    dy = torch.where(apart, delta[..., 1], torch.zeros_like(sq))  # [...]
    direction = wrap_angle(torch.atan2(dy, dx) - pose_q[..., 2]) * apart  # [...]
    heading = wrap_angle(pose_k[..., 2] - pose_q[..., 2])  # [...]
    return torch.stack((dist, direction, heading), dim=-1)  # [..., 3]


class FourierFeatures(torch.autograd.Function):
    """``[cos 2 pi x f, sin 2 pi x f, x]`` of inputs ``x [I, E]`` and frequencies ``f [I, F]``
    -> ``[I, E, 2F+1]``, input-major so that the per-input matmuls need no transposed copy.

    Backward reads the cosines and sines back from the output (which the next matmul keeps for
    its own backward anyway) instead of saving the phases and recomputing them.
    """

    @staticmethod
    def forward(ctx: Any, x: Tensor, frequencies: Tensor) -> Tensor:
        phase = 2.0 * math.pi * x[..., None] * frequencies[:, None, :]  # [I, E, F]
        out = torch.cat((phase.cos(), phase.sin(), x[..., None]), dim=-1)  # [I, E, 2F+1]
        ctx.save_for_backward(x, frequencies, out)
        return out

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None]:
        x, frequencies, out = ctx.saved_tensors
        f = frequencies.shape[-1]
        cos, sin = out[..., :f], out[..., f : 2 * f]  # [I, E, F] each
        grad_phase = grad[..., f : 2 * f] * cos - grad[..., :f] * sin  # [I, E, F]
        grad_x = grad_f = None
        if ctx.needs_input_grad[0]:
            grad_x = 2.0 * math.pi * torch.einsum("ief,if->ie", grad_phase, frequencies)
            grad_x = grad_x + grad[..., -1]  # [I, E]
        if ctx.needs_input_grad[1]:
            grad_f = 2.0 * math.pi * torch.einsum("ief,ie->if", grad_phase, x)  # [I, F]
        return grad_x, grad_f


class FourierEmbedding(nn.Module):
    """QCNet's continuous-feature embedding: learnable Fourier features, one MLP per input, summed.

    Args:
        num_inputs: number of scalar inputs ``I``.
        dim: output width ``C``.
        num_frequencies: learnable frequencies per input ``F``.

    Shapes:
        ``[..., I] -> [..., C]``.
    """

    def __init__(self, num_inputs: int, dim: int, num_frequencies: int) -> None:
        super().__init__()
        width = 2 * num_frequencies + 1
        self.frequencies = nn.Parameter(torch.randn(num_inputs, num_frequencies))  # [I, F]
        # [I, 2F+1, C]
        self.w1 = nn.Parameter(torch.randn(num_inputs, width, dim) / math.sqrt(width))
        self.b1 = nn.Parameter(torch.zeros(num_inputs, dim))  # [I, C]
        self.norm1 = nn.LayerNorm(dim)
        self.w2 = nn.Parameter(torch.randn(num_inputs, dim, dim) / math.sqrt(dim))  # [I, C, C]
        self.b2 = nn.Parameter(torch.zeros(num_inputs, dim))  # [I, C]
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, x: Tensor) -> Tensor:
        """Embed ``x [..., I]`` into ``[..., C]``.

        Computed input-major (``[I, E, ...]``, E = the leading elements): one batched matmul for
        the first layer of every input and one accumulating matmul per input for the second, so
        nothing is transposed and copied on the way.
        """
        lead = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1]).t()  # [I, E]
        feats = FourierFeatures.apply(x, self.frequencies)  # [I, E, 2F+1]
        h = torch.baddbmm(self.b1[:, None, :], feats, self.w1)  # [I, E, C]
        h = torch.relu(self.norm1(h))  # [I, E, C]
        y = self.b2.sum(0).expand(h.shape[1], -1)  # [E, C]
        for h_i, w2_i in zip(h.unbind(0), self.w2.unbind(0), strict=True):
            y = torch.addmm(y, h_i, w2_i)  # [E, C]
        return self.out(y).reshape(*lead, -1)  # [..., C]


@torch.no_grad()
def nearest_keys(xy_q: Tensor, xy_k: Tensor, allowed: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """Indices of the ``k`` nearest allowed keys of each query, scanned in query blocks.

    The [Nq, Nk] distance matrix is never held whole: blocks of queries keep the scan's peak at
    about ``_KNN_BLOCK`` floats, and only ``[B, Nq, k]`` indices survive.

    Args:
        xy_q: ``[B, Nq, 2]``; xy_k: ``[B, Nk, 2]``.
        allowed: bool, broadcastable to ``[B, Nq, Nk]`` (True = may attend).
        k: neighbours per query, ``<= Nk``.

    Returns:
        ``(index [B, Nq, k] long, valid [B, Nq, k] bool)``; ``valid`` is False where fewer than
        ``k`` keys were allowed (those slots point at disallowed keys and must be masked).
    """
    b, nq, nk = xy_q.shape[0], xy_q.shape[1], xy_k.shape[1]
    allowed = allowed.expand(b, nq, nk)
    block = max(1, _KNN_BLOCK // max(nk, 1))
    indices, valids = [], []
    for start in range(0, nq, block):
        stop = min(nq, start + block)
        dist = torch.cdist(xy_q[:, start:stop].float(), xy_k.float())  # [B, q, Nk]
        dist = dist.masked_fill(~allowed[:, start:stop], math.inf)  # [B, q, Nk]
        top, idx = dist.topk(k, dim=-1, largest=False)  # [B, q, K]
        indices.append(idx)
        valids.append(torch.isfinite(top))
    return torch.cat(indices, dim=1), torch.cat(valids, dim=1)  # [B, Nq, K]


def real_edges(
    xy_q: Tensor, xy_k: Tensor, allowed: Tensor, query_mask: Tensor | None, k: int | None
) -> tuple[Tensor, Tensor]:
    """The real (query, key) pairs of a relation as flat indices, sorted by query.

    A pair is real when its query is (``query_mask``), its key is allowed for it (``allowed``:
    key padding, radius, causality) and, with ``k``, the key is one of the query's ``k`` nearest
    allowed keys (:func:`nearest_keys`, nearest first).

    Args:
        xy_q: ``[B, Nq, 2]``; xy_k: ``[B, Nk, 2]``.
        allowed: bool, broadcastable to ``[B, Nq, Nk]`` (True = may attend).
        query_mask: bool ``[B, Nq]`` (True = real query) or None (all real).
        k: keys per query, or None for every allowed key.

    Returns:
        ``(query [E], key [E])`` long: ``b * Nq + i`` and ``b * Nk + j``.
    """
    b, nq, nk = xy_q.shape[0], xy_q.shape[1], xy_k.shape[1]
    real_q = torch.ones(b, nq, 1, dtype=torch.bool, device=xy_q.device)  # [B, Nq, 1]
    if query_mask is not None:
        real_q = query_mask[..., None]  # [B, Nq, 1]
    if k is None:
        bi, qi, kj = (allowed & real_q).expand(b, nq, nk).nonzero(as_tuple=True)  # [E] each
    else:
        index, valid = nearest_keys(xy_q, xy_k, allowed, min(k, nk))  # [B, Nq, K]
        bi, qi, slot = (valid & real_q).nonzero(as_tuple=True)  # [E] each
        kj = index[bi, qi, slot]  # [E]
    return bi * nq + qi, bi * nk + kj  # [E], [E]


def segment_softmax(scores: Tensor, segment: Tensor, num_segments: int) -> Tensor:
    """Softmax of ``scores [E, H]`` over the edges of each segment (``segment [E]`` in
    ``[0, num_segments)``), per head. A segment without edges simply has no output.

    The per-segment maximum is subtracted for stability and carries no gradient (a softmax does
    not depend on it).
    """
    h = scores.shape[1]
    seg = segment[:, None].expand(-1, h)  # [E, H]
    top = scores.new_full((num_segments, h), -math.inf)  # [S, H]
    top = top.scatter_reduce(0, seg, scores.detach(), "amax", include_self=True)  # [S, H]
    exp = torch.exp(scores - top.index_select(0, segment))  # [E, H]
    total = exp.new_zeros(num_segments, h).index_add(0, segment, exp)  # [S, H]
    return exp / total.index_select(0, segment)  # [E, H]


@dataclass
class Edges:
    """What RPE derives from one relation's poses, shared by the relation's layers: its real
    edges, flat and sorted by query."""

    query: Tensor  # [E] long, b * Nq + i
    key: Tensor  # [E] long, b * Nk + j
    num_queries: int  # B * Nq, the segments of the softmax
    pose: Tensor  # [E, 3] relative pose of each key seen from its query
    embedding: Tensor | None  # [E, C] r_ij normalised (no affine), or None: layers embed pose


class RelativePoseEncoder(nn.Module):
    """Real edges, relative poses and (optionally) their normalised Fourier embedding, for one
    relation.

    Args:
        dim: embedding width ``C``.
        k_neighbours: keys per query; ``None`` = every key.
        num_frequencies: learnable Fourier frequencies per input; ``None`` = no embedding here
            (the layers embed the relative poses themselves).
    """

    #: ``eps`` of the normalisation of ``r``, shared by every layer's ``norm_r``.
    norm_eps: ClassVar[float] = 1e-5

    def __init__(self, dim: int, k_neighbours: int | None, num_frequencies: int | None) -> None:
        super().__init__()
        self.k_neighbours = k_neighbours
        self.embed = None if num_frequencies is None else FourierEmbedding(3, dim, num_frequencies)

    def forward(
        self, pose_q: Tensor, pose_kv: Tensor, mask: Tensor | None, query_mask: Tensor | None
    ) -> Edges:
        """Shapes: pose_q ``[B, Nq, 3]``, pose_kv ``[B, Nk, 3]``, mask broadcastable to
        ``[B, 1, Nq, Nk]`` (True = may attend) or None, query_mask ``[B, Nq]`` or None."""
        if mask is None:
            allowed = torch.ones(1, 1, 1, dtype=torch.bool, device=pose_q.device)  # [1, 1, 1]
        else:
            allowed = mask[:, 0]  # [B|1, Nq|1, Nk]
        query, key = real_edges(
            pose_q[..., :2], pose_kv[..., :2], allowed, query_mask, self.k_neighbours
        )  # [E], [E]
        rel = relative_pose(
            pose_q.flatten(0, 1).index_select(0, query), pose_kv.flatten(0, 1).index_select(0, key)
        )  # [E, 3]
        embedding = None
        if self.embed is not None:
            embedding = self._embed(rel.to(self.embed.frequencies.dtype))  # [E, C]
        return Edges(query, key, pose_q.shape[0] * pose_q.shape[1], rel, embedding)

    def _embed(self, rel: Tensor) -> Tensor:
        """Normalised embedding ``[E, C]`` of relative poses ``[E, 3]``; without gradients in
        blocks of :data:`_EDGE_BLOCK` edges (each row is embedded on its own, so the blocks give
        the same rows)."""

        def embed(x: Tensor) -> Tensor:
            r = self.embed(x)  # [e, C]
            return F.layer_norm(r, r.shape[-1:], eps=self.norm_eps)

        if torch.is_grad_enabled() or rel.shape[0] <= _EDGE_BLOCK:
            return embed(rel)  # [E, C]
        out = rel.new_empty(rel.shape[0], self.embed.b1.shape[-1])  # [E, C]
        for start in range(0, rel.shape[0], _EDGE_BLOCK):
            out[start : start + _EDGE_BLOCK] = embed(rel[start : start + _EDGE_BLOCK])
        return out


class RPEAttention(PoseAttention):
    """Attention with QCNet-style relative-pose embeddings on keys and values, over real edges.

    Args:
        k_neighbours: keys per query (nearest allowed ones by distance); ``None`` = every key
            (full mode, O(N^2) memory).
        num_frequencies: learnable Fourier frequencies per relative-pose input (QCNet: 64).
        share_embedding: embed each relation's relative poses once per forward, shared by all its
            layers (QCNet); False = one embedding per layer.
        **base: ``dim``, ``num_heads`` (from the network), ``dropout``, ``bias`` of
            :class:`PoseAttention`.
    """

    translation_invariant: ClassVar[bool] = True
    heading_periodic: ClassVar[bool] = True
    memory: ClassVar[str] = "O(N·K)"

    def __init__(
        self,
        k_neighbours: int | None = 50,
        num_frequencies: int = 64,
        share_embedding: bool = True,
        **base: Any,
    ) -> None:
        super().__init__(**base)
        dim = self.dim
        if k_neighbours is not None and k_neighbours < 1:
            raise ValueError(f"Expected k_neighbours >= 1 or None (full), but got {k_neighbours}")
        self.k_neighbours = k_neighbours
        self.share_embedding = share_embedding
        self.memory = "O(N²)" if k_neighbours is None else "O(N·K)"  # full mode is quadratic
        if share_embedding:
            self.relation = RelativePoseEncoder(dim, k_neighbours, num_frequencies)
            self.norm_r = nn.LayerNorm(dim, eps=RelativePoseEncoder.norm_eps)
        else:
            self.relation = RelativePoseEncoder(dim, k_neighbours, None)
            self.relative_embed = FourierEmbedding(3, dim, num_frequencies)
        self.to_k_r = nn.Linear(dim, dim, bias=False)
        self.to_v_r = nn.Linear(dim, dim, bias=False)
        self.attn_drop = nn.Dropout(self.dropout)

    def relate(
        self, pose_q: Tensor, pose_kv: Tensor, mask: Tensor | None, query_mask: Tensor | None
    ) -> Edges:
        """Real edges and relative-pose embedding of the relation (once per forward)."""
        return self.relation(pose_q, pose_kv, mask, query_mask)

    def share_relation(self, owner: PoseAttention) -> None:
        """Read ``owner``'s relative-pose encoder (its parameters are tied, not copied)."""
        assert isinstance(owner, RPEAttention) and owner.share_embedding == self.share_embedding
        self.relation = owner.relation

    def relative_kv(self, edges: Edges, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """This layer's key and value terms ``W_k r'``, ``W_v r'`` of every edge, ``[E, C]`` each,
        in one matmul: ``r' = LN(r)`` with the LayerNorm's scale and shift folded into the weights
        (shared embedding), or ``r' = r`` embedded by this layer."""
        weight = torch.cat((self.to_k_r.weight, self.to_v_r.weight))  # [2C, C]
        if edges.embedding is None:
            r, bias = self.relative_embed(edges.pose.to(dtype)), None  # [E, C]
        else:
            r = edges.embedding  # [E, C], normalised without affine
            bias = weight @ self.norm_r.bias  # [2C]
            weight = weight * self.norm_r.weight  # [2C, C]
        return F.linear(r, weight, bias).chunk(2, dim=-1)  # [E, C] each

    def attend(
        self,
        q: Tensor,
        k: Tensor,
        v: Tensor,
        pose_q: Tensor,
        pose_kv: Tensor,
        mask: Tensor | None,
        relation: Edges | None = None,
    ) -> Tensor:
        """Score each real edge's query against its key plus the relative-pose term, softmax over
        each query's edges, sum their values plus the relative-pose term.

        Shapes: q ``[B, H, Nq, D]``, k/v ``[B, H, Nk, D]``, mask broadcastable to
        ``[B, 1, Nq, Nk]`` -> ``[B, H, Nq, D]``.
        """
        b, h, nq, d = q.shape
        edges = self.relate(pose_q, pose_kv, mask, None) if relation is None else relation
        q = rearrange(q, "b h n d -> (b n) (h d)")  # [B*Nq, C]
        k = rearrange(k, "b h n d -> (b n) (h d)")  # [B*Nk, C]
        v = rearrange(v, "b h n d -> (b n) (h d)")  # [B*Nk, C]
        if torch.is_grad_enabled():
            blocks = [(0, edges.num_queries, 0, edges.query.numel())]
        else:  # whole queries per block: the same softmax and sums, a block's memory at a time
            blocks = edge_blocks(edges.query, edges.num_queries, _EDGE_BLOCK)
        if len(blocks) == 1:
            out = self._attend_edges(q, k, v, edges)  # [B*Nq, H, D]
        else:
            out = q.new_zeros(edges.num_queries, h, d)  # [B*Nq, H, D]
            for q0, q1, e0, e1 in blocks:
                part = _edge_slice(edges, q0, q1, e0, e1)
                out[q0:q1] = self._attend_edges(q[q0:q1], k, v, part)  # [q, H, D]
        return rearrange(out, "(b n) h d -> b h n d", b=b)  # [B, H, Nq, D]

    def _attend_edges(self, q: Tensor, k: Tensor, v: Tensor, edges: Edges) -> Tensor:
        """The kernel on one edge list: q ``[Nq, C]`` (the list's queries), k / v ``[Nk, C]``
        -> ``[Nq, H, D]``."""
        h = self.num_heads
        d = q.shape[-1] // h
        k_r, v_r = self.relative_kv(edges, q.dtype)  # [E, C] each
        keys = rearrange(k.index_select(0, edges.key) + k_r, "e (h d) -> e h d", h=h)  # [E, H, D]
        queries = rearrange(q.index_select(0, edges.query), "e (h d) -> e h d", h=h)  # [E, H, D]
        scores = (queries * keys).sum(-1) / math.sqrt(d)  # [E, H]
        attn = self.attn_drop(segment_softmax(scores, edges.query, edges.num_queries))  # [E, H]
        values = rearrange(v.index_select(0, edges.key) + v_r, "e (h d) -> e h d", h=h)  # [E, H, D]
        out = q.new_zeros(edges.num_queries, h, d)  # [Nq, H, D]
        return out.index_add(0, edges.query, attn[..., None] * values)  # [Nq, H, D]


def _edge_slice(edges: Edges, q0: int, q1: int, e0: int, e1: int) -> Edges:
    """Edges ``[e0, e1)``, owned by queries ``[q0, q1)``, as a list of their own (queries
    renumbered from 0)."""
    embedding = None if edges.embedding is None else edges.embedding[e0:e1]
    return Edges(edges.query[e0:e1] - q0, edges.key[e0:e1], q1 - q0, edges.pose[e0:e1], embedding)
