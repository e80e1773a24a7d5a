"""Rotary position maths as pure functions: 2-D RoPE over positions, DRoPE over headings.

References:
    Su et al., "RoFormer: Enhanced Transformer with Rotary Position Embedding", 2021.
    Zhao et al., "DRoPE: Directional Rotary Position Embedding for Efficient Agent Interaction
    Modeling", 2025.
    The function split follows lucidrains/rotary-embedding-torch (``rotate_half``,
    ``apply_rotary_emb``, ``get_axial_freqs``), written afresh for 2-D metric positions.

Pair layout ("split halves"): a feature vector ``x`` of width ``D`` holds ``P = D // 2`` rotation
pairs, pair ``i`` being ``(x[..., i], x[..., i + P])``. Rotating by angle ``a`` maps the pair
``(u, w)`` to ``(u cos a - w sin a, u sin a + w cos a)``. Split halves keeps both halves contiguous,
so ``apply_rotation`` is one roll and two multiply-adds over contiguous memory (no strided gathers
and no complex-number round trip); ``tests/nn/test_rotary.py`` pins the convention.

Angle tables have shape ``[..., N, P]`` (one angle per token and pair); ``rotation_tables`` turns
them into full-width ``cos = [c, c]`` and ``sin = [-s, s]`` tables ``[..., N, D]`` once per call,
in float32 even under autocast, and callers broadcast those over heads.

Every table used here is *linear in the pose*: the angle of pair ``p`` is ``W[p] . (x, y, theta)``
for a fixed weight row ``W[p]`` (``position_weights``, ``heading_weights``,
``multi_frequency_weights``). ``pose_rotation_tables`` exploits that: one small matmul of the
poses with ``table_weights(W)`` gives every variant's angles, whatever mix of position and
heading pairs it uses. The ``*_angles`` functions are the readable definitions the tests hold
the weights to.

Because a rotation by ``a_i`` on the query and ``a_j`` on the key gives the score
``<R(a_i) q, R(a_j) k> = q^T R(a_j - a_i) k``, a table that is linear in position gives
translation-invariant scores (RoPE), and a table that is an integer multiple of the heading gives
scores that are exactly 2*pi-periodic in each token's heading (DRoPE).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "apply_rotation",
    "at_least_float32",
    "heading_angles",
    "heading_weights",
    "multi_frequency_angles",
    "multi_frequency_weights",
    "pose_rotation_tables",
    "position_angles",
    "position_frequencies",
    "position_weights",
    "rotation_tables",
    "table_weights",
]


def at_least_float32(x: Tensor) -> Tensor:
    """``x`` in float32, or unchanged if it is already float64 (float64 reference tests)."""
    return x if x.dtype == torch.float64 else x.float()


def position_frequencies(
    num_frequencies: int,
    min_wavelength: float = 1.0,
    max_wavelength: float = 1000.0,
    device: torch.device | None = None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Angular frequencies ``2 pi / wavelength`` spaced geometrically between two wavelengths.

    Metres need their own range: the NLP default (``base = 10000`` over token indices) would give
    wavelengths from ~6 m to ~60 km, too coarse for lane-level geometry. The default 1 m .. 1 km
    resolves a lane width and still distinguishes agents across a whole WOMD scene.

    Args:
        num_frequencies: how many frequencies (one per rotation pair and axis).
        min_wavelength: shortest wavelength, in metres.
        max_wavelength: longest wavelength, in metres.
        device: where to build the tensor.
        dtype: result dtype (the maths runs in float64).

    Returns:
        tensor ``[num_frequencies]``, highest frequency first.

    Raises:
        ValueError: on a non-positive count or a wavelength range that is not ``0 < min <= max``.
    """
    if num_frequencies < 1:
        raise ValueError(f"Expected num_frequencies >= 1, but got {num_frequencies}")
    if not 0.0 < min_wavelength <= max_wavelength:
        raise ValueError(
            "Expected 0 < min_wavelength <= max_wavelength, but got "
            f"min_wavelength={min_wavelength}, max_wavelength={max_wavelength}"
        )
    wavelengths = torch.logspace(
        math.log10(min_wavelength),
        math.log10(max_wavelength),
        num_frequencies,
        dtype=torch.float64,
        device=device,
    )  # [F]
    return (2.0 * math.pi / wavelengths).to(dtype)  # [F]


