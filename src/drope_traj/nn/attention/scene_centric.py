"""Scene-centric attention: absolute pose features added to the tokens, then plain attention.

The classic baseline: every token learns where it is in the scene frame. Attention itself is fused
SDPA (O(N)), but the output depends on where the scene's origin lies, so it is not translation
invariant; headings enter through ``cos``/``sin`` and stay 2*pi-periodic.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from drope_traj.nn.attention.base import PoseAttention
from drope_traj.nn.rotary import at_least_float32, position_frequencies

__all__ = ["SceneCentricAttention", "absolute_pose_features"]


def absolute_pose_features(pose: Tensor, frequencies: Tensor) -> Tensor:
    """Sinusoidal features of an absolute pose.

    Args:
        pose: ``[..., 3]`` as ``(x, y, heading)``.
        frequencies: angular frequencies ``[F]`` for the coordinates.

    Returns:
        ``[..., 4F + 2]`` (float32, or float64 for float64 poses): ``cos``/``sin`` of ``x w``
        and ``y w``, then ``cos``/``sin`` of the heading.
    """
    pose = at_least_float32(pose)
    angles = (pose[..., :2, None] * frequencies.to(pose.dtype)).flatten(-2)  # [..., 2F]
    heading = pose[..., 2:3]  # [..., 1]
    features = (angles.cos(), angles.sin(), heading.cos(), heading.sin())
    return torch.cat(features, dim=-1)  # [..., 4F+2]


class SceneCentricAttention(PoseAttention):
    """Adds ``Linear(sinusoidal(pose))`` to every token, then plain multi-head attention.

    Args:
        num_frequencies: sinusoid frequencies per coordinate.
        min_wavelength: shortest wavelength in metres.
        max_wavelength: longest wavelength in metres.
        **base: ``dim``, ``num_heads``, ``dropout``, ``bias`` of :class:`PoseAttention`.
    """

    translation_invariant: ClassVar[bool] = False
    heading_periodic: ClassVar[bool] = True
    memory: ClassVar[str] = "O(N)"

    def __init__(
        self,
        num_frequencies: int = 16,
        min_wavelength: float = 1.0,
        max_wavelength: float = 1000.0,
        **base: Any,
    ) -> None:
        super().__init__(**base)
        freqs = position_frequencies(num_frequencies, min_wavelength, max_wavelength)  # [F]
        self.register_buffer("frequencies", freqs, persistent=False)
        self.pose_proj = nn.Linear(4 * num_frequencies + 2, self.dim)

    def embed_pose(self, x: Tensor, pose: Tensor) -> Tensor:
        """``x [B, N, C] + Linear(features(pose [B, N, 3]))``."""
        features = absolute_pose_features(pose, self.frequencies).to(x.dtype)  # [B, N, 4F+2]
        return x + self.pose_proj(features)  # [B, N, C]
