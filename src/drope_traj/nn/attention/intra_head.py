"""Intra-head DRoPE-RoPE attention: every head splits its pairs into a RoPE and a DRoPE part.

Scores add over pairs, so each head's score is a position term plus a heading term (Zhao et al.
2025, Sec. 4). The split is ``rope_fraction`` of the pairs for position (first pairs), the rest for
heading.

A fair spectrum: a head here holds only ``Fr = rope_pairs / 2`` frequencies per axis, fewer than
the ``P / 2`` of a head-by-head position head. One table shared by every head would leave the
layer with ``Fr`` wavelengths per axis (2 at head width 16: {1 m, 1 km}, nothing at the 5-50 m of
interactions) where head-by-head has ``P / 2`` ({1, 10, 100, 1000} m). So the heads are dealt
distinct tables: ``G`` head groups (head ``h`` in group ``h mod G``) share one geometric ladder of
``G * Fr`` wavelengths, group ``g`` taking every ``G``-th rung from rung ``g`` (each head still
spans short to long). ``G`` is the smallest divisor of ``H`` with ``G * Fr >= P / 2``, so at the
default split the layer holds head-by-head's wavelengths, each in as many pairs per axis
(``tests/nn/attention/test_wavelengths.py`` prints and pins both).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from drope_traj.nn.attention.rotary_attention import RotaryAttention
from drope_traj.nn.rotary import heading_weights, position_weights

__all__ = ["IntraHeadAttention"]


class IntraHeadAttention(RotaryAttention):
    """Pairs ``[0, Pr)`` of each head turn by 2-D RoPE, pairs ``[Pr, P)`` by DRoPE.

    Args:
        rope_fraction: share of each head's pairs rotated by position; ``Pr = round(f * P)`` must
            be even (x and y halves) and leave at least one heading pair.
        **rotary: the options of :class:`RotaryAttention` and its base (``dim``, ``num_heads``,
            wavelengths, harmonics, value transport, dropout, bias).
    """

    def __init__(self, rope_fraction: float = 0.5, **rotary: Any) -> None:
        super().__init__(**rotary)
        rope_pairs = round(rope_fraction * self.num_pairs)
        if not 0 < rope_pairs < self.num_pairs or rope_pairs % 2 != 0:
            raise ValueError(
                f"rope_fraction={rope_fraction} gives {rope_pairs} of {self.num_pairs} pairs per "
                "head for position; need an even count strictly between 0 and the pair count"
            )
        self.rope_fraction = rope_fraction
        self.rope_pairs = rope_pairs
        self.frequency_groups = frequency_groups(
            self.num_heads, self.num_pairs // 2, rope_pairs // 2
        )

    def angle_weights(self) -> Tensor:
        """``[G, P, 3]``: per head group its rungs of the shared ladder (position pairs first), then
        the heading pairs."""
        groups = self.frequency_groups
        ladder = self.frequencies(groups * self.rope_pairs // 2)  # [G * Fr]
        heading = heading_weights(self.num_pairs - self.rope_pairs, self.harmonics)  # [P - Pr, 3]
        tables = [torch.cat((position_weights(ladder[g::groups]), heading)) for g in range(groups)]
        return torch.stack(tables)  # [G, P, 3]


def frequency_groups(num_heads: int, ladder: int, per_head: int) -> int:
    """Smallest divisor ``G`` of ``num_heads`` with ``G * per_head >= ladder`` (else ``num_heads``).

    ``ladder`` is the number of frequencies per axis a full position head holds (``P / 2``);
    ``per_head`` what one intra-head head holds (``Fr``).
    """
    needed = math.ceil(ladder / per_head)
    return next((g for g in range(needed, num_heads + 1) if num_heads % g == 0), num_heads)
