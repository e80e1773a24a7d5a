"""``RotaryAttention``: the shared body of the rotary variants (head-by-head, intra-head, RoPE-only).

A rotary variant only says which angle each head group and pair gets (``angle_table``); this class turns
the table into ``cos, sin`` once per call, rotates queries and keys with
``drope_traj.nn.rotary.apply_rotation`` and leaves the kernel to SDPA, so memory stays O(N).

Beyond the paper, ``value_transport=True`` also rotates each value by its key's angles and rotates
the attention output back by the query's angles. Output ``i`` is then
``sum_j a_ij R(phi_j - phi_i) v_j``: values arrive expressed relative to the query's pose (as
parallel transport would do), so the output itself carries relative heading and position, not
only the weights. It costs two more elementwise rotations and stays O(N).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor

from drope_traj.nn.attention.base import PoseAttention, sdpa
from drope_traj.nn.rotary import apply_rotation, position_frequencies, rotation_tables

__all__ = ["RotaryAttention"]


class RotaryAttention(PoseAttention):
    """Base of the rotary variants: subclasses implement ``angle_table``.

    Args:
        dim: token width ``C`` (from the network).
        num_heads: heads ``H`` (from the network).
        min_wavelength: shortest RoPE wavelength in metres.
        max_wavelength: longest RoPE wavelength in metres.
        value_transport: rotate values by the key pose and outputs back by the query pose.
        dropout: attention-probability dropout.
        bias: projection bias.
    """

    translation_invariant: ClassVar[bool] = True
    heading_periodic: ClassVar[bool] = True
    memory: ClassVar[str] = "O(N)"

    def __init__(
        self,
        dim: int,
        num_heads: int,
        min_wavelength: float = 1.0,
        max_wavelength: float = 1000.0,
        value_transport: bool = False,
        dropout: float = 0.0,
        bias: bool = True,
    ) -> None:
        super().__init__(dim=dim, num_heads=num_heads, dropout=dropout, bias=bias)
        self.min_wavelength = min_wavelength
        self.max_wavelength = max_wavelength
        self.value_transport = value_transport
        self.num_pairs = self.head_dim // 2

    def init_frequencies(self, num_frequencies: int) -> None:
        """Validate and remember how many RoPE frequencies per axis this module uses."""
        position_frequencies(num_frequencies, self.min_wavelength, self.max_wavelength)  # validates
        self.num_frequencies = num_frequencies

    def frequencies(self, device: torch.device) -> Tensor:
        """RoPE angular frequencies ``[F]`` in float32.

        Rebuilt per call (a few microseconds) rather than kept as a buffer: ``module.to(bf16)``
        would cast a buffer and ruin the phase of km-scale positions.
        """
        return position_frequencies(self.num_frequencies, self.min_wavelength, self.max_wavelength, device)

    def angle_table(self, pose: Tensor) -> Tensor:
        """Angles per head group and pair, ``[B, N, 3] -> [B, G, N, P]`` (at least float32).

        Head ``h`` uses group ``h mod G`` (``G = 1``: one table for all heads; ``G = 2``: even and
        odd heads), so tables stay ``G`` wide instead of ``H`` wide and are broadcast, not copied.
        """
        raise NotImplementedError

    def tables(self, pose: Tensor) -> tuple[Tensor, Tensor]:
        """``cos, sin`` of ``angle_table(pose)``, each ``[B, G, N, P]``."""
        return rotation_tables(self.angle_table(pose))

    def rotate_heads(self, x: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
        """Rotate ``x [B, H, N, D]`` with group tables ``[B, G, N, P]`` (head h uses group h mod G)."""
        groups = cos.shape[1]
        x = x.unflatten(1, (self.num_heads // groups, groups))  # [B, H/G, G, N, D]
        return apply_rotation(x, cos[:, None], sin[:, None]).flatten(1, 2)  # [B, H, N, D]

    def rotate(self, q: Tensor, k: Tensor, pose_q: Tensor, pose_kv: Tensor) -> tuple[Tensor, Tensor]:
        """Rotate queries and keys by their own poses' tables (one table when poses are shared)."""
        cos_q, sin_q = self.tables(pose_q)  # [B, G, Nq, P]
        cos_k, sin_k = (cos_q, sin_q) if pose_kv is pose_q else self.tables(pose_kv)  # [B, G, Nk, P]
        return self.rotate_heads(q, cos_q, sin_q), self.rotate_heads(k, cos_k, sin_k)

    def attend(
        self,
        q: Tensor,
        k: Tensor,
        v: Tensor,
        pose_q: Tensor,
        pose_kv: Tensor,
        mask: Tensor | None,
    ) -> Tensor:
        """SDPA; with value transport, values and outputs are rotated around it."""
        dropout_p = self.dropout if self.training else 0.0
        if not self.value_transport:
            return sdpa(q, k, v, mask, dropout_p)  # [B, H, Nq, D]
        cos_k, sin_k = self.tables(pose_kv)  # [B, G, Nk, P]
        cos_q, sin_q = (cos_k, sin_k) if pose_q is pose_kv else self.tables(pose_q)  # [B, G, Nq, P]
        v = self.rotate_heads(v, cos_k, sin_k)  # [B, H, Nk, D]
        out = sdpa(q, k, v, mask, dropout_p)  # [B, H, Nq, D]
        return self.rotate_heads(out, cos_q, -sin_q)  # [B, H, Nq, D]
