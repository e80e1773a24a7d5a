"""Plane geometry on tensors that several rooms share: the angle wrap and oriented-box corners.

One home each, so that the network, the metrics, the data stages and the renderer compute them
the same way. The numpy helpers of polylines and ragged rows are in :mod:`drope_traj.core.rows`
(the WOMD reader uses them and does not load torch).
"""

from __future__ import annotations

import math

import torch


def wrap_angle(angle: torch.Tensor, pi: float = math.pi) -> torch.Tensor:
    """Wrap angles to ``[-pi, pi)`` with a floor-mod, as ``(a + pi) % 2pi - pi`` does.

    ``pi`` is a parameter for the WOSAC metrics, which pass float32 pi
    (``metrics.geometry.PI32``, what the official code's ``np.pi`` becomes inside float32
    arithmetic) so that float64 scenes wrap exactly as float32 ones.
    """
    return torch.remainder(angle + pi, 2.0 * pi) - pi


def box_corners(
    x: torch.Tensor,
    y: torch.Tensor,
    heading: torch.Tensor,
    length: torch.Tensor,
    width: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Corners of oriented boxes, counter-clockwise from front-left.

    Order: ``c + R(h)(+L/2, +W/2)``, ``(-L/2, +W/2)``, ``(-L/2, -W/2)``, ``(+L/2, -W/2)``.

    Shapes: inputs broadcast to ``[...]``; returns ``(cx, cy)`` each ``[..., 4]``.
    """
    cos, sin = torch.cos(heading), torch.sin(heading)
    sign_l = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=x.dtype, device=x.device)
    sign_w = torch.tensor([1.0, 1.0, -1.0, -1.0], dtype=x.dtype, device=x.device)
    half_l = (length / 2).unsqueeze(-1) * sign_l  # [..., 4]
    half_w = (width / 2).unsqueeze(-1) * sign_w  # [..., 4]
    cx = x.unsqueeze(-1) + cos.unsqueeze(-1) * half_l - sin.unsqueeze(-1) * half_w
    cy = y.unsqueeze(-1) + sin.unsqueeze(-1) * half_l + cos.unsqueeze(-1) * half_w
    return cx, cy


__all__ = ["box_corners", "wrap_angle"]
