"""RoPE-only's own claim: it is NOT 2*pi-periodic in the heading (the paper's pi/2, 0, 3pi/2)."""

from __future__ import annotations

import math

import torch

from drope_traj.nn.attention import HeadByHeadAttention, RoPEOnlyAttention


def paper_example() -> tuple[torch.Tensor, torch.Tensor]:
    """Three tokens heading pi/2, 0 and 3pi/2, then the same with 3pi/2 written as -pi/2."""
    a = torch.tensor(
        [[[0.0, 0.0, math.pi / 2], [4.0, 0.0, 0.0], [0.0, 4.0, 3 * math.pi / 2]]],
        dtype=torch.float64,
    )
    b = a.clone()
    b[0, 2, 2] = -math.pi / 2
    return a, b


def test_same_direction_written_two_ways_changes_rope_only():
    torch.manual_seed(0)
    module = RoPEOnlyAttention(dim=32, num_heads=4).double()
    x = torch.randn(1, 3, 32, dtype=torch.float64)
    a, b = paper_example()
    assert (module(x, x, a, a) - module(x, x, b, b)).abs().max() > 1e-3


def test_heading_scores_of_rope_only_disagree_while_drope_agrees():
    torch.manual_seed(1)
    q = torch.randn(1, 2, 3, 16, dtype=torch.float64)
    a, b = paper_example()
    rope = RoPEOnlyAttention(dim=32, num_heads=2).double()
    drope = HeadByHeadAttention(dim=32, num_heads=2).double()
    for module, same in ((rope, False), (drope, True)):
        qa, ka = module.rotate(q, q, a, a)
        qb, kb = module.rotate(q, q, b, b)
        heading_head_a = qa[0, 1] @ ka[0, 1].T  # [3, 3]
        heading_head_b = qb[0, 1] @ kb[0, 1].T
        assert torch.allclose(heading_head_a, heading_head_b) is same
