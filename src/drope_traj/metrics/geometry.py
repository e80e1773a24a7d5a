"""Pure tensor geometry for the WOSAC features: float32 pi, boxes, box distances, nearest segments.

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

from drope_traj.core.rows import index_in_row

#: float32 pi, as the official code's ``np.pi`` becomes inside float32 arithmetic.
PI32 = float(np.float32(math.pi))


def central_diff(values: Tensor) -> Tensor:
    """``(f[t+1] - f[t-1]) / 2`` along the last axis, NaN at both ends.

    Shapes: ``[..., T] -> [..., T]``.
    """
    pad = torch.full_like(values[..., :1], float("nan"))
    return torch.cat([pad, (values[..., 2:] - values[..., :-2]) / 2, pad], dim=-1)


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


def _bounding_circles(
    points: np.ndarray, radii: np.ndarray, owner: np.ndarray, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """Circle per owner covering discs ``(points[i], radii[i])``; returns ``(centre, radius)``."""
    lo = np.full((count, 2), np.inf)
    hi = np.full((count, 2), -np.inf)
    np.minimum.at(lo, owner, points - radii[:, None])
    np.maximum.at(hi, owner, points + radii[:, None])
    centre = (lo + hi) / 2
    reach = np.linalg.norm(points - centre[owner], axis=-1) + radii
    radius = np.zeros(count)
    np.maximum.at(radius, owner, reach)
    return centre, radius


def _member_table(owner: np.ndarray, count: int) -> np.ndarray:
    """``[count, max members]`` table of the indices owned by each owner, ``-1`` padded."""
    order = np.argsort(owner, kind="stable")
    sizes = np.bincount(owner, minlength=count)
    width = max(int(sizes.max()) if sizes.size else 1, 1)
    slot = index_in_row(sizes)
    table = np.full((count, width), -1, dtype=np.int64)
    table[owner[order], slot] = order
    return table


def _sort_rows(table: np.ndarray, order: np.ndarray) -> np.ndarray:
    """``table`` with each row's members in increasing ``order``, ``-1`` padding last."""
    key = np.where(table >= 0, order[np.maximum(table, 0)], np.iinfo(np.int64).max)
    return np.take_along_axis(table, np.argsort(key, axis=1, kind="stable"), axis=1)


