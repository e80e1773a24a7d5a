"""Small building blocks shared by the DRoPE-Traj encoders and network.

Shapes follow the glossary in :mod:`drope_traj.nn`: B scenes, A agents, T steps, N tokens,
M map tokens, P points, C channels.
"""

from __future__ import annotations

import torch
from torch import nn


class MLP(nn.Module):
    """Two linear layers with a GELU between them: the per-token feature mixer.

    Args:
        in_dim: input channels.
        hidden_dim: hidden channels.
        out_dim: output channels.
        dropout: dropout after the activation.
    """

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_dim, hidden_dim)
        self.act = nn.GELU()
        self.drop = nn.Dropout(dropout)
        self.fc2 = nn.Linear(hidden_dim, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Shapes: ``[..., in_dim] -> [..., out_dim]``."""
        return self.fc2(self.drop(self.act(self.fc1(x))))


class FeedForward(nn.Module):
    """Pre-norm residual feed-forward sub-layer ``x + MLP(LN(x))``.

    Args:
        dim: token channels C.
        mult: hidden width as a multiple of ``dim``.
        dropout: dropout inside the MLP and on its output.
    """

    def __init__(self, dim: int, mult: int = 4, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.mlp = MLP(dim, mult * dim, dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Shapes: ``[..., C] -> [..., C]``."""
        return x + self.drop(self.mlp(self.norm(x)))


def nonempty_key_mask(mask: torch.Tensor) -> torch.Tensor:
    """Make every row of a key mask select at least one key.

    A query whose keys are all padding (an empty step, a scene without map tokens) would get a
    softmax over nothing, i.e. NaN, and NaN poisons the gradients of every other token through
    the shared weights. Such rows are opened to all keys instead; their outputs belong to padded
    tokens and are masked out of the loss downstream.

    Args:
        mask: ``[..., N]`` bool, True = real key.

    Returns:
        ``[..., N]`` bool with no all-False row.
    """
    return mask | ~mask.any(dim=-1, keepdim=True)
