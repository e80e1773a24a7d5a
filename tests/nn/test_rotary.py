"""Rotary maths: pair layout, score identity, angle tables, fp32 under autocast."""

from __future__ import annotations

import math

import pytest
import torch

from drope_traj.nn.rotary import (
    apply_rotation,
    heading_angles,
    heading_weights,
    multi_frequency_angles,
    multi_frequency_weights,
    pose_rotation_tables,
    position_angles,
    position_frequencies,
    position_weights,
    rotation_tables,
    table_weights,
)


def rotation_matrix(angle: torch.Tensor) -> torch.Tensor:
    """``[...] -> [..., 2, 2]`` counter-clockwise rotation matrices."""
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


def test_pair_layout_is_split_halves():
    x = torch.tensor([1.0, 2.0, 3.0, 4.0])  # pairs (1, 3) and (2, 4)
    angles = torch.tensor([math.pi / 2, 0.0])
    cos, sin = rotation_tables(angles)
    out = apply_rotation(x, cos, sin)
    # Pair 0 = (x[0], x[2]) turned by 90 degrees -> (-3, 1); pair 1 = (x[1], x[3]) unchanged.
    torch.testing.assert_close(out, torch.tensor([-3.0, 2.0, 1.0, 4.0]), atol=1e-6, rtol=0)


def test_apply_rotation_matches_explicit_matrices():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 5, 8, generator=g, dtype=torch.float64)  # [B, H, N, D]
    angles = torch.randn(2, 1, 5, 4, generator=g, dtype=torch.float64)  # [B, 1, N, P]
    out = apply_rotation(x, *rotation_tables(angles))
    pairs = torch.stack((x[..., :4], x[..., 4:]), -1)  # [B, H, N, P, 2]
    expected = (rotation_matrix(angles) @ pairs[..., None])[..., 0]  # [B, H, N, P, 2]
    torch.testing.assert_close(out, torch.cat((expected[..., 0], expected[..., 1]), -1))


def test_inverse_rotation_and_norm():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(4, 6, 16, generator=g, dtype=torch.float64)
    cos, sin = rotation_tables(torch.randn(4, 6, 8, generator=g, dtype=torch.float64) * 50)
    y = apply_rotation(x, cos, sin)
    torch.testing.assert_close(y.norm(dim=-1), x.norm(dim=-1))
    torch.testing.assert_close(apply_rotation(y, cos, -sin), x)


def test_scores_depend_on_angle_difference_only():
    g = torch.Generator().manual_seed(2)
    q, k = torch.randn(2, 8, generator=g, dtype=torch.float64)
    a, b = torch.randn(2, 4, generator=g, dtype=torch.float64) * 10
    score = apply_rotation(q, *rotation_tables(a)) @ apply_rotation(k, *rotation_tables(b))
    relative = rotation_matrix(b - a)  # [P, 2, 2]
    qp, kp = torch.stack((q[:4], q[4:]), -1), torch.stack((k[:4], k[4:]), -1)  # [P, 2]
    expected = torch.einsum("pi,pij,pj->", qp, relative, kp)
    torch.testing.assert_close(score, expected)


def test_position_frequencies_span_wavelengths():
    freqs = position_frequencies(8, 1.0, 1000.0)
    wavelengths = 2 * math.pi / freqs.double()
    ends = torch.tensor([1.0, 1000.0], dtype=torch.float64)
    torch.testing.assert_close(wavelengths[[0, -1]], ends, rtol=1e-6, atol=0)
    ratios = wavelengths[1:] / wavelengths[:-1]
    step = torch.full_like(ratios, 1000.0 ** (1 / 7))
    torch.testing.assert_close(ratios, step, rtol=1e-5, atol=0)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(num_frequencies=0),
        dict(num_frequencies=4, min_wavelength=0.0),
        dict(num_frequencies=4, min_wavelength=5.0, max_wavelength=1.0),
    ],
)
def test_position_frequencies_reject_bad_arguments(kwargs):
    with pytest.raises(ValueError, match="Expected"):
        position_frequencies(**kwargs)


