"""Head-by-head's claims: RoPE scores on even heads, ``q^T R(theta_j - theta_i) k`` on odd heads."""

from __future__ import annotations

import math

import pytest
import torch

from drope_traj.nn.attention import HeadByHeadAttention
from drope_traj.nn.rotary import position_frequencies


def rotation_matrix(angle: torch.Tensor) -> torch.Tensor:
    """``[...] -> [..., 2, 2]``."""
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


def explicit_scores(q: torch.Tensor, k: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """``sum_p q_p^T R(delta_ijp) k_p`` with split-halves pairs.

    Shapes: q ``[Nq, D]``, k ``[Nk, D]``, delta ``[Nq, Nk, P]`` -> ``[Nq, Nk]``.
    """
    p = q.shape[-1] // 2
    qp = torch.stack((q[:, :p], q[:, p:]), -1)  # [Nq, P, 2]
    kp = torch.stack((k[:, :p], k[:, p:]), -1)  # [Nk, P, 2]
    return torch.einsum("ipa,ijpab,jpb->ij", qp, rotation_matrix(delta), kp)


@pytest.mark.parametrize("harmonics", [1, 3])
def test_scores_match_explicit_relative_rotations(harmonics):
    module = HeadByHeadAttention(dim=64, num_heads=4, harmonics=harmonics).double()
    g = torch.Generator().manual_seed(0)
    q = torch.randn(1, 4, 5, 16, generator=g, dtype=torch.float64)
    k = torch.randn(1, 4, 7, 16, generator=g, dtype=torch.float64)
    pose_q = torch.randn(1, 5, 3, generator=g, dtype=torch.float64) * 20
    pose_k = torch.randn(1, 7, 3, generator=g, dtype=torch.float64) * 20
    q_rot, k_rot = module.rotate(q, k, pose_q, pose_k)
    scores = q_rot @ k_rot.transpose(-1, -2)  # [1, H, Nq, Nk]
    freqs = position_frequencies(4, 1.0, 1000.0, dtype=torch.float64)  # [P/2]
    d_xy = pose_k[0, None, :, :2] - pose_q[0, :, None, :2]  # [Nq, Nk, 2]
    pos_delta = (d_xy[..., None] * freqs).flatten(-2)  # [Nq, Nk, P]: x pairs then y pairs
    d_theta = pose_k[0, None, :, 2] - pose_q[0, :, None, 2]  # [Nq, Nk]
    multiples = torch.arange(8) % harmonics + 1
    head_delta = d_theta[..., None] * multiples  # [Nq, Nk, P]
    for h in range(4):
        delta = pos_delta if h % 2 == 0 else head_delta
        torch.testing.assert_close(scores[0, h], explicit_scores(q[0, h], k[0, h], delta))


def test_heading_heads_ignore_position_and_position_heads_ignore_heading():
    module = HeadByHeadAttention(dim=32, num_heads=2).double()
    g = torch.Generator().manual_seed(1)
    q = torch.randn(1, 2, 3, 16, generator=g, dtype=torch.float64)
    pose = torch.randn(1, 3, 3, generator=g, dtype=torch.float64) * 5
    moved = pose.clone()
    moved[..., :2] = torch.randn(1, 3, 2, generator=g, dtype=torch.float64) * 5
    turned = pose.clone()
    turned[..., 2] += torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)
    base, _ = module.rotate(q, q, pose, pose)
    after_move, _ = module.rotate(q, q, moved, moved)
    after_turn, _ = module.rotate(q, q, turned, turned)
    torch.testing.assert_close(base[:, 1], after_move[:, 1])  # DRoPE head: heading only
    torch.testing.assert_close(base[:, 0], after_turn[:, 0])  # RoPE head: position only


@pytest.mark.parametrize(
    "kwargs",
    [dict(dim=32, num_heads=1), dict(dim=24, num_heads=4), dict(dim=32, num_heads=2, harmonics=0)],
)
def test_rejects_bad_structure(kwargs):
    with pytest.raises(ValueError):
        HeadByHeadAttention(**kwargs)


def test_periodic_heading_example_from_paper():
    # The paper's pi/2, 0, 3pi/2: a heading of 3pi/2 is the same direction as -pi/2.
    module = HeadByHeadAttention(dim=32, num_heads=4).double()
    x = torch.randn(1, 3, 32, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    a = torch.tensor(
        [[[0.0, 0.0, math.pi / 2], [5.0, 0.0, 0.0], [0.0, 5.0, 3 * math.pi / 2]]],
        dtype=torch.float64,
    )
    b = a.clone()
    b[0, 2, 2] = -math.pi / 2
    torch.testing.assert_close(module(x, x, a, a), module(x, x, b, b))