@dataclass
class SegmentIndex:
    """A three-level bounding-circle hierarchy over map segments for exact arg-min searches.

    Level 1 groups up to ``leaf_size`` consecutive segments of one polyline; level 2 groups the
    level-1 clusters whose centres fall into the same square grid cell; level 3 groups cells on
    a coarser grid (side doubled until about ``2 sqrt(K2)`` groups remain), so that a query
    compares against few circles before descending. Every circle bounds the score from below:
    ``score(q, seg) >= |q_xy - centre| - radius`` for each member segment, which holds when the
    caller's ``cover`` points contain every point the score can measure to.

    Shapes: G segments, K1 leaves of at most C1 segments, K2 cells of at most C2 leaves, K3
    blocks of at most C3 cells.
    """

    start: Tensor  # [G, D]
    end: Tensor  # [G, D]
    order: Tensor  # [G] int64, unique tie-break keys (smaller wins)
    leaf_members: Tensor  # [K1, C1] int64, increasing order along each row, -1 padded last
    leaf_centre: Tensor  # [K1, 2]
    leaf_radius: Tensor  # [K1]
    cell_members: Tensor  # [K2, C2] int64 leaf indices, -1 padded
    cell_centre: Tensor  # [K2, 2]
    cell_radius: Tensor  # [K2]
    block_members: Tensor  # [K3, C3] int64 cell indices, -1 padded
    block_centre: Tensor  # [K3, 2]
    block_radius: Tensor  # [K3]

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
        device: torch.device | str,
        leaf_size: int = 8,
        cell_size: float = 30.0,
        dtype: torch.dtype = torch.float32,
    ) -> SegmentIndex:
        """Index segments given in search order.

        Args:
            start, end: ``[G, D]`` segment end points.
            order: ``[G]`` unique tie-break key of each segment.
            group: ``[G]`` polyline of each segment; leaves never mix polylines.
            cover: ``[G, Pc, 2]`` xy points whose convex hull holds every point that the score
                of a segment measures distance to (the segment's ends for a plain distance).
            device: where the tensors live.
            leaf_size: segments per level-1 cluster.
            cell_size: grid cell side in metres for level 2.
            dtype: float dtype of the geometry.
        """
        g = start.shape[0]

        def as_t(a: np.ndarray, dt: torch.dtype = dtype) -> Tensor:
            return torch.as_tensor(np.asarray(a), dtype=dt, device=device)

        if g == 0:
            return SegmentIndex(
                as_t(start),
                as_t(end),
                as_t(order, torch.int64),
                as_t(np.zeros((0, 1)), torch.int64),
                as_t(np.zeros((0, 2))),
                as_t(np.zeros(0)),
                as_t(np.zeros((0, 1)), torch.int64),
                as_t(np.zeros((0, 2))),
                as_t(np.zeros(0)),
                as_t(np.zeros((0, 1)), torch.int64),
                as_t(np.zeros((0, 2))),
                as_t(np.zeros(0)),
            )
        first = np.r_[True, group[1:] != group[:-1]]
        group_start = np.maximum.accumulate(np.where(first, np.arange(g), 0))
        local = np.arange(g) - group_start
        leaf = np.cumsum(first | (local % leaf_size == 0)) - 1  # [G]
        k1 = int(leaf[-1]) + 1
        cover = cover.astype(np.float64)
        c_pts = cover.reshape(-1, 2)
        c_owner = np.repeat(leaf, cover.shape[1])
        leaf_centre, leaf_radius = _bounding_circles(c_pts, np.zeros(len(c_pts)), c_owner, k1)
        cell_xy = np.floor(leaf_centre / cell_size).astype(np.int64)
        _, cell = np.unique(cell_xy, axis=0, return_inverse=True)
        cell = cell.reshape(-1)
        k2 = int(cell.max()) + 1
        cell_centre, cell_radius = _bounding_circles(leaf_centre, leaf_radius, cell, k2)
        block_size, max_blocks = cell_size, max(1, int(4 * math.sqrt(k2)))
        while True:
            block_size *= 2
            _, block = np.unique(
                np.floor(cell_centre / block_size).astype(np.int64), axis=0, return_inverse=True
            )
            block = block.reshape(-1)
            if int(block.max()) + 1 <= max_blocks:
                break
        k3 = int(block.max()) + 1
        block_centre, block_radius = _bounding_circles(cell_centre, cell_radius, block, k3)

        # Float32 rounding must never prune a true candidate: pad every radius.
        def pad(r: np.ndarray) -> np.ndarray:
            return r * (1 + 1e-6) + 1e-3

        return SegmentIndex(
            start=as_t(start),
            end=as_t(end),
            order=as_t(order, torch.int64),
            leaf_members=as_t(_sort_rows(_member_table(leaf, k1), order), torch.int64),
            leaf_centre=as_t(leaf_centre),
            leaf_radius=as_t(pad(leaf_radius)),
            cell_members=as_t(_member_table(cell, k2), torch.int64),
            cell_centre=as_t(cell_centre),
            cell_radius=as_t(pad(cell_radius)),
            block_members=as_t(_member_table(block, k3), torch.int64),
            block_centre=as_t(block_centre),
            block_radius=as_t(pad(block_radius)),
        )


def _lower_bound(q: Tensor, centre: Tensor, radius: Tensor) -> Tensor:
    """``|q - centre| - radius`` (may be negative), broadcasting: ``[..., 2] -> [...]``."""
    dx = q[..., 0] - centre[..., 0]
    dy = q[..., 1] - centre[..., 1]
    return torch.sqrt(dx * dx + dy * dy) - radius


