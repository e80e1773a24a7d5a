"""Intra-head's own claim: each head's score is a RoPE term on its first pairs plus a DRoPE term."""

from __future__ import annotations

import pytest
import torch

from drope_traj.nn.attention import IntraHeadAttention
from drope_traj.nn.rotary import position_frequencies


def rotation_matrix(angle: torch.Tensor) -> torch.Tensor:
    """``[...] -> [..., 2, 2]``."""
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


@pytest.mark.parametrize("rope_fraction", [0.5, 0.25, 0.75])
def test_scores_split_into_position_and_heading_terms(rope_fraction):
    module = IntraHeadAttention(dim=64, num_heads=2, rope_fraction=rope_fraction).double()
    pr = module.rope_pairs
    assert pr == round(rope_fraction * 16)
    g = torch.Generator().manual_seed(0)
    q = torch.randn(1, 2, 4, 32, generator=g, dtype=torch.float64)
    k = torch.randn(1, 2, 6, 32, generator=g, dtype=torch.float64)
    pose_q = torch.randn(1, 4, 3, generator=g, dtype=torch.float64) * 30
    pose_k = torch.randn(1, 6, 3, generator=g, dtype=torch.float64) * 30
    q_rot, k_rot = module.rotate(q, k, pose_q, pose_k)
    scores = q_rot @ k_rot.transpose(-1, -2)  # [1, H, Nq, Nk]
    # Head h takes every G-th rung of one ladder of G * Pr/2 wavelengths, from rung h mod G.
    groups = module.frequency_groups
    ladder = position_frequencies(groups * pr // 2, 1.0, 1000.0, dtype=torch.float64)
    d_xy = pose_k[0, None, :, :2] - pose_q[0, :, None, :2]  # [Nq, Nk, 2]
    d_theta = pose_k[0, None, :, 2] - pose_q[0, :, None, 2]  # [Nq, Nk]
    qp = torch.stack((q[0, :, :, :16], q[0, :, :, 16:]), -1)  # [H, Nq, P, 2]
    kp = torch.stack((k[0, :, :, :16], k[0, :, :, 16:]), -1)  # [H, Nk, P, 2]
    for h in range(2):
        pos_delta = (d_xy[..., None] * ladder[h % groups :: groups]).flatten(-2)  # [Nq, Nk, Pr]
        delta = torch.cat((pos_delta, d_theta[..., None].expand(4, 6, 16 - pr)), -1)  # [Nq, Nk, P]
        expected = torch.einsum("ipa,ijpab,jpb->ij", qp[h], rotation_matrix(delta), kp[h])
        torch.testing.assert_close(scores[0, h], expected)


@pytest.mark.parametrize("rope_fraction", [0.0, 1.0, 0.3])
def test_rejects_split_without_both_parts_or_odd_position_pairs(rope_fraction):
    with pytest.raises(ValueError, match="rope_fraction"):
        IntraHeadAttention(dim=64, num_heads=2, rope_fraction=rope_fraction)
