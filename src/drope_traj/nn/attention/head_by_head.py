"""Head-by-head DRoPE-RoPE attention: even heads RoPE(position), odd heads DRoPE(heading).

The paper's best variant (Zhao et al. 2025, Table 2). Position heads see translation-invariant
relative positions; heading heads see ``(theta_j - theta_i) mod 2 pi`` exactly. Both are plain
rotations of q and k, so the kernel is fused SDPA and memory stays O(N).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor

from drope_traj.nn.attention.rotary_attention import RotaryAttention
from drope_traj.nn.rotary import heading_weights, position_weights

__all__ = ["HeadByHeadAttention"]


class HeadByHeadAttention(RotaryAttention):
    """Even heads rotate by 2-D RoPE of ``(x, y)``, odd heads by DRoPE of the heading.

    Takes the arguments of :class:`RotaryAttention`; ``num_heads`` must be even.
    """

    alternating_heads: ClassVar[bool] = True

    def angle_weights(self) -> Tensor:
        """``[2, P, 3]``: group 0 (even heads) 2-D RoPE, group 1 (odd heads) DRoPE."""
        position = position_weights(self.frequencies(self.num_pairs // 2))  # [P, 3]
        heading = heading_weights(self.num_pairs, self.harmonics)  # [P, 3]
        return torch.stack((position, heading))  # [2, P, 3]