def nearest_segment(
    queries: Tensor, index: SegmentIndex, score: SegmentScore, chunk: int = 1_000_000
) -> Tensor:
    """Exact arg-min of ``score`` over every indexed segment, smallest ``order`` on ties.

    Queries come in groups of M nearby points (e.g. the 4 corners of a box) that share the
    pruning: the bounds are taken at the group's centre and widened by the group's reach.
    Search: an attained upper bound per group from its most promising leaf, then only the cells
    and leaves whose lower bound does not exceed it are evaluated.

    ``score`` must broadcast: ``(q [..., D], start [..., D], end [..., D]) -> [...]``.

    Shapes: queries ``[Q, D]`` or ``[Q, M, D]``; returns ``[Q]`` or ``[Q, M]`` int64 segment
    indices (``-1`` when there is no segment).
    """
    flat = queries.dim() == 2
    if flat:
        queries = queries.unsqueeze(1)
    qn, m, _ = queries.shape
    device = queries.device
    if qn == 0 or index.num_segments == 0:
        out = torch.full((qn, m), -1, dtype=torch.int64, device=device)
        return out.squeeze(1) if flat else out
    inf = float("inf")
    centre = queries[..., :2].mean(dim=1)  # [Q, 2]
    reach = torch.linalg.vector_norm(queries[..., :2] - centre[:, None], dim=-1).amax(dim=1)

    # Segments of every leaf as padded rows, scored a whole leaf at a time.
    members = index.leaf_members  # [K1, C1]
    big = torch.iinfo(torch.int64).max
    leaf_start = index.start[members.clamp(min=0)]  # [K1, C1, D]
    leaf_end = index.end[members.clamp(min=0)]
    leaf_order = torch.where(members >= 0, index.order[members.clamp(min=0)], big)  # [K1, C1]
    rows_per_chunk = max(1, chunk // members.shape[1])

    def leaf_rows(q: Tensor, leaf: Tensor) -> tuple[Tensor, Tensor]:
        """Best score and its smallest order of points ``q [P, D]`` in leaves ``leaf [P]``."""
        best = torch.empty(leaf.shape, dtype=queries.dtype, device=device)
        key = torch.empty(leaf.shape, dtype=torch.int64, device=device)
        for lo in range(0, leaf.shape[0], rows_per_chunk):
            sl = slice(lo, lo + rows_per_chunk)
            lf = leaf[sl]
            sc = score(q[sl][:, None], leaf_start[lf], leaf_end[lf])  # [P, C1]
            order = leaf_order[lf]
            sc = torch.where(order < big, sc, inf)
            # Members are sorted by order, so the first minimum has the smallest order.
            best[sl], arg = sc.min(dim=1)
            key[sl] = torch.gather(order, 1, arg[:, None]).squeeze(1)
        return best, key

    def best_member(table: Tensor, key: Tensor, m_centre: Tensor, m_radius: Tensor) -> Tensor:
        members = table[key]  # [Q, C]
        safe = members.clamp(min=0)
        lb = _lower_bound(centre[:, None], m_centre[safe], m_radius[safe])
        lb = torch.where(members >= 0, lb, inf)
        return torch.gather(members, 1, lb.argmin(dim=1, keepdim=True)).squeeze(1)  # [Q]

    # Upper bound: best block, its best cell, its best leaf, that leaf's best segment per point.
    block_lb = (
        _lower_bound(centre[:, None], index.block_centre[None], index.block_radius) - reach[:, None]
    )  # [Q, K3]
    best_cell = best_member(
        index.block_members, block_lb.argmin(dim=1), index.cell_centre, index.cell_radius
    )
    best_leaf = best_member(index.cell_members, best_cell, index.leaf_centre, index.leaf_radius)
    flat_q = queries.reshape(qn * m, -1)  # [Q * M, D]
    first_leaf = best_leaf.repeat_interleave(m)  # [Q * M]
    upper_pt, upper_key = leaf_rows(flat_q, first_leaf)  # [Q * M] attained bounds
    upper = upper_pt.view(qn, m).amax(dim=1)  # [Q] bound of the group

    # Candidate blocks, cells and leaves per group, then leaves per point.
    def descend(pq: Tensor, key: Tensor, table: Tensor, m_centre: Tensor, m_radius: Tensor):
        """Members of ``table[key]`` whose group bound reaches ``upper``, as padded rows."""
        members = table[key]  # [P, C]
        safe = members.clamp(min=0)
        lb = _lower_bound(centre[pq][:, None], m_centre[safe], m_radius[safe]) - reach[pq][:, None]
        row, col = torch.nonzero((members >= 0) & (lb <= upper[pq][:, None]), as_tuple=True)
        return pq[row], members[row, col], lb[row, col]

    pq, pblock = torch.nonzero(block_lb <= upper[:, None], as_tuple=True)
    pq, pcell, _ = descend(pq, pblock, index.block_members, index.cell_centre, index.cell_radius)
    pq, pleaf, lb = descend(pq, pcell, index.cell_members, index.leaf_centre, index.leaf_radius)
    if m > 1:
        # Per-point bounds as [P, M] rows (no [P * M] index expansion before the filter).
        lb = _lower_bound(
            queries[pq, :, :2], index.leaf_centre[pleaf][:, None], index.leaf_radius[pleaf][:, None]
        )  # [P, M]
        row, col = torch.nonzero(lb <= upper_pt.view(qn, m)[pq], as_tuple=True)
        pt, pleaf, lb = pq[row] * m + col, pleaf[row], lb[row, col]
    else:
        pt = pq  # reach is 0: lb is already the point's own bound
    # Seed: per point, the candidate leaf with the smallest lower bound. Its attained score is
    # a much tighter bound than the group's (the true minimum never exceeds it), so only the
    # rows whose lower bound reaches it are evaluated next; ties stay in (<=).
    rows = pt.shape[0]
    min_lb = torch.full((qn * m,), inf, dtype=queries.dtype, device=device)
    min_lb = min_lb.scatter_reduce(0, pt, lb, reduce="amin")
    is_min = lb == min_lb[pt]
    row_id = torch.arange(rows, device=device)
    seed = torch.full((qn * m,), rows, dtype=torch.int64, device=device)
    seed = seed.scatter_reduce(0, pt[is_min], row_id[is_min], reduce="amin")
    seed = seed[seed < rows]  # [Q'] one row per point with candidates
    seed_pt = pt[seed]
    # A seed in the leaf of the first bound was evaluated already: reuse that row.
    seed_best, seed_order = upper_pt[seed_pt], upper_key[seed_pt]
    fresh = torch.nonzero(pleaf[seed] != first_leaf[seed_pt]).squeeze(1)
    fresh_best, fresh_order = leaf_rows(flat_q[seed_pt[fresh]], pleaf[seed[fresh]])
    seed_best[fresh], seed_order[fresh] = fresh_best, fresh_order
    upper_pt = upper_pt.clone()
    upper_pt[seed_pt] = torch.minimum(upper_pt[seed_pt], seed_best)
    rest = lb <= upper_pt[pt]
    rest[seed] = False
    rest_pt, rest_leaf = pt[rest], pleaf[rest]
    rest_best, rest_order = leaf_rows(flat_q[rest_pt], rest_leaf)
    pt = torch.cat([seed_pt, rest_pt])
    row_best = torch.cat([seed_best, rest_best])
    row_order = torch.cat([seed_order, rest_order])  # [P]
    best = torch.full((qn * m,), inf, dtype=queries.dtype, device=device)
    best = best.scatter_reduce(0, pt, row_best, reduce="amin")
    hit = row_best == best[pt]
    best_order = torch.full((qn * m,), big, dtype=torch.int64, device=device)
    best_order = best_order.scatter_reduce(0, pt[hit], row_order[hit], reduce="amin")
    sorted_order, perm = torch.sort(index.order)
    pos = torch.searchsorted(sorted_order, best_order).clamp(max=sorted_order.shape[0] - 1)
    out = perm[pos].view(qn, m)
    return out.squeeze(1) if flat else out
