"""``PoseAttention``: the one interface every attention variant of DRoPE-Traj implements.

The base class owns what all variants share: the q/k/v/out projections, the masks, and the
``torch.nn.functional.scaled_dot_product_attention`` call. A variant overrides a few narrow
hooks, each the identity by default:

* ``embed_pose(x, pose)``: change tokens before projection (``scene_centric``);
* ``rotate_queries(q, pose_q)`` / ``rotate_keys(k, pose_kv)``: rotate ``[B, H, N, D]`` queries
  and keys by their own poses (rotary family; ``rotate`` does both and may share one table);
* ``transport_values(v, pose_kv)`` / ``transport_output(out, pose_q)``: move values into their
  keys' frames before SDPA and outputs back into their queries' frames after it (the rotary
  family's value transport);
* ``attend(q, k, v, pose_q, pose_kv, mask, relation)``: replace the kernel, the two transport
  hooks and SDPA together (``rpe``).

What a variant derives from the poses alone can be shared by every layer of one relation
(agent-agent, map-map, agent->map), as QCNet shares its relative-pose embeddings: the ``relate``
hook computes it (None by default), :meth:`PoseAttention.encode_relation` runs it once per forward
on the relation's first layer, ``share_relation`` lets the later layers read the first one's
parameters, and ``forward(..., relation=...)`` hands the result to each layer. Without a
``relation`` a layer relates its own poses, so a standalone call is unchanged.

Keys and values depend on the key tokens and poses only, so cross-attention to tokens that do not
change (the map during a closed-loop rollout) projects them once with ``project_kv`` and passes the
resulting :class:`KeyValues` as ``x_kv`` at every step; the output is the same as passing the
tokens themselves.

Mask conventions (all boolean, **True = may attend**, as in SDPA):

* ``key_padding_mask [B, Nk]``: True marks a real key, False a padded one.
* ``attn_mask [B|1, Nq, Nk]``: extra per-pair permission, True = allowed.
* ``query_mask [B, Nq]``: True marks a query whose output is read; False a padded one, whose
  output row is zero. A variant may skip the work of padded queries (RPE embeds and scores only
  the pairs of real queries); for the others it only zeroes those rows. The network marks the
  tokens that no real token ever reads (padded agents, padded map segments of a scene that has
  some), so the outputs of real tokens do not change.
* ``causal``: queries are the **last** ``Nq`` of the ``Nk`` key positions, so query ``i`` may see
  keys ``j <= i + (Nk - Nq)`` (bottom-right alignment). With ``Nq == Nk`` this is the usual lower
  triangle; with ``Nq < Nk`` it is what incremental decoding with a KV cache needs: the cache holds
  the ``Nk - Nq`` earlier steps and the new queries come after them. (SDPA's own ``is_causal`` is
  top-left aligned, hence the explicit mask.)

A query that may attend to no key at all (every key padded, or masked away) gets an all-zero
output and zero gradients instead of NaN.

Poses of padded tokens must still be finite (zeros are fine): a NaN pose would make that key's
rotated features NaN, and SDPA multiplies even masked values by their zero weight. The rotary
variants treat poses as data (no gradient flows back to them); the others are differentiable in
the pose.

Reference: the interface is ZikangZhou/QCNet ``layers/attention_layer.py`` turned inside out; the
kernel follows karpathy/nanoGPT ``CausalSelfAttention``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import Tensor, nn

__all__ = ["KeyValues", "PoseAttention", "build_attention_mask", "causal_mask", "sdpa"]


@dataclass
class KeyValues:
    """Keys (already rotated where the variant rotates) and values of one key set, with poses.

    Made by :meth:`PoseAttention.project_kv`; valid only for the module that made it.
    """

    k: Tensor  # [B, H, Nk, D]
    v: Tensor  # [B, H, Nk, D]
    pose: Tensor  # [B, Nk, 3]


def causal_mask(num_queries: int, num_keys: int, device: torch.device | None = None) -> Tensor:
    """Bottom-right aligned causal mask: queries are the last ``num_queries`` key positions.

    Returns:
        bool ``[Nq, Nk]``, True where query ``i`` may see key ``j`` (``j <= i + Nk - Nq``).
    """
    if num_queries > num_keys:
        raise ValueError(
            f"causal attention needs num_queries <= num_keys, but got {num_queries} > {num_keys}"
        )
    offset = num_keys - num_queries
    rows = torch.arange(num_queries, device=device)[:, None]  # [Nq, 1]
    cols = torch.arange(num_keys, device=device)[None, :]  # [1, Nk]
    return cols <= rows + offset  # [Nq, Nk]


def build_attention_mask(
    key_padding_mask: Tensor | None,
    causal: bool,
    attn_mask: Tensor | None,
    num_queries: int,
    num_keys: int,
    device: torch.device,
) -> Tensor | None:
    """Combine the three mask sources into one boolean mask broadcastable to ``[B, H, Nq, Nk]``.

    Only key padding keeps the mask at ``[B, 1, 1, Nk]`` (O(N) memory); causal or pairwise masks
    need ``[B|1, 1, Nq, Nk]`` booleans.

    Returns:
        bool mask (True = may attend), or None when nothing is masked.
    """
    mask: Tensor | None = None
    if key_padding_mask is not None:
        if key_padding_mask.dtype != torch.bool:
            raise TypeError(f"key_padding_mask must be bool, got {key_padding_mask.dtype}")
        mask = key_padding_mask[:, None, None, :]  # [B, 1, 1, Nk]
    if attn_mask is not None:
        if attn_mask.dtype != torch.bool:
            raise TypeError(f"attn_mask must be bool (True = allowed), got {attn_mask.dtype}")
        pair = attn_mask[:, None]  # [B|1, 1, Nq, Nk]
        mask = pair if mask is None else mask & pair
    if causal:
        tri = causal_mask(num_queries, num_keys, device)[None, None]  # [1, 1, Nq, Nk]
        mask = tri if mask is None else mask & tri
    return mask


class PoseAttention(nn.Module):
    """Multi-head attention whose queries and keys carry a pose ``(x, y, heading)``.

    Subclasses declare what they claim (checked by
    ``tests/nn/attention/test_attention_contract.py``): ``translation_invariant`` (output
    unchanged when all positions shift by one vector), ``heading_periodic`` (unchanged when any
    heading moves by a multiple of 2*pi) and ``memory`` (how activation memory grows with the
    token count).

    Args:
        dim: token width ``C``; supplied by the network.
        num_heads: number of heads ``H``; must divide ``dim``; supplied by the network.
        dropout: attention-probability dropout during training.
        bias: whether the projections have a bias.

    Shapes:
        forward: ``x_q [B, Nq, C]``, ``x_kv [B, Nk, C]`` (or a :class:`KeyValues`, whose poses
        replace ``pose_kv``), ``pose_q [B, Nq, 3]``, ``pose_kv [B, Nk, 3]``,
        ``key_padding_mask [B, Nk]`` (True = real key), ``attn_mask [B|1, Nq, Nk]``
        (True = allowed), ``query_mask [B, Nq]`` (True = real query) -> ``[B, Nq, C]``.
    """

    translation_invariant: ClassVar[bool] = True
    heading_periodic: ClassVar[bool] = True
    memory: ClassVar[str] = "O(N)"

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0, bias: bool = True) -> None:
        super().__init__()
        if num_heads < 1 or dim % num_heads != 0:
            raise ValueError(
                f"Expected num_heads >= 1 dividing dim, but got dim={dim}, num_heads={num_heads}"
            )
        if (dim // num_heads) % 2 != 0:
            raise ValueError(
                f"Expected an even head dim, but got dim // num_heads = {dim // num_heads}"
            )
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"Expected 0 <= dropout < 1, but got {dropout}")
        self.dim = dim
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.dropout = dropout
        self.q_proj = nn.Linear(dim, dim, bias=bias)
        self.k_proj = nn.Linear(dim, dim, bias=bias)
        self.v_proj = nn.Linear(dim, dim, bias=bias)
        self.out_proj = nn.Linear(dim, dim, bias=bias)

    def forward(
        self,
        x_q: Tensor,
        x_kv: Tensor | KeyValues,
        pose_q: Tensor,
        pose_kv: Tensor | None = None,
        key_padding_mask: Tensor | None = None,
        causal: bool = False,
        attn_mask: Tensor | None = None,
        relation: object | None = None,
        query_mask: Tensor | None = None,
    ) -> Tensor:
        """Attend from ``x_q`` to ``x_kv``; see the class docstring for shapes and masks.

        ``relation`` is :meth:`encode_relation` of the same poses and masks (computed once and
        shared by the layers of a relation), or None to relate them here.
        """
        q = self.split_heads(self.q_proj(self.embed_pose(x_q, pose_q)))  # [B, H, Nq, D]
        if isinstance(x_kv, KeyValues):
            kv, q = x_kv, self.rotate_queries(q, pose_q)  # keys were rotated by project_kv
        else:
            if pose_kv is None:
                raise ValueError("pose_kv is required when x_kv holds tokens rather than KeyValues")
            x_kv = self.embed_pose(x_kv, pose_kv)  # [B, Nk, C]
            k, v = (
                self.split_heads(self.k_proj(x_kv)),
                self.split_heads(self.v_proj(x_kv)),
            )  # [B, H, Nk, D]
            q, k = self.rotate(q, k, pose_q, pose_kv)  # [B, H, Nq, D], [B, H, Nk, D]
            kv = KeyValues(k, v, pose_kv)
        nq, nk = q.shape[2], kv.k.shape[2]
        mask = build_attention_mask(key_padding_mask, causal, attn_mask, nq, nk, x_q.device)
        if relation is None:
            relation = self.relate(pose_q, kv.pose, mask, query_mask)
        out = self.attend(q, kv.k, kv.v, pose_q, kv.pose, mask, relation)  # [B, H, Nq, D]
        if query_mask is not None:
            out = out.masked_fill(~query_mask[:, None, :, None], 0.0)  # [B, H, Nq, D]
        return self.out_proj(rearrange(out, "b h n d -> b n (h d)"))  # [B, Nq, C]

    def project_kv(self, x_kv: Tensor, pose_kv: Tensor) -> KeyValues:
        """Keys and values of ``x_kv [B, Nk, C]`` at ``pose_kv [B, Nk, 3]`` (reuse as ``x_kv``)."""
        x_kv = self.embed_pose(x_kv, pose_kv)  # [B, Nk, C]
        k, v = (
            self.split_heads(self.k_proj(x_kv)),
            self.split_heads(self.v_proj(x_kv)),
        )  # [B, H, Nk, D]
        return KeyValues(self.rotate_keys(k, pose_kv), v, pose_kv)

    def encode_relation(
        self,
        pose_q: Tensor,
        pose_kv: Tensor,
        key_padding_mask: Tensor | None = None,
        causal: bool = False,
        attn_mask: Tensor | None = None,
        query_mask: Tensor | None = None,
    ) -> object | None:
        """What every layer of a relation shares about its poses (``relate``), once per forward.

        Takes the arguments of :meth:`forward` that do not depend on the tokens.
        """
        nq, nk = pose_q.shape[1], pose_kv.shape[1]
        mask = build_attention_mask(key_padding_mask, causal, attn_mask, nq, nk, pose_q.device)
        return self.relate(pose_q, pose_kv, mask, query_mask)

    def share_relation(self, owner: PoseAttention) -> None:
        """Hook: use ``owner``'s (the relation's first layer) parameters for ``relate``. No-op."""

    def relate(
        self, pose_q: Tensor, pose_kv: Tensor, mask: Tensor | None, query_mask: Tensor | None
    ) -> object | None:
        """Hook: what the layers of a relation share, from poses ``[B, Nq|Nk, 3]``, the mask and
        which queries are real (``query_mask [B, Nq]`` or None = all).

        None by default (nothing to share).
        """
        return None

    def split_heads(self, x: Tensor) -> Tensor:
        """``[B, N, H * D] -> [B, H, N, D]`` (a view)."""
        return rearrange(x, "b n (h d) -> b h n d", h=self.num_heads)

    def embed_pose(self, x: Tensor, pose: Tensor) -> Tensor:
        """Hook: change tokens ``[B, N, C]`` before projection. Identity by default."""
        return x

    def rotate_queries(self, q: Tensor, pose_q: Tensor) -> Tensor:
        """Hook: rotate queries ``[B, H, Nq, D]`` by their poses. Identity by default."""
        return q

    def rotate_keys(self, k: Tensor, pose_kv: Tensor) -> Tensor:
        """Hook: rotate keys ``[B, H, Nk, D]`` by their poses. Identity by default."""
        return k

    def rotate(
        self, q: Tensor, k: Tensor, pose_q: Tensor, pose_kv: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Rotate queries and keys (``rotate_queries`` then ``rotate_keys``)."""
        return self.rotate_queries(q, pose_q), self.rotate_keys(k, pose_kv)

    def attend(
        self,
        q: Tensor,
        k: Tensor,
        v: Tensor,
        pose_q: Tensor,
        pose_kv: Tensor,
        mask: Tensor | None,
        relation: object | None = None,
    ) -> Tensor:
        """Hook: the attention kernel. Default: fused SDPA, NaN-safe for rows with no key, between
        ``transport_values`` and ``transport_output``.

        Args:
            q: ``[B, H, Nq, D]``; k, v: ``[B, H, Nk, D]``.
            pose_q, pose_kv: poses (for the transport hooks; kernels like RPE need them too).
            mask: bool, broadcastable to ``[B, H, Nq, Nk]``, True = may attend; or None.
            relation: what ``relate`` gave for these poses (unused here).

        Returns:
            ``[B, H, Nq, D]``.
        """
        v = self.transport_values(v, pose_kv)  # [B, H, Nk, D]
        out = sdpa(q, k, v, mask, self.dropout_p)  # [B, H, Nq, D]
        return self.transport_output(out, pose_q)  # [B, H, Nq, D]

    def transport_values(self, v: Tensor, pose_kv: Tensor) -> Tensor:
        """Hook: move values ``[B, H, Nk, D]`` into their keys' frames. Identity by default."""
        return v

    def transport_output(self, out: Tensor, pose_q: Tensor) -> Tensor:
        """Hook: move outputs ``[B, H, Nq, D]`` back into their queries' frames. Identity by
        default."""
        return out

    @property
    def dropout_p(self) -> float:
        """Attention-probability dropout of this call (none in eval mode)."""
        return self.dropout if self.training else 0.0


def sdpa(q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None, dropout_p: float) -> Tensor:
    """``F.scaled_dot_product_attention`` with rows that see no key returning zeros.

    Some SDPA backends return NaN for a fully masked row; such rows are opened to every key (so
    the kernel stays finite) and their outputs are zeroed afterwards, which also zeroes their
    gradients.

    Shapes:
        q ``[B, H, Nq, D]``, k/v ``[B, H, Nk, D]``, mask broadcastable to ``[B, H, Nq, Nk]``
        -> ``[B, H, Nq, D]``.
    """
    if mask is None:
        return F.scaled_dot_product_attention(q, k, v, dropout_p=dropout_p)
    row_ok = mask.any(dim=-1, keepdim=True)  # [B|1, 1, Nq|1, 1]
    safe = mask | ~row_ok  # same shape as mask
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=safe, dropout_p=dropout_p)
    # out: [B, H, Nq, D]
    return out.masked_fill(~row_ok, 0.0)  # [B, H, Nq, D]
