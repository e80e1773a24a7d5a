"""FLOP counting sees CPU SDPA and counts it like the same attention written as matmuls."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from drope_traj.bench.flops import count_flops
from drope_traj.nn.attention import HeadByHeadAttention, PlainAttention


def tensors(b=2, h=3, nq=17, nk=23, d=8):
    g = torch.Generator().manual_seed(0)
    q = torch.randn(b, h, nq, d, generator=g, requires_grad=True)
    k = torch.randn(b, h, nk, d, generator=g, requires_grad=True)
    v = torch.randn(b, h, nk, d, generator=g, requires_grad=True)
    return q, k, v


def explicit(q, k, v):
    return torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1]), -1) @ v


def test_plain_counter_misses_cpu_sdpa():
    # Documents why bench.flops exists; if torch learns the formula this test tells us.
    q, k, v = tensors()
    with FlopCounterMode(display=False) as counter:
        F.scaled_dot_product_attention(q, k, v)
    assert counter.get_total_flops() == 0


@pytest.mark.parametrize("backward", [False, True])
def test_sdpa_counts_like_explicit_matmuls(backward):
    q, k, v = tensors()

    def run(attn):
        out = attn(q, k, v)
        if backward:
            out.sum().backward()

    fused = count_flops(lambda: run(F.scaled_dot_product_attention))
    forward_only = 2 * (2 * 2 * 3 * 17 * 23 * 8)  # q k^T and p v: 2 flops per MAC
    if not backward:
        assert fused == forward_only == count_flops(lambda: run(explicit))
    else:
        # Backward: scores recomputed, then grads of p (dO v^T), v (p^T dO), q and k: 5 matmuls.
        assert fused == forward_only + 5 * (2 * 2 * 3 * 17 * 23 * 8)


def test_module_flops_add_projections_and_attention():
    module = PlainAttention(dim=32, num_heads=4)
    x = torch.randn(1, 64, 32)
    pose = torch.zeros(1, 64, 3)
    flops = count_flops(lambda: module(x, x, pose, pose))
    projections = 4 * 2 * 64 * 32 * 32
    attention = 2 * 2 * 64 * 64 * 32
    assert flops == projections + attention
    rotary = HeadByHeadAttention(dim=32, num_heads=4)
    # Rotations are elementwise; only the angle matmul pose [64, 3] @ [3, G * P] counts.
    tables = 2 * 64 * 3 * (2 * 4)
    assert count_flops(lambda: rotary(x, x, pose, pose)) == flops + tables