def position_angles(xy: Tensor, frequencies: Tensor) -> Tensor:
    """RoPE angle table for 2-D positions: the first half of the pairs turns with x, the rest y.

    Args:
        xy: positions in metres, ``[..., N, 2]``.
        frequencies: angular frequencies from ``position_frequencies``, ``[F]``.

    Returns:
        angles ``[..., N, 2F]`` (float32, or float64 for float64 input): pair ``l < F`` has
        angle ``x * w_l``, pair ``F + l`` has ``y * w_l``.
    """
    xy = at_least_float32(xy)
    angles = xy[..., :, None] * frequencies  # [..., N, 2, F]
    return angles.flatten(-2)  # [..., N, 2F]


def heading_angles(heading: Tensor, num_pairs: int, harmonics: int = 1) -> Tensor:
    """DRoPE angle table: every pair turns by the token's heading (times an integer harmonic).

    With ``harmonics = 1`` every pair gets the same angle ``theta`` (the paper's identity scalar).
    With ``harmonics = K`` pair ``i`` turns by ``(i mod K + 1) * theta``: integer multiples keep the
    score exactly 2*pi-periodic while the higher harmonics resolve smaller heading differences.

    Args:
        heading: headings in radians, ``[..., N]``.
        num_pairs: number of rotation pairs to fill.
        harmonics: largest integer harmonic ``K >= 1``.

    Returns:
        angles ``[..., N, num_pairs]`` (float32, or float64 for float64 input).

    Raises:
        ValueError: if ``harmonics < 1`` or ``num_pairs < 1``.
    """
    if harmonics < 1:
        raise ValueError(f"Expected harmonics >= 1, but got {harmonics}")
    if num_pairs < 1:
        raise ValueError(f"Expected num_pairs >= 1, but got {num_pairs}")
    heading = at_least_float32(heading)
    if harmonics == 1:
        return heading[..., None].expand(*heading.shape, num_pairs)  # [..., N, P]
    multiples = torch.arange(num_pairs, device=heading.device) % harmonics + 1  # [P]
    return heading[..., None] * multiples.to(heading.dtype)  # [..., N, P]


def multi_frequency_angles(value: Tensor, num_pairs: int, base: float = 10000.0) -> Tensor:
    """Standard 1-D RoPE table ``value * base^(-i / P)`` over ``P`` pairs.

    Applied to a heading this is the paper's failure case (``rope_only``): apart from ``i = 0`` the
    frequencies are not integers, so ``theta`` and ``theta + 2 pi`` give different rotations.

    Args:
        value: scalar per token, ``[..., N]``.
        num_pairs: number of pairs ``P``.
        base: frequency base (RoFormer uses 10000).

    Returns:
        angles ``[..., N, P]`` (float32, or float64 for float64 input).
    """
    if num_pairs < 1:
        raise ValueError(f"Expected num_pairs >= 1, but got {num_pairs}")
    exponents = torch.arange(num_pairs, device=value.device, dtype=torch.float64) / num_pairs
    frequencies = base ** (-exponents)  # [P] float64, cast to the value's dtype below
    value = at_least_float32(value)
    return value[..., None] * frequencies.to(value.dtype)  # [..., N, P]


def rotation_tables(angles: Tensor) -> tuple[Tensor, Tensor]:
    """Full-width ``cos`` / signed ``sin`` tables of an angle table, in at least float32.

    The tables are laid out for split-halves pairs so that ``apply_rotation`` is one roll and two
    multiply-adds: ``cos = [c, c]`` and ``sin = [-s, s]`` along the last dim. Angles of tens of
    thousands of radians (1 m wavelength, km-scale scenes) lose their phase in half precision, so
    the trigonometry always runs in float32 (float64 stays float64), with autocast disabled.

    Args:
        angles: ``[..., N, P]``.

    Returns:
        ``(cos, sin)``, each ``[..., N, 2P]``.
    """
    with torch.autocast(device_type=angles.device.type, enabled=False):
        angles = at_least_float32(angles)
        c, s = torch.cos(angles), torch.sin(angles)  # [..., N, P]
        return torch.cat((c, c), dim=-1), torch.cat((-s, s), dim=-1)  # [..., N, 2P]


