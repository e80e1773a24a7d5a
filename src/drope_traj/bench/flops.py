"""FLOP counting that also sees CPU ``scaled_dot_product_attention``.

``torch.utils.flop_counter.FlopCounterMode`` has formulas for the CUDA SDPA kernels only; on CPU
(torch 2.13) SDPA dispatches to ``aten._scaled_dot_product_flash_attention_for_cpu`` and its
backward, which it counts as 0. This module maps those two ops onto torch's own SDPA formulas
(``sdpa_flop_count`` / ``sdpa_backward_flop_count``: 4 Nq Nk D per head forward, the recompute
plus three gradient matmuls backward), so a fused attention counts exactly what the same
attention written as matmuls counts. Masks and causality are not discounted (as in torch's
formulas). Shared by the attention and the model benchmarks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode, sdpa_backward_flop_count, sdpa_flop_count

__all__ = ["SDPA_FLOP_FORMULAS", "count_flops", "flop_counter"]

aten = torch.ops.aten


def _cpu_sdpa_flop(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    """Forward FLOPs of the CPU flash kernel: ``q @ k^T`` and ``p @ v``."""
    return sdpa_flop_count(query_shape, key_shape, value_shape)


def _cpu_sdpa_backward_flop(
    grad_out_shape, query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs
) -> int:
    """Backward FLOPs of the CPU flash kernel (scores recomputed, then dq, dk, dv)."""
    return sdpa_backward_flop_count(grad_out_shape, query_shape, key_shape, value_shape)


#: Extra formulas for ``FlopCounterMode(custom_mapping=...)``.
SDPA_FLOP_FORMULAS: dict[Any, Callable[..., int]] = {
    aten._scaled_dot_product_flash_attention_for_cpu: _cpu_sdpa_flop,
    aten._scaled_dot_product_flash_attention_for_cpu_backward: _cpu_sdpa_backward_flop,
}


def flop_counter() -> FlopCounterMode:
    """A silent ``FlopCounterMode`` that also counts CPU SDPA."""
    return FlopCounterMode(display=False, custom_mapping=SDPA_FLOP_FORMULAS)


def count_flops(fn: Callable[[], Any]) -> int:
    """Total FLOPs of everything ``fn()`` runs (forward and, if it calls it, backward).

    Args:
        fn: a no-argument callable, e.g. one forward + backward step.

    Returns:
        total FLOPs as counted by ``FlopCounterMode`` (matmul-like ops only; elementwise ops,
        softmax, trig and gathers count 0, as in torch's counter).
    """
    with flop_counter() as counter:
        fn()
    return int(counter.get_total_flops())
