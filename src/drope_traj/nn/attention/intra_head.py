"""Intra-head DRoPE-RoPE attention: every head splits its pairs into a RoPE and a DRoPE part.

Scores add over pairs, so each head's score is a position term plus a heading term (Zhao et al.
2025, Sec. 4). The split is ``rope_fraction`` of the pairs for position (first pairs), the rest for
heading; one table is shared by all heads.
"""

from __future__ import annotations

import torch
from torch import Tensor

from drope_traj.nn.attention.rotary_attention import RotaryAttention
from drope_traj.nn.rotary import heading_weights, position_weights

__all__ = ["IntraHeadAttention"]


class IntraHeadAttention(RotaryAttention):
    """Pairs ``[0, Pr)`` of each head turn by 2-D RoPE, pairs ``[Pr, P)`` by DRoPE.

    Args:
        dim: token width ``C`` (from the network).
        num_heads: heads ``H`` (from the network).
        rope_fraction: share of each head's pairs rotated by position; ``Pr = round(f * P)`` must
            be even (x and y halves) and leave at least one heading pair.
        min_wavelength: shortest RoPE wavelength in metres.
        max_wavelength: longest RoPE wavelength in metres.
        harmonics: DRoPE integer harmonics ``K`` (1 = the paper).
        value_transport: also rotate values / outputs (see ``RotaryAttention``).
        dropout: attention-probability dropout.
        bias: projection bias.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        rope_fraction: float = 0.5,
        min_wavelength: float = 1.0,
        max_wavelength: float = 1000.0,
        harmonics: int = 1,
        value_transport: bool = False,
        dropout: float = 0.0,
        bias: bool = True,
    ) -> None:
        super().__init__(
            dim=dim,
            num_heads=num_heads,
            min_wavelength=min_wavelength,
            max_wavelength=max_wavelength,
            value_transport=value_transport,
            dropout=dropout,
            bias=bias,
        )
        rope_pairs = round(rope_fraction * self.num_pairs)
        if not 0 < rope_pairs < self.num_pairs or rope_pairs % 2 != 0:
            raise ValueError(
                f"rope_fraction={rope_fraction} gives {rope_pairs} of {self.num_pairs} pairs per "
                "head "
                "for position; need an even count strictly between 0 and the pair count"
            )
        if harmonics < 1:
            raise ValueError(f"Expected harmonics >= 1, but got {harmonics}")
        self.rope_fraction = rope_fraction
        self.rope_pairs = rope_pairs
        self.harmonics = harmonics

    def angle_weights(self) -> Tensor:
        """``[1, P, 3]``: position pairs first, heading pairs after, shared by every head."""
        position = position_weights(self.frequencies(self.rope_pairs // 2))  # [Pr, 3]
        heading = heading_weights(self.num_pairs - self.rope_pairs, self.harmonics)  # [P - Pr, 3]
        return torch.cat((position, heading))[None]  # [1, P, 3]
