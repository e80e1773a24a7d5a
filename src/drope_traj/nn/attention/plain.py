"""Plain multi-head attention: ignores poses. The control row of every benchmark and ablation."""

from __future__ import annotations

from drope_traj.nn.attention.base import PoseAttention

__all__ = ["PlainAttention"]


class PlainAttention(PoseAttention):
    """Fused SDPA over projected tokens; poses are accepted and ignored.

    Trivially translation-invariant and heading-periodic, because it never reads a pose.

    Takes the arguments of :class:`PoseAttention`.
    """