def apply_rotation(x: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """Rotate the split-halves pairs of ``x`` by the angles behind ``rotation_tables``.

    ``roll(x, P)`` swaps the halves to ``[w, u]``, so ``x * cos + roll(x) * sin`` gives
    ``[u c - w s, w c + u s]``: each pair ``(u, w)`` turned by its angle, in three kernels.

    Args:
        x: features ``[..., N, D]`` with even ``D``.
        cos: ``[..., N, D]`` from ``rotation_tables``, broadcastable to ``x`` (e.g.
            ``[B, 1, N, D]`` against ``[B, H, N, D]``).
        sin: same shape as ``cos``. Pass ``-sin`` to rotate backwards.

    Returns:
        rotated features, same shape and dtype as ``x``.
    """
    half = x.shape[-1] // 2
    assert 2 * half == x.shape[-1] == cos.shape[-1], f"width mismatch: {x.shape} vs {cos.shape}"
    swapped = torch.roll(x, shifts=half, dims=-1)  # [..., N, D]: halves swapped
    return torch.addcmul(x * cos.to(x.dtype), swapped, sin.to(x.dtype))  # [..., N, D]


def position_weights(frequencies: Tensor) -> Tensor:
    """Pose-to-angle weights of 2-D RoPE: pair ``l < F`` turns by ``x w_l``, ``F + l`` by ``y w_l``.

    Args:
        frequencies: ``[F]`` angular frequencies (rad / m).

    Returns:
        ``[2F, 3]`` weights over ``(x, y, heading)``; same layout as ``position_angles``.
    """
    f = frequencies.shape[0]
    weights = frequencies.new_zeros(2 * f, 3)  # [2F, 3]
    weights[:f, 0] = frequencies
    weights[f:, 1] = frequencies
    return weights


def heading_weights(
    num_pairs: int, harmonics: int = 1, dtype: torch.dtype = torch.float64
) -> Tensor:
    """Pose-to-angle weights of DRoPE: pair ``i`` turns by ``(i mod K + 1) * theta``.

    Returns:
        ``[num_pairs, 3]``; same angles as ``heading_angles``.
    """
    if harmonics < 1:
        raise ValueError(f"Expected harmonics >= 1, but got {harmonics}")
    weights = torch.zeros(num_pairs, 3, dtype=dtype)  # [P, 3]
    weights[:, 2] = (torch.arange(num_pairs) % harmonics + 1).to(dtype)
    return weights


def multi_frequency_weights(
    num_pairs: int, base: float = 10000.0, dtype: torch.dtype = torch.float64
) -> Tensor:
    """Pose-to-angle weights of 1-D RoPE on the heading (``rope_only``): ``theta * base^(-i/P)``.

    Returns:
        ``[num_pairs, 3]``; same angles as ``multi_frequency_angles`` of the heading.
    """
    weights = torch.zeros(num_pairs, 3, dtype=dtype)  # [P, 3]
    weights[:, 2] = base ** (-torch.arange(num_pairs, dtype=torch.float64) / num_pairs)
    return weights.to(dtype)


def table_weights(weights: Tensor) -> Tensor:
    """Flatten angle weights ``[G, P, 3]`` into the ``[3, G*P]`` matrix of the table matmul.

    Column ``g * P + p`` holds the weights of pair ``p`` of group ``g``.
    """
    return weights.reshape(-1, 3).T.contiguous()  # [3, G*P]


def pose_rotation_tables(pose: Tensor, weights: Tensor, groups: int) -> tuple[Tensor, Tensor]:
    """Rotation tables straight from poses: one small matmul for the angles, then trig.

    The trigonometry runs on the ``P`` distinct angles per group only (contiguous); the
    full-width layout of ``rotation_tables`` is then assembled by concatenation, which is cheaper
    than evaluating ``cos`` / ``sin`` on the duplicated halves.

    Args:
        pose: ``[..., N, 3]`` as ``(x, y, heading)``.
        weights: ``table_weights(W)`` for angle weights ``W [G, P, 3]``, i.e. ``[3, G*P]``, in
            the dtype the angles should be computed in (at least float32).
        groups: ``G``.

    Returns:
        ``(cos, sin)``, each ``[..., N, G, 2P]``: the same as ``rotation_tables`` of the angles
        ``pose @ W^T``.
    """
    if torch.is_autocast_enabled(pose.device.type):
        with torch.autocast(device_type=pose.device.type, enabled=False):
            return pose_rotation_tables(pose, weights, groups)
    angles = (at_least_float32(pose) @ weights).unflatten(-1, (groups, -1))  # [..., N, G, P]
    c, s = torch.cos(angles), torch.sin(angles)  # [..., N, G, P]
    return torch.cat((c, c), dim=-1), torch.cat((-s, s), dim=-1)  # [..., N, G, 2P]
