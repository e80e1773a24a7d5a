"""Pure tensor geometry for the WOSAC features: angles, boxes, box distances, nearest segments.

Every function broadcasts over leading dimensions and runs on CPU or CUDA. Nothing here knows
about scenarios; ``features.py`` composes these pieces into the official features.

Box distance: the official code builds the Minkowski-difference octagon of two shrunk boxes at
absolute float32 coordinates. Here the same signed distance is computed exactly from the
*relative* centre offset (separating axes for overlaps, vertex-to-box distances otherwise),
which is cheaper and agrees with the official value up to float32 rounding (~1e-3 m at WOMD
coordinate sizes, ../shared/docs/wosac-metrics.md §2.2).

Nearest segment: the road-edge and lane searches are exact arg-mins over every segment of a
map. ``SegmentClusters`` groups consecutive segments of a polyline into clusters with an xy
bounding circle, so each query evaluates only clusters whose circle lower bound does not exceed
an attained upper bound. The result is bit-identical to the brute-force arg-min (including the
first-index tie rule) at a fraction of the cost.

References: Ericson, *Real-Time Collision Detection* (2005), §4.4 (OBB separating axes) and
§5.1.2 (point-to-OBB distance).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

#: float32 pi, as the official code's ``np.pi`` becomes inside float32 arithmetic.
PI32 = float(np.float32(math.pi))


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap to ``[-pi, pi)`` with a floor-mod, as ``(a + pi) % 2pi - pi`` does."""
    return torch.remainder(angle + PI32, 2.0 * PI32) - PI32


def central_diff(values: Tensor) -> Tensor:
    """``(f[t+1] - f[t-1]) / 2`` along the last axis, NaN at both ends.

    Shapes: ``[..., T] -> [..., T]``.
    """
    pad = torch.full_like(values[..., :1], float("nan"))
    return torch.cat([pad, (values[..., 2:] - values[..., :-2]) / 2, pad], dim=-1)


def box_corners(
    x: Tensor, y: Tensor, heading: Tensor, length: Tensor, width: Tensor
) -> tuple[Tensor, Tensor]:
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


def _point_to_box_distance(px: Tensor, py: Tensor, half_l: Tensor, half_w: Tensor) -> Tensor:
    """Euclidean distance from points given in a box's own frame to that box (0 inside)."""
    ex = (px.abs() - half_l).clamp(min=0)
    ey = (py.abs() - half_w).clamp(min=0)
    return torch.sqrt(ex * ex + ey * ey)


def box_signed_distance(
    dx: Tensor,
    dy: Tensor,
    heading_a: Tensor,
    half_l_a: Tensor,
    half_w_a: Tensor,
    heading_b: Tensor,
    half_l_b: Tensor,
    half_w_b: Tensor,
) -> Tensor:
    """Signed distance between two oriented rectangles: gap if disjoint, minus depth if overlapping.

    ``(dx, dy)`` is the centre of B minus the centre of A. The value equals the signed distance
    from the origin to the Minkowski difference ``A (+) (-B)``.

    Shapes: every input broadcasts to ``[...]``; returns ``[...]``.
    """
    ca, sa = torch.cos(heading_a), torch.sin(heading_a)
    cb, sb = torch.cos(heading_b), torch.sin(heading_b)
    # Relative rotation terms: |u_a . u_b| = |cos(hb - ha)|, |u_a . v_b| = |sin(hb - ha)|.
    cos_ab = (ca * cb + sa * sb).abs()
    sin_ab = (ca * sb - sa * cb).abs()
    # Offset in A's frame and in B's frame.
    ax = ca * dx + sa * dy
    ay = -sa * dx + ca * dy
    bx = cb * dx + sb * dy
    by = -sb * dx + cb * dy
    # Separating axes: A's two axes and B's two axes.
    sep = torch.stack(
        [
            ax.abs() - half_l_a - (half_l_b * cos_ab + half_w_b * sin_ab),
            ay.abs() - half_w_a - (half_l_b * sin_ab + half_w_b * cos_ab),
            bx.abs() - half_l_b - (half_l_a * cos_ab + half_w_a * sin_ab),
            by.abs() - half_w_b - (half_l_a * sin_ab + half_w_a * cos_ab),
        ],
        dim=-1,
    ).amax(dim=-1)
    # Disjoint: the closest pair always involves a vertex of one box.
    sign_l = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=dx.dtype, device=dx.device)
    sign_w = torch.tensor([1.0, 1.0, -1.0, -1.0], dtype=dx.dtype, device=dx.device)
    rel_c = (ca * cb + sa * sb).unsqueeze(-1)  # cos(hb - ha)
    rel_s = (ca * sb - sa * cb).unsqueeze(-1)  # sin(hb - ha)
    lb = half_l_b.unsqueeze(-1) * sign_l
    wb = half_w_b.unsqueeze(-1) * sign_w
    # Vertices of B in A's frame.
    vbx = ax.unsqueeze(-1) + rel_c * lb - rel_s * wb
    vby = ay.unsqueeze(-1) + rel_s * lb + rel_c * wb
    d_b_in_a = _point_to_box_distance(vbx, vby, half_l_a.unsqueeze(-1), half_w_a.unsqueeze(-1))
    la = half_l_a.unsqueeze(-1) * sign_l
    wa = half_w_a.unsqueeze(-1) * sign_w
    # Vertices of A in B's frame (A's centre is at -offset; rotation by ha - hb).
    vax = -bx.unsqueeze(-1) + rel_c * la + rel_s * wa
    vay = -by.unsqueeze(-1) - rel_s * la + rel_c * wa
    d_a_in_b = _point_to_box_distance(vax, vay, half_l_b.unsqueeze(-1), half_w_b.unsqueeze(-1))
    gap = torch.minimum(d_b_in_a.amin(dim=-1), d_a_in_b.amin(dim=-1))
    return torch.where(sep > 0, gap, sep)