def test_position_angles_split_x_then_y():
    freqs = torch.tensor([1.0, 0.5])
    xy = torch.tensor([[[2.0, -3.0]]])  # [B, N, 2]
    angles = position_angles(xy, freqs)
    torch.testing.assert_close(angles, torch.tensor([[[2.0, 1.0, -3.0, -1.5]]]))


def test_heading_angles_identity_and_harmonics():
    theta = torch.tensor([0.3, -1.2])
    torch.testing.assert_close(heading_angles(theta, 4), theta[:, None].expand(2, 4))
    expected = theta[:, None] * torch.tensor([1.0, 2.0, 3.0, 1.0, 2.0])
    torch.testing.assert_close(heading_angles(theta, 5, harmonics=3), expected)
    with pytest.raises(ValueError, match="harmonics"):
        heading_angles(theta, 4, harmonics=0)


def test_heading_tables_are_periodic_multi_frequency_ones_are_not():
    theta = torch.tensor([1.0, -2.5, 0.25], dtype=torch.float64)
    for harmonics in (1, 4):
        a = rotation_tables(heading_angles(theta, 8, harmonics))
        b = rotation_tables(heading_angles(theta + 2 * math.pi, 8, harmonics))
        torch.testing.assert_close(a, b)
    a = rotation_tables(multi_frequency_angles(theta, 8))
    b = rotation_tables(multi_frequency_angles(theta + 2 * math.pi, 8))
    torch.testing.assert_close(a[0][..., 0], b[0][..., 0])  # frequency 1 is periodic ...
    assert (a[0][..., 1:] - b[0][..., 1:]).abs().max() > 0.1  # ... the others are not


def test_tables_stay_float32_under_autocast():
    angles = torch.tensor([12345.678, -0.5])  # km-scale phase that bf16 would destroy
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        cos, sin = rotation_tables(angles)
    assert cos.dtype == torch.float32 and sin.dtype == torch.float32
    expected = torch.cos(angles.double()).float()
    torch.testing.assert_close(cos, torch.cat((expected, expected)), atol=1e-3, rtol=0)


def test_tables_are_duplicated_cos_and_signed_sin():
    angles = torch.tensor([0.25, -1.5, 2.0])
    cos, sin = rotation_tables(angles)
    torch.testing.assert_close(cos, torch.cat((angles.cos(), angles.cos())))
    torch.testing.assert_close(sin, torch.cat((-angles.sin(), angles.sin())))


def test_weights_reproduce_the_angle_definitions():
    g = torch.Generator().manual_seed(5)
    pose = torch.randn(2, 7, 3, generator=g, dtype=torch.float64) * 30
    freqs = position_frequencies(3, 1.0, 1000.0, dtype=torch.float64)
    position = position_angles(pose[..., :2], freqs)
    torch.testing.assert_close(pose @ position_weights(freqs).T, position)
    torch.testing.assert_close(pose @ heading_weights(5, 3).T, heading_angles(pose[..., 2], 5, 3))
    multi = multi_frequency_angles(pose[..., 2], 6)
    torch.testing.assert_close(pose @ multi_frequency_weights(6).T, multi)


def test_pose_tables_equal_tables_of_the_angles():
    g = torch.Generator().manual_seed(6)
    pose = torch.randn(2, 7, 3, generator=g, dtype=torch.float64) * 30
    freqs = position_frequencies(2, 1.0, 1000.0, dtype=torch.float64)
    weights = torch.stack((position_weights(freqs), heading_weights(4, 2)))  # [G=2, P=4, 3]
    cos, sin = pose_rotation_tables(pose, table_weights(weights), groups=2)  # [2, 7, 2, 8]
    angles = torch.einsum("bnk,gpk->bngp", pose, weights)  # [2, 7, 2, 4]
    expected_cos, expected_sin = rotation_tables(angles)
    torch.testing.assert_close(cos, expected_cos)
    torch.testing.assert_close(sin, expected_sin)
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        cos32, _ = pose_rotation_tables(pose.float(), table_weights(weights).float(), groups=2)
    assert cos32.dtype == torch.float32
