"""Rotary value transport (an option of every rotary variant).

Output ``i`` must equal ``sum_j a_ij R(phi_j - phi_i) v_j``.
"""

from __future__ import annotations

import math

import pytest
import torch

from drope_traj.nn.attention import HeadByHeadAttention, IntraHeadAttention


def rotation_matrix(angle: torch.Tensor) -> torch.Tensor:
    """``[...] -> [..., 2, 2]``."""
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


@pytest.mark.parametrize("cls", [HeadByHeadAttention, IntraHeadAttention])
def test_transported_output_matches_explicit_sum(cls):
    module = cls(dim=32, num_heads=2, value_transport=True).double()
    g = torch.Generator().manual_seed(0)
    q = torch.randn(1, 2, 4, 16, generator=g, dtype=torch.float64)
    k = torch.randn(1, 2, 5, 16, generator=g, dtype=torch.float64)
    v = torch.randn(1, 2, 5, 16, generator=g, dtype=torch.float64)
    pose_q = torch.randn(1, 4, 3, generator=g, dtype=torch.float64) * 10
    pose_k = torch.randn(1, 5, 3, generator=g, dtype=torch.float64) * 10
    out = module.attend(q, k, v, pose_q, pose_k, None)  # [1, H, Nq, D]
    phi_q = module.angle_table(pose_q).expand(1, 4, 2, 8)[0].transpose(0, 1)  # [H, Nq, P]
    phi_k = module.angle_table(pose_k).expand(1, 5, 2, 8)[0].transpose(0, 1)  # [H, Nk, P]
    attn = torch.softmax(q[0] @ k[0].transpose(-1, -2) / math.sqrt(16), dim=-1)  # [H, Nq, Nk]
    rot = rotation_matrix(phi_k[:, None] - phi_q[:, :, None])  # [H, Nq, Nk, P, 2, 2]
    vp = torch.stack((v[0, :, :, :8], v[0, :, :, 8:]), -1)  # [H, Nk, P, 2]
    expected = torch.einsum("hij,hijpab,hjpb->hipa", attn, rot, vp)  # [H, Nq, P, 2]
    torch.testing.assert_close(out[0], torch.cat((expected[..., 0], expected[..., 1]), -1))


def test_transport_changes_output_only_through_relative_pose():
    torch.manual_seed(1)
    plain = HeadByHeadAttention(dim=32, num_heads=4).double()
    moved = HeadByHeadAttention(dim=32, num_heads=4, value_transport=True).double()
    moved.load_state_dict(plain.state_dict())
    x = torch.randn(1, 6, 32, dtype=torch.float64)
    pose = torch.randn(1, 6, 3, dtype=torch.float64) * 10
    # Same weights, different outputs: transport rotates what the values say.
    assert (plain(x, x, pose, pose) - moved(x, x, pose, pose)).abs().max() > 1e-3
    # All tokens at one pose: every relative rotation is the identity, so the two agree.
    same = pose[:, :1].expand(1, 6, 3).clone()
    torch.testing.assert_close(plain(x, x, same, same), moved(x, x, same, same))


@pytest.mark.parametrize("inverse", [False, True])
def test_pose_rotation_gradient_matches_gradcheck(inverse):
    from drope_traj.nn.attention.rotary_attention import PoseRotation

    module = HeadByHeadAttention(dim=16, num_heads=2).double()
    g = torch.Generator().manual_seed(3)
    x = torch.randn(1, 2, 3, 8, generator=g, dtype=torch.float64, requires_grad=True)
    y = torch.randn(1, 2, 3, 8, generator=g, dtype=torch.float64, requires_grad=True)
    pose = torch.randn(1, 3, 3, generator=g, dtype=torch.float64) * 5

    def rotate(a, b):
        return PoseRotation.apply(module, pose, inverse, a, b)

    assert torch.autograd.gradcheck(rotate, (x, y))