# --------------------------------------------------------------------------------------------
# Exact nearest-segment search
# --------------------------------------------------------------------------------------------

#: A segment score: ``(query [n, D], start [n, D], end [n, D]) -> score [n]``.
SegmentScore = Callable[[Tensor, Tensor, Tensor], Tensor]


@dataclass
class SegmentClusters:
    """Segments grouped into clusters of consecutive segments, each with an xy bounding circle.

    The circle must satisfy ``score(q, segment) >= |q_xy - centre| - radius`` for every segment
    of the cluster; the caller chooses which points the circle covers to make that hold.

    Shapes: G segments, K clusters of at most C members.
    """

    start: Tensor  # [G, D]
    end: Tensor  # [G, D]
    order: Tensor  # [G] int64, tie-break key (smaller wins)
    members: Tensor  # [K, C] int64, segment indices, -1 padding
    centre: Tensor  # [K, 2]
    radius: Tensor  # [K]

    @property
    def num_segments(self) -> int:
        return int(self.start.shape[0])

    @staticmethod
    def build(
        start: np.ndarray,
        end: np.ndarray,
        order: np.ndarray,
        group: np.ndarray,
        cover: np.ndarray,
        cluster_size: int,
        device: torch.device | str,
        dtype: torch.dtype = torch.float32,
    ) -> SegmentClusters:
        """Cluster consecutive segments of each group (polyline).

        Args:
            start, end: ``[G, D]`` segment end points, in search order within each group.
            order: ``[G]`` tie-break key of each segment.
            group: ``[G]`` polyline index of each segment, non-decreasing.
            cover: ``[G, Pc, 2]`` xy points whose hull contains every point that can score a
                segment (e.g. its two ends); the circle covers all of them.
            cluster_size: at most this many segments per cluster.
            device, dtype: where the tensors live.
        """
        g = start.shape[0]
        if g == 0:
            empty = np.zeros((0, 2))
            return SegmentClusters(
                start=torch.as_tensor(start, dtype=dtype, device=device),
                end=torch.as_tensor(end, dtype=dtype, device=device),
                order=torch.as_tensor(order, dtype=torch.int64, device=device),
                members=torch.zeros((0, cluster_size), dtype=torch.int64, device=device),
                centre=torch.as_tensor(empty, dtype=dtype, device=device),
                radius=torch.zeros(0, dtype=dtype, device=device),
            )
        # Local index of each segment within its group, then its cluster.
        first = np.r_[True, group[1:] != group[:-1]]
        group_start = np.maximum.accumulate(np.where(first, np.arange(g), 0))
        local = np.arange(g) - group_start
        new_cluster = first | (local % cluster_size == 0)
        cluster = np.cumsum(new_cluster) - 1  # [G]
        k = int(cluster[-1]) + 1
        slot = local % cluster_size
        members = np.full((k, cluster_size), -1, dtype=np.int64)
        members[cluster, slot] = np.arange(g)
        cover = cover.astype(np.float64)
        lo = np.full((k, 2), np.inf)
        hi = np.full((k, 2), -np.inf)
        np.minimum.at(lo, cluster, cover.min(axis=1))
        np.maximum.at(hi, cluster, cover.max(axis=1))
        centre = (lo + hi) / 2
        dist = np.linalg.norm(cover - centre[cluster][:, None, :], axis=-1).max(axis=1)
        radius = np.zeros(k)
        np.maximum.at(radius, cluster, dist)
        # Float32 rounding of the bound must never prune a true candidate: pad the radius.
        radius = radius * (1 + 1e-6) + 1e-3
        return SegmentClusters(
            start=torch.as_tensor(start, dtype=dtype, device=device),
            end=torch.as_tensor(end, dtype=dtype, device=device),
            order=torch.as_tensor(order, dtype=torch.int64, device=device),
            members=torch.as_tensor(members, device=device),
            centre=torch.as_tensor(centre, dtype=dtype, device=device),
            radius=torch.as_tensor(radius, dtype=dtype, device=device),
        )


