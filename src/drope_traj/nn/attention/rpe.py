"""RPE attention (QCNet style): Fourier-embedded relative pose added to keys and values.

For each query ``i`` and key ``j`` the relative pose is (distance, direction of ``j`` seen from
``i``'s frame, heading of ``j`` relative to ``i``). A Fourier embedding with learnable frequencies
and an MLP turn it into ``r_ij [C]``; the score is ``q_i . (k_j + W_k r_ij)`` and the value
``v_j + W_v r_ij``. The kernel therefore needs one ``C``-wide tensor per *pair*: O(N^2) memory in
full mode. As in the paper, ``k_neighbours`` (default 50) limits each query to its K nearest
allowed keys, which makes it O(N.K). This is the only variant that leaves SDPA.

As QCNet builds it, ``r_ij`` belongs to the *relation* (agent-agent, map-map, agent->map), not to
a layer: the neighbours, the relative poses and their embedding are computed once per forward
(:class:`RelativePoseEncoder`, the ``relate`` hook) and every layer of the relation reads them
(``share_relation``: the network hands the first layer's encoder to the others). Each layer keeps
its own ``LayerNorm`` of ``r`` and its ``W_k`` / ``W_v`` (QCNet's ``attn_prenorm_r``, ``to_k_r``,
``to_v_r``). ``share_embedding=False`` is the earlier variant: one embedding per layer (the
neighbours are still found once per relation; they depend on the poses only).

Reference: ZikangZhou/QCNet ``layers/attention_layer.py`` (``to_k_r`` / ``to_v_r``),
``layers/fourier_embedding.py`` and ``modules/qcnet_agent_encoder.py`` (``r_a2a_emb`` etc.,
embedded once before the layer loop); Zhao et al. 2025 use it with 50 neighbours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from einops import rearrange
from torch import Tensor, nn

from drope_traj.kinematics import wrap_angle
from drope_traj.nn.attention.base import PoseAttention

__all__ = [
    "FourierEmbedding",
    "Neighbours",
    "RPEAttention",
    "RelativePoseEncoder",
    "nearest_keys",
    "relative_pose",
]

#: Entries of the [chunk, Nk] distance block scanned at once when picking neighbours.
_KNN_BLOCK = 1 << 22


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
        """Embed ``x [..., I]`` into ``[..., C]``."""
        phase = 2.0 * math.pi * x[..., None] * self.frequencies  # [..., I, F]
        feats = torch.cat((phase.cos(), phase.sin(), x[..., None]), dim=-1)  # [..., I, 2F+1]
        h = torch.einsum("...if,ifc->...ic", feats, self.w1) + self.b1  # [..., I, C]
        h = torch.relu(self.norm1(h))  # [..., I, C]
        h = torch.einsum("...ic,icd->...d", h, self.w2) + self.b2.sum(0)  # [..., C]
        return self.out(h)  # [..., C]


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


def gather_keys(x: Tensor, index: Tensor) -> Tensor:
    """Per-query gather: ``x [B, Nk, ...]`` with ``index [B, Nq, K]`` -> ``[B, Nq, K, ...]``."""
    batch = torch.arange(x.shape[0], device=x.device)[:, None, None]  # [B, 1, 1]
    return x[batch, index]  # [B, Nq, K, ...]


@dataclass
class Neighbours:
    """What RPE derives from one relation's poses, shared by the relation's layers.

    ``K = Nk`` and ``index = None`` in full mode (every key).
    """

    index: Tensor | None  # [B, Nq, K] long, which keys each query scores
    valid: Tensor  # [B, Nq, K] bool, False = a slot without an allowed key
    pose: Tensor  # [B, Nq, K, 3] relative pose of each key seen from its query
    embedding: Tensor | None  # [B, Nq, K, C] r_ij, or None when each layer embeds ``pose`` itself


class RelativePoseEncoder(nn.Module):
    """Neighbours, relative poses and (optionally) their Fourier embedding, for one relation.

    Args:
        dim: embedding width ``C``.
        k_neighbours: keys per query; ``None`` = every key.
        num_frequencies: learnable Fourier frequencies per input; ``None`` = no embedding here
            (the layers embed the relative poses themselves).
    """

    def __init__(self, dim: int, k_neighbours: int | None, num_frequencies: int | None) -> None:
        super().__init__()
        self.k_neighbours = k_neighbours
        self.embed = None if num_frequencies is None else FourierEmbedding(3, dim, num_frequencies)

    def forward(self, pose_q: Tensor, pose_kv: Tensor, mask: Tensor | None) -> Neighbours:
        """Shapes: pose_q ``[B, Nq, 3]``, pose_kv ``[B, Nk, 3]``, mask broadcastable to
        ``[B, 1, Nq, Nk]`` (True = may attend) or None."""
        b, nq, nk = pose_q.shape[0], pose_q.shape[1], pose_kv.shape[1]
        if mask is None:
            allowed = torch.ones(1, 1, 1, dtype=torch.bool, device=pose_q.device)  # [1, 1, 1]
        else:
            allowed = mask[:, 0]  # [B|1, Nq|1, Nk]
        if self.k_neighbours is None:
            index, valid, pose_sel = (
                None,
                allowed.expand(b, nq, nk),
                pose_kv[:, None],
            )  # [B, 1, Nk, 3]
        else:
            index, valid = nearest_keys(
                pose_q[..., :2], pose_kv[..., :2], allowed, min(self.k_neighbours, nk)
            )
            pose_sel = gather_keys(pose_kv, index)  # [B, Nq, K, 3]
        rel = relative_pose(pose_q[:, :, None], pose_sel)  # [B, Nq, K, 3]
        embedding = None
        if self.embed is not None:
            embedding = self.embed(rel.to(self.embed.frequencies.dtype))  # [B, Nq, K, C]
        return Neighbours(index, valid, rel, embedding)


class RPEAttention(PoseAttention):
    """Attention with QCNet-style relative-pose embeddings on keys and values.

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
            self.norm_r = nn.LayerNorm(dim)
        else:
            self.relation = RelativePoseEncoder(dim, k_neighbours, None)
            self.relative_embed = FourierEmbedding(3, dim, num_frequencies)
        self.to_k_r = nn.Linear(dim, dim, bias=False)
        self.to_v_r = nn.Linear(dim, dim, bias=False)
        self.attn_drop = nn.Dropout(self.dropout)

    def relate(self, pose_q: Tensor, pose_kv: Tensor, mask: Tensor | None) -> Neighbours:
        """Neighbours and relative-pose embedding of the relation (once per forward)."""
        return self.relation(pose_q, pose_kv, mask)

    def share_relation(self, owner: PoseAttention) -> None:
        """Read ``owner``'s relative-pose encoder (its parameters are tied, not copied)."""
        assert isinstance(owner, RPEAttention) and owner.share_embedding == self.share_embedding
        self.relation = owner.relation

    def attend(
        self,
        q: Tensor,
        k: Tensor,
        v: Tensor,
        pose_q: Tensor,
        pose_kv: Tensor,
        mask: Tensor | None,
        relation: Neighbours | None = None,
    ) -> Tensor:
        """Score each query against its neighbour keys plus their relative-pose embeddings.

        Shapes: q ``[B, H, Nq, D]``, k/v ``[B, H, Nk, D]``, mask broadcastable to
        ``[B, 1, Nq, Nk]`` -> ``[B, H, Nq, D]``.
        """
        h, d = q.shape[1], q.shape[3]
        nb = self.relate(pose_q, pose_kv, mask) if relation is None else relation  # direct calls
        k = rearrange(k, "b h n d -> b n h d")  # [B, Nk, H, D]
        v = rearrange(v, "b h n d -> b n h d")  # [B, Nk, H, D]
        if nb.index is None:
            k_sel, v_sel = k[:, None], v[:, None]  # [B, 1, Nk, H, D]
        else:
            k_sel, v_sel = gather_keys(k, nb.index), gather_keys(v, nb.index)  # [B, Nq, K, H, D]
        if nb.embedding is None:
            r = self.relative_embed(nb.pose.to(q.dtype))  # [B, Nq, K, C]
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
