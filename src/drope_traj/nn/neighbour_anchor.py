"""Where the other agents are, in the agent's own frame: the leader ahead and the nearest one.

The map anchor (:mod:`drope_traj.nn.map_anchor`) exists because attention values describe each
key in its own frame, so a token learns *that* a key is near, not where it lies relative to
itself. Agent-agent attention has the same blind spot, and closed loop it shows: the policy's
collision rate sits near constant velocity's, mostly rear ends into standing queues and head-on
drifts into the oncoming lane (``results/collisions.md``). These features hand each agent step
what a car-following controller reads, computed from the same step's poses of the others:

- the **leader**: the nearest valid agent ahead whose centre lies inside a corridor as wide as
  the two agents plus a margin: bumper-to-bumper gap, lateral offset, and its velocity relative
  to the agent's, in the agent's frame;
- the **nearest** valid agent in any direction: its centre offset and relative velocity.

All are relative poses and velocities, so every attention variant keeps its invariance to a
rigid motion of the scene. In a rollout the features of a new step use the simulated poses of
that step, like the rest of its token.

Shapes: B scenes, A agents, T steps, N = B * T per-step slices.
"""

from __future__ import annotations

import torch
from einops import rearrange

#: Channels of :func:`neighbour_features`.
NUM_NEIGHBOUR_FEATURES = 10


def _local(v: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Scene-frame vectors ``v [N, A, A, 2]`` in the frame of row agent i (``cos, sin [N, A]``)."""
    c, s = cos[:, :, None], sin[:, :, None]  # [N, A, 1]
    return torch.stack((c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]), dim=-1)


def _pick(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x [N, A, A, C]`` at column ``index [N, A]`` -> ``[N, A, C]``."""
    return x.gather(2, index[..., None, None].expand(-1, -1, 1, x.shape[-1]))[:, :, 0]


def neighbour_features(
    pos: torch.Tensor,
    heading: torch.Tensor,
    speed: torch.Tensor,
    size: torch.Tensor,
    valid: torch.Tensor,
    lead_reach: float = 50.0,
    near_reach: float = 20.0,
    corridor_margin: float = 0.5,
) -> torch.Tensor:
    """Leader and nearest agent of every agent step, in its own frame, scaled to ~unit range.

    Args:
        pos: ``[B, A, T, 2]`` scene-frame positions.
        heading: ``[B, A, T]``.
        speed: ``[B, A, T]`` m/s along the heading (no side slip).
        size: ``[B, A, 3]`` length, width, height in metres.
        valid: ``[B, A, T]`` bool; invalid agents are nobody's neighbour and get zeros.
        lead_reach: a leader farther ahead than this many metres is "none".
        near_reach: the nearest agent's offset is clipped to this many metres (none beyond).
        corridor_margin: metres added to the half widths of both agents for the leader corridor.

    Returns:
        ``[B, A, T, 10]``: leader gap and lateral offset (2), leader relative velocity (2),
        leader found, nearest offset (2), nearest relative velocity (2), nearest found;
        distances in units of 10 m, velocities in units of 10 m/s.
    """
    b, a, t = valid.shape
    p = rearrange(pos, "b a t s -> (b t) a s")  # [N, A, 2]
    h = rearrange(heading, "b a t -> (b t) a")  # [N, A]
    ok = rearrange(valid, "b a t -> (b t) a")  # [N, A]
    length, width = (
        size[:, None, :, i].expand(b, t, a).reshape(b * t, a) for i in (0, 1)
    )  # [N, A] each
    cos, sin = torch.cos(h), torch.sin(h)  # [N, A]
    vel = rearrange(speed, "b a t -> (b t) a")[..., None] * torch.stack((cos, sin), -1)  # [N, A, 2]

    offset = _local(p[:, None] - p[:, :, None], cos, sin)  # [N, A(i), A(j), 2]: j seen from i
    rel_vel = _local(vel[:, None] - vel[:, :, None], cos, sin)  # [N, A, A, 2]
    others = ok[:, :, None] & ok[:, None, :]  # [N, A, A]
    others &= ~torch.eye(a, dtype=torch.bool, device=valid.device)
    dx, dy = offset[..., 0], offset[..., 1]  # [N, A, A]

    half_widths = (width[:, :, None] + width[:, None, :]) / 2 + corridor_margin  # [N, A, A]
    gap = dx - (length[:, :, None] + length[:, None, :]) / 2  # bumper to bumper, [N, A, A]
    ahead = others & (dx > 0) & (dy.abs() < half_widths) & (gap < lead_reach)
    lead_key = dx.masked_fill(~ahead, float("inf"))
    lead = lead_key.argmin(-1)  # [N, A]
    lead_found = ahead.any(-1) & ok  # [N, A]
    lead_gap = torch.stack((gap, dy), -1)  # [N, A, A, 2]

    dist = offset.norm(dim=-1).masked_fill(~others, float("inf"))  # [N, A, A]
    near = dist.argmin(-1)
    near_found = (dist.amin(-1) < near_reach) & ok  # [N, A]

    def found(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return torch.where(mask[..., None], x, torch.zeros_like(x))

    feats = torch.cat(
        (
            found(_pick(lead_gap, lead).clamp(-lead_reach, lead_reach) / 10.0, lead_found),
            found(_pick(rel_vel, lead) / 10.0, lead_found),
            lead_found[..., None].to(pos.dtype),
            found(_pick(offset, near) / 10.0, near_found),
            found(_pick(rel_vel, near) / 10.0, near_found),
            near_found[..., None].to(pos.dtype),
        ),
        dim=-1,
    )  # [N, A, 10]
    return rearrange(feats, "(b t) a f -> b a t f", b=b)


__all__ = ["NUM_NEIGHBOUR_FEATURES", "neighbour_features"]