def nearest_segment(
    queries: Tensor,
    clusters: SegmentClusters,
    score: SegmentScore,
    extra_start: Tensor | None = None,
    extra_end: Tensor | None = None,
    extra_order: Tensor | None = None,
    chunk: int = 4_000_000,
) -> Tensor:
    """Exact arg-min of ``score`` over all segments, first in ``order`` on ties.

    ``extra_*`` are segments evaluated densely for every query (e.g. segments too long to
    cluster usefully); their indices follow the clustered ones (``G + i``).

    Shapes: queries ``[Q, D]``; returns ``[Q]`` int64 segment indices (``-1`` if there is no
    segment at all).
    """
    q_count = queries.shape[0]
    device = queries.device
    g = clusters.num_segments
    n_extra = 0 if extra_start is None else int(extra_start.shape[0])
    if q_count == 0 or g + n_extra == 0:
        return torch.full((q_count,), -1, dtype=torch.int64, device=device)
    inf = torch.tensor(float("inf"), dtype=queries.dtype, device=device)
    best_score = torch.full((q_count,), float("inf"), dtype=queries.dtype, device=device)
    if n_extra:
        qe = queries.unsqueeze(1).expand(-1, n_extra, -1).reshape(-1, queries.shape[-1])
        se = extra_start.unsqueeze(0).expand(q_count, -1, -1).reshape(qe.shape)
        ee = extra_end.unsqueeze(0).expand(q_count, -1, -1).reshape(qe.shape)
        extra_scores = score(qe, se, ee).view(q_count, n_extra)  # [Q, X]
        best_score = extra_scores.amin(dim=1)
    if g:
        # Lower bound per (query, cluster) and an attained upper bound from the best cluster.
        diff = queries[:, None, :2] - clusters.centre[None]  # [Q, K, 2]
        lower = (torch.linalg.vector_norm(diff, dim=-1) - clusters.radius).clamp(min=0)  # [Q, K]
        best_cluster = lower.argmin(dim=1)  # [Q]
        seg = clusters.members[best_cluster]  # [Q, C]
        ok = seg >= 0
        segc = seg.clamp(min=0)
        qc = queries.unsqueeze(1).expand(-1, seg.shape[1], -1)
        s_ub = score(
            qc.reshape(-1, queries.shape[-1]),
            clusters.start[segc].reshape(-1, queries.shape[-1]),
            clusters.end[segc].reshape(-1, queries.shape[-1]),
        ).view(seg.shape)
        upper = torch.minimum(torch.where(ok, s_ub, inf).amin(dim=1), best_score)  # [Q]
        q_idx, k_idx = torch.nonzero(lower <= upper[:, None], as_tuple=True)
        pair_seg = clusters.members[k_idx]  # [P, C]
        pair_q = q_idx.unsqueeze(1).expand_as(pair_seg)
        keep = pair_seg >= 0
        pair_seg, pair_q = pair_seg[keep], pair_q[keep]  # [P']
        pair_score = torch.empty(pair_seg.shape, dtype=queries.dtype, device=device)
        for lo in range(0, pair_seg.shape[0], chunk):
            sl = slice(lo, lo + chunk)
            pair_score[sl] = score(
                queries[pair_q[sl]], clusters.start[pair_seg[sl]], clusters.end[pair_seg[sl]]
            )
        best_score = best_score.scatter_reduce(0, pair_q, pair_score, reduce="amin")
    # Tie-break by order among the segments that reach the minimum.
    big = torch.iinfo(torch.int64).max
    best_order = torch.full((q_count,), big, dtype=torch.int64, device=device)
    if g:
        hit = pair_score == best_score[pair_q]
        best_order = best_order.scatter_reduce(
            0, pair_q[hit], clusters.order[pair_seg[hit]], reduce="amin"
        )
    if n_extra:
        hit = extra_scores == best_score[:, None]  # [Q, X]
        cand = torch.where(hit, extra_order[None, :].expand(q_count, -1), big)
        best_order = torch.minimum(best_order, cand.amin(dim=1))
    # Map the winning order key back to a segment index.
    all_order = clusters.order if not n_extra else torch.cat([clusters.order, extra_order])
    sorted_order, perm = torch.sort(all_order)
    pos = torch.searchsorted(sorted_order, best_order).clamp(max=sorted_order.shape[0] - 1)
    return perm[pos]
