"""Head-by-head DRoPE-RoPE attention: even heads RoPE(position), odd heads DRoPE(heading).

The paper's best variant (Zhao et al. 2025, Table 2). Position heads see translation-invariant
relative positions; heading heads see ``(theta_j - theta_i) mod 2 pi`` exactly. Both are plain
rotations of q and k, so the kernel is fused SDPA and memory stays O(N).
"""

from __future__ import annotations

import torch
from torch import Tensor

from drope_traj.nn.attention.rotary_attention import RotaryAttention
from drope_traj.nn.rotary import heading_weights, position_weights

__all__ = ["HeadByHeadAttention"]


class HeadByHeadAttention(RotaryAttention):
    """Even heads rotate by 2-D RoPE of ``(x, y)``, odd heads by DRoPE of the heading.

    Args:
        dim: token width ``C`` (from the network).
        num_heads: heads ``H >= 2`` (from the network).
        min_wavelength: shortest RoPE wavelength in metres.
        max_wavelength: longest RoPE wavelength in metres.
        harmonics: DRoPE integer harmonics ``K`` (1 = the paper; pair ``i`` of a heading head
            turns by ``(i mod K + 1) * theta``).
        value_transport: also rotate values / outputs (see ``RotaryAttention``).
        dropout: attention-probability dropout.
        bias: projection bias.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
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
        self.require_head_halves("head_by_head")
        if harmonics < 1:
            raise ValueError(f"Expected harmonics >= 1, but got {harmonics}")
        self.harmonics = harmonics

    def angle_weights(self) -> Tensor:
        """``[2, P, 3]``: group 0 (even heads) 2-D RoPE, group 1 (odd heads) DRoPE."""
        position = position_weights(self.frequencies(self.num_pairs // 2))  # [P, 3]
        heading = heading_weights(self.num_pairs, self.harmonics)  # [P, 3]
        return torch.stack((position, heading))  # [2, P, 3]
