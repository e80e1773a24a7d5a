"""RoPE-only attention: RoPE on position and multi-frequency RoPE on heading (the paper's foil).

Laid out like head-by-head (even heads position, odd heads heading), but the heading heads use the
standard RoPE frequency ladder ``base^(-i/P)``. Those frequencies are not integers, so the score is
not 2*pi-periodic in the heading: ``theta = 3 pi / 2`` and ``theta = -pi / 2`` (the same direction)
give different attention (Zhao et al. 2025, the pi/2, 0, 3pi/2 example). Kept as the ablation row.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import Tensor

from drope_traj.nn.attention.rotary_attention import RotaryAttention
from drope_traj.nn.rotary import multi_frequency_weights, position_weights

__all__ = ["RoPEOnlyAttention"]


class RoPEOnlyAttention(RotaryAttention):
    """Even heads 2-D RoPE of ``(x, y)``; odd heads 1-D multi-frequency RoPE of the heading.

    Args:
        heading_base: frequency base of the heading RoPE (RoFormer: 10000).
        **rotary: the options of :class:`RotaryAttention` and its base but ``harmonics`` (there
            are no DRoPE pairs here); ``num_heads`` must be even.
    """

    heading_periodic: ClassVar[bool] = False
    alternating_heads: ClassVar[bool] = True
    #: Options of the base that this variant does not take (config validation reads it too).
    withheld_options: ClassVar[tuple[str, ...]] = ("harmonics",)

    def __init__(self, heading_base: float = 10000.0, **rotary: Any) -> None:
        if "harmonics" in rotary:
            raise TypeError(f"{type(self).__name__} takes no harmonics (it has no DRoPE pairs)")
        super().__init__(**rotary)
        self.heading_base = heading_base

    def angle_weights(self) -> Tensor:
        """``[2, P, 3]``: group 0 (even heads) 2-D RoPE, group 1 (odd heads) heading RoPE."""
        position = position_weights(self.frequencies(self.num_pairs // 2))  # [P, 3]
        heading = multi_frequency_weights(self.num_pairs, self.heading_base)  # [P, 3]
        return torch.stack((position, heading))  # [2, P, 3]
