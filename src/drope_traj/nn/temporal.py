"""Causal temporal self-attention over each agent's own token sequence, with a KV cache.

The spatial attentions take their geometry from the configured variant (RoPE / DRoPE / RPE ...);
time is different: the only thing a token's past needs is *how many steps ago* each earlier token
was. A 1-D rotary embedding over the step index gives exactly that, since the score of a query at
step i and a key at step j depends on ``i - j`` only. It also makes incremental decoding trivial:
a key is rotated once by its absolute step when it enters the cache and never touched again, so a
rollout step costs one new query/key/value per agent instead of re-running the history
(:class:`KVCache`). We deliberately do not reuse the spatial variant with a pose ``(t, 0, 0)``:
under head-by-head the DRoPE heads would see heading 0 everywhere and carry no temporal signal.

Pair layout: split halves (channel ``i`` pairs with ``i + D/2``), the rotary-embedding-torch
convention of ``rotate_half``.

Shapes: N sequences (B * A agents), T new steps, L cached + new steps, H heads, D head dim.

References:
    Su et al., "RoFormer: Enhanced Transformer with Rotary Position Embedding", 2021.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn


def step_angles(steps: torch.Tensor, head_dim: int, base: float) -> torch.Tensor:
    """Rotation angle of every pair at every step: ``steps * base^(-2i/D)``.

    Args:
        steps: ``[T]`` step indices.
        head_dim: D, even.
        base: wavelength scale; the slowest pair turns by ``base^(-(D-2)/D)`` rad per step.

    Returns:
        ``[T, D/2]`` float32 angles (computed in fp32 whatever the autocast dtype).
    """
    assert head_dim % 2 == 0, "rotary head dim must be even"
    inv_freq = base ** (
        -torch.arange(0, head_dim, 2, device=steps.device, dtype=torch.float32) / head_dim
    )
    return steps.to(torch.float32)[:, None] * inv_freq[None, :]  # [T, D/2]


def rotate(x: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """Rotate split-half pairs of ``x`` by ``angles``.

    Shapes: x ``[N, H, T, D]``, angles ``[T, D/2]`` -> ``[N, H, T, D]``.
    """
    x1, x2 = x.chunk(2, dim=-1)  # [N, H, T, D/2] each
    cos, sin = angles.cos().to(x.dtype), angles.sin().to(x.dtype)  # [T, D/2]
    return torch.cat((x1 * cos - x2 * sin, x1 * sin + x2 * cos), dim=-1)  # [N, H, T, D]


@dataclass
class KVCache:
    """Rotated keys, values and validity of the steps seen so far, for one layer.

    Buffers are allocated on the first append (so they take the dtype autocast gives the keys)
    for ``max_steps`` steps, so that every later append is a slice write.
    """

    max_steps: int
    k: torch.Tensor | None = None  # [N, H, T_max, D]
    v: torch.Tensor | None = None  # [N, H, T_max, D]
    valid: torch.Tensor | None = None  # [N, T_max] bool
    length: int = 0

    def append(self, k: torch.Tensor, v: torch.Tensor, valid: torch.Tensor) -> None:
        """Write ``T`` new steps. Shapes: k, v ``[N, H, T, D]``; valid ``[N, T]``."""
        if self.k is None:
            n, h, _, d = k.shape
            self.k, self.v = (
                k.new_zeros(n, h, self.max_steps, d),
                v.new_zeros(n, h, self.max_steps, d),
            )
            self.valid = valid.new_zeros(n, self.max_steps)
        end = self.length + k.shape[2]
        if end > self.max_steps:
            raise ValueError(
                f"KV cache holds {self.max_steps} steps, cannot append up to step {end}"
            )
        self.k[:, :, self.length : end] = k
        self.v[:, :, self.length : end] = v
        self.valid[:, self.length : end] = valid
        self.length = end


class TemporalAttention(nn.Module):
    """Causal multi-head self-attention along time with 1-D rotary step encoding.

    Args:
        dim: token channels C.
        num_heads: H; ``dim`` must divide into H even head dims.
        rope_base: wavelength scale of :func:`step_angles`.
        dropout: attention-probability dropout (training only).
    """

    def __init__(
        self, dim: int, num_heads: int, rope_base: float = 100.0, dropout: float = 0.0
    ) -> None:
        super().__init__()
        if dim % num_heads or (dim // num_heads) % 2:
            raise ValueError(f"dim={dim} must split into num_heads={num_heads} even-sized heads")
        self.num_heads, self.head_dim, self.rope_base, self.dropout = (
            num_heads,
            dim // num_heads,
            rope_base,
            dropout,
        )
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(
        self, x: torch.Tensor, valid: torch.Tensor, cache: KVCache | None = None
    ) -> torch.Tensor:
        """Attend from the new steps to themselves and to every cached earlier step.

        Without a cache the sequence starts at step 0. With one, the new steps continue at
        ``cache.length`` and are appended to it, so calling this step by step gives the same
        result as one call over the whole sequence.

        Args:
            x: ``[N, T, C]`` new tokens.
            valid: ``[N, T]`` bool; invalid keys are ignored (a query always sees itself, so no
                row of the softmax is empty).
            cache: optional :class:`KVCache` to read and extend.

        Returns:
            ``[N, T, C]``.
        """
        start = cache.length if cache is not None else 0
        q, k, v = rearrange(
            self.qkv(x), "n t (s h d) -> s n h t d", s=3, h=self.num_heads
        )  # [N, H, T, D] each
        steps = torch.arange(start, start + x.shape[1], device=x.device)  # [T]
        angles = step_angles(steps, self.head_dim, self.rope_base)  # [T, D/2]
        q, k = rotate(q, angles), rotate(k, angles)
        if cache is not None:
            cache.append(k, v, valid)
            k, v, key_valid = (
                cache.k[:, :, : cache.length],
                cache.v[:, :, : cache.length],
                cache.valid[:, : cache.length],
            )
        else:
            key_valid = valid  # [N, L]
        key_steps = torch.arange(k.shape[2], device=x.device)  # [L]
        causal = key_steps[None, :] <= steps[:, None]  # [T, L]
        is_self = key_steps[None, :] == steps[:, None]  # [T, L]
        mask = causal & (key_valid[:, None, :] | is_self)  # [N, T, L]
        drop = self.dropout if self.training else 0.0
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask[:, None], dropout_p=drop
        )  # [N, H, T, D]
        return self.out(rearrange(y, "n h t d -> n t (h d)"))  # [N, T, C]
