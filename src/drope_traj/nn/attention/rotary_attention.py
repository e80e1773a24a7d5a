"""``RotaryAttention``: the shared body of the rotary variants (head-by-head, intra-head, ...)

A rotary variant only says which angle each head group and pair gets, as weights over the pose
(``angle_weights``; every variant is linear in ``(x, y, heading)``); this class turns poses into
``cos, sin`` tables once per call (one matmul, ``drope_traj.nn.rotary.pose_rotation_tables``),
rotates queries and keys with
``drope_traj.nn.rotary.apply_rotation`` and leaves the kernel to SDPA, so memory stays O(N).

The rotation runs inside one autograd function (``PoseRotation``) that saves only the poses and
rebuilds the tables in backward, where the gradient is the inverse rotation of the incoming
gradient. Saving the ``cos``/``sin`` tables instead would cost as much as one more query tensor
(``2 x N x G x D`` floats), i.e. about 10 % more activation memory than plain SDPA for
head-by-head; recomputing them costs a few elementwise kernels. Poses are treated as data: no
gradient flows back to them through the rotation.

Beyond the paper, ``value_transport=True`` also rotates each value by its key's angles and rotates
the attention output back by the query's angles. Output ``i`` is then
``sum_j a_ij R(phi_j - phi_i) v_j``: values arrive expressed relative to the query's pose (as
parallel transport would do), so the output itself carries relative heading and position, not
only the weights. It costs two more elementwise rotations and stays O(N).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from drope_traj.nn.attention.base import PoseAttention
from drope_traj.nn.rotary import (
    apply_rotation,
    at_least_float32,
    pose_rotation_tables,
    position_frequencies,
    table_weights,
)

__all__ = ["PoseRotation", "RotaryAttention"]


class PoseRotation(torch.autograd.Function):
    """Rotate tensors ``[B, H, N, D]`` by one pose's tables, recomputing the tables in backward.

    ``apply(module, pose, inverse, *xs)`` returns the rotated ``xs`` (all sharing ``pose``);
    ``inverse=True`` rotates backwards. Only ``pose`` is saved; the gradient of a rotation is the
    opposite rotation of the output gradient. Poses get no gradient.
    """

    @staticmethod
    def forward(ctx: Any, module: RotaryAttention, pose: Tensor, inverse: bool, *xs: Tensor):
        cos, sin = module.tables(pose)  # [B, N, G, D]
        sin = -sin if inverse else sin
        ctx.module, ctx.inverse = module, inverse
        ctx.save_for_backward(pose)
        return tuple(module.rotate_heads(x, cos, sin) for x in xs)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, *grads: Tensor):
        (pose,) = ctx.saved_tensors
        cos, sin = ctx.module.tables(pose)  # [B, N, G, D]
        sin = sin if ctx.inverse else -sin
        rotated = tuple(None if g is None else ctx.module.rotate_heads(g, cos, sin) for g in grads)
        return (None, None, None, *rotated)


class RotaryAttention(PoseAttention):
    """Base of the rotary variants: subclasses implement ``angle_weights``.

    Args:
        min_wavelength: shortest RoPE wavelength in metres.
        max_wavelength: longest RoPE wavelength in metres.
        harmonics: DRoPE integer harmonics ``K`` (1 = the paper; pair ``i`` of the heading part
            turns by ``(i mod K + 1) * theta``); read by the variants with DRoPE pairs.
        value_transport: rotate values by the key pose and outputs back by the query pose.
        **base: ``dim``, ``num_heads`` (from the network), ``dropout``, ``bias`` of
            :class:`PoseAttention`.

    A variant that lays position heads and heading heads alternately (``alternating_heads``)
    needs an even ``num_heads``, and its position heads split their pairs between x and y, so
    ``head_dim`` divisible by 4; both are checked here, naming the variant.
    """

    alternating_heads: ClassVar[bool] = False

    def __init__(
        self,
        min_wavelength: float = 1.0,
        max_wavelength: float = 1000.0,
        harmonics: int = 1,
        value_transport: bool = False,
        **base: Any,
    ) -> None:
        super().__init__(**base)
        if harmonics < 1:
            raise ValueError(f"Expected harmonics >= 1, but got {harmonics}")
        self.min_wavelength = min_wavelength
        self.max_wavelength = max_wavelength
        self.harmonics = harmonics
        self.value_transport = value_transport
        self.num_pairs = self.head_dim // 2
        position_frequencies(1, min_wavelength, max_wavelength)  # validates the range
        self._table_weight_cache: dict[tuple[torch.device, torch.dtype], Tensor] = {}
        if self.alternating_heads:
            self.require_head_halves(type(self).__name__)

    def angle_weights(self) -> Tensor:
        """Pose-to-angle weights ``[G, P, 3]`` (float64): pair ``p`` of head group ``g`` turns by
        ``W[g, p] . (x, y, heading)``. Head ``h`` uses group ``h mod G``, so tables stay ``G``
        wide instead of ``H`` wide and are broadcast over heads, not copied."""
        raise NotImplementedError

    def require_head_halves(self, variant: str) -> None:
        """Check the layout of the head-by-head family (see the class docstring).

        Raises:
            ValueError: naming ``variant`` and the offending value.
        """
        if self.num_heads < 2 or self.num_heads % 2 != 0:
            raise ValueError(
                f"{variant} needs an even num_heads (position and heading halves), "
                f"got {self.num_heads}"
            )
        if self.num_pairs % 2 != 0:
            raise ValueError(
                f"{variant} needs head_dim divisible by 4 (pairs split between x and y), "
                f"got head_dim={self.head_dim}"
            )

    def frequencies(self, num_frequencies: int) -> Tensor:
        """RoPE angular frequencies ``[F]`` (float64) for this module's wavelength range."""
        return position_frequencies(
            num_frequencies, self.min_wavelength, self.max_wavelength, dtype=torch.float64
        )

    def cached_table_weights(self, device: torch.device, dtype: torch.dtype) -> Tensor:
        """``table_weights(angle_weights())`` on ``device`` in ``dtype``, built once per key.

        Not a buffer on purpose: ``module.to(torch.bfloat16)`` would cast a buffer and ruin the
        phase of km-scale positions; this cache derives from constructor arguments only.
        """
        key = (device, dtype)
        weights = self._table_weight_cache.get(key)
        if weights is None:
            weights = table_weights(self.angle_weights()).to(device=device, dtype=dtype)  # [3, G*P]
            self._table_weight_cache[key] = weights
        return weights

    def angle_table(self, pose: Tensor) -> Tensor:
        """Angles per head group and pair, ``[B, N, 3] -> [B, N, G, P]`` (at least float32)."""
        pose = at_least_float32(pose)
        weights = self.angle_weights().to(device=pose.device, dtype=pose.dtype)  # [G, P, 3]
        return torch.einsum("bnk,gpk->bngp", pose, weights)

    def tables(self, pose: Tensor) -> tuple[Tensor, Tensor]:
        """Rotation tables ``cos, sin`` of this module's angles, each ``[B, N, G, D]``."""
        dtype = torch.float64 if pose.dtype == torch.float64 else torch.float32
        weights = self.cached_table_weights(pose.device, dtype)  # [3, G*P]
        return pose_rotation_tables(pose, weights, groups=weights.shape[1] // self.num_pairs)

    def rotate_heads(self, x: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
        """Rotate ``x [B, H, N, D]`` with group tables ``[B, N, G, D]`` (head h uses group h mod G).

        The projections produce ``[B, N, H, D]`` memory that ``x`` views as ``[B, H, N, D]``; the
        rotation runs in the memory order (contiguous, tables broadcast over ``H / G``) and hands
        back the same kind of view, which SDPA takes as it is.
        """
        groups = cos.shape[2]
        x = x.transpose(1, 2).unflatten(2, (self.num_heads // groups, groups))  # [B, N, H/G, G, D]
        out = apply_rotation(x, cos[:, :, None], sin[:, :, None])  # [B, N, H/G, G, D]
        return out.flatten(2, 3).transpose(1, 2)  # [B, H, N, D]

    def rotate_by(self, x: Tensor, pose: Tensor, inverse: bool = False) -> Tensor:
        """Rotate one ``x [B, H, N, D]`` by its poses ``[B, N, 3]`` (backwards with ``inverse``)."""
        (x,) = PoseRotation.apply(self, pose, inverse, x)
        return x

    def rotate_queries(self, q: Tensor, pose_q: Tensor) -> Tensor:
        """Rotate ``q [B, H, Nq, D]`` by its poses."""
        return self.rotate_by(q, pose_q)

    def rotate_keys(self, k: Tensor, pose_kv: Tensor) -> Tensor:
        """Rotate ``k [B, H, Nk, D]`` by its poses (the same rotation as the queries)."""
        return self.rotate_queries(k, pose_kv)

    def rotate(
        self, q: Tensor, k: Tensor, pose_q: Tensor, pose_kv: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Rotate queries and keys by their own poses (one table when the poses are shared)."""
        if pose_kv is pose_q:
            return PoseRotation.apply(self, pose_q, False, q, k)  # [B, H, N, D] x 2
        return super().rotate(q, k, pose_q, pose_kv)

    def transport_values(self, v: Tensor, pose_kv: Tensor) -> Tensor:
        """With value transport, rotate values ``[B, H, Nk, D]`` by their keys' poses."""
        return self.rotate_by(v, pose_kv) if self.value_transport else v

    def transport_output(self, out: Tensor, pose_q: Tensor) -> Tensor:
        """With value transport, rotate outputs ``[B, H, Nq, D]`` back by their queries' poses."""
        return self.rotate_by(out, pose_q, inverse=True) if self.value_transport else out
