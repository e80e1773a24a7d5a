"""Geometry primitives against slow references (shapely polygons, brute-force arg-min)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

from drope_traj.core.geometry import box_corners, wrap_angle
from drope_traj.metrics.geometry import (
    PI32,
    SegmentIndex,
    box_signed_distance,
    central_diff,
    nearest_segment,
)


def test_wrap_angle_range_and_floor_mod():
    a = torch.tensor([-7.0, -math.pi, 0.0, math.pi, 3.5, 7.83], dtype=torch.float32)
    w = wrap_angle(a, pi=PI32)  # the metrics' wrap (float32 pi)
    assert (w >= -math.pi - 1e-6).all() and (w < math.pi).all()
    assert torch.allclose(torch.cos(w), torch.cos(a), atol=1e-5)
    assert w[3].item() == pytest.approx(-math.pi, abs=1e-6)  # +pi maps to -pi


def test_central_diff_nan_ends():
    d = central_diff(torch.tensor([0.0, 1.0, 4.0, 9.0]))
    assert torch.isnan(d[0]) and torch.isnan(d[-1])
    assert d[1:3].tolist() == [2.0, 4.0]


def _polygon(x, y, h, length, width):
    cx, cy = box_corners(*(torch.tensor(v, dtype=torch.float64) for v in (x, y, h, length, width)))
    return Polygon(list(zip(cx.tolist(), cy.tolist(), strict=True)))


def _reference_signed_distance(pa: Polygon, pb: Polygon) -> float:
    """Gap if disjoint; minus the minimum translation that separates them otherwise."""
    if not pa.intersects(pb):
        return pa.distance(pb)
    best = math.inf
    # Penetration depth of convex polygons: minimum over edge normals of both.
    for poly in (pa, pb):
        pts = np.asarray(poly.exterior.coords)[:-1]
        for i in range(len(pts)):
            e = pts[(i + 1) % len(pts)] - pts[i]
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            a = np.asarray(pa.exterior.coords) @ n
            b = np.asarray(pb.exterior.coords) @ n
            best = min(best, min(a.max() - b.min(), b.max() - a.min()))
    return -best


@pytest.mark.parametrize("seed", range(3))
def test_box_signed_distance_matches_shapely(seed):
    rng = np.random.default_rng(seed)
    n = 200
    ha, hb = rng.uniform(-7, 7, n), rng.uniform(-7, 7, n)
    la, wa, lb, wb = rng.uniform(0.5, 6, (4, n))
    dx, dy = rng.uniform(-8, 8, (2, n))
    got = box_signed_distance(
        *(torch.tensor(v) for v in (dx, dy, ha, la / 2, wa / 2, hb, lb / 2, wb / 2))
    )
    for i in range(n):
        ref = _reference_signed_distance(
            _polygon(0.0, 0.0, ha[i], la[i], wa[i]), _polygon(dx[i], dy[i], hb[i], lb[i], wb[i])
        )
        assert got[i].item() == pytest.approx(ref, abs=1e-9), i


def test_box_signed_distance_touching_is_zero():
    z = torch.tensor(0.0, dtype=torch.float64)
    one = torch.tensor(1.0, dtype=torch.float64)
    d = box_signed_distance(torch.tensor(2.0, dtype=torch.float64), z, z, one, one, z, one, one)
    assert d.item() == 0.0


def _brute_force(q, start, end, score):
    s = score(
        q[:, None].expand(-1, len(start), -1).reshape(-1, q.shape[1]),
        start[None].expand(len(q), -1, -1).reshape(-1, q.shape[1]),
        end[None].expand(len(q), -1, -1).reshape(-1, q.shape[1]),
    ).view(len(q), -1)
    return s.argmin(dim=1), s


def _dist(q, s, e):
    d = e - s
    t = (((q - s) * d).sum(-1) / (d * d).sum(-1)).clamp(0, 1)
    return torch.linalg.vector_norm(q - s - t[..., None] * d, dim=-1)


@pytest.mark.parametrize("leaf, cell", [(1, 5.0), (4, 15.0), (8, 1000.0)])
def test_nearest_segment_equals_brute_force(leaf, cell):
    rng = np.random.default_rng(leaf)
    # Three random-walk polylines, with one duplicated segment to exercise the tie rule.
    pts = [np.cumsum(rng.normal(0, 3, (40, 2)), axis=0) + rng.uniform(-50, 50, 2) for _ in range(3)]
    pts[2][:5] = pts[0][:5]
    starts = np.concatenate([p[:-1] for p in pts]).astype(np.float32)
    ends = np.concatenate([p[1:] for p in pts]).astype(np.float32)
    group = np.repeat(np.arange(3), 39)
    index = SegmentIndex.build(
        starts,
        ends,
        np.arange(len(starts)),
        group,
        np.stack([starts, ends], 1),
        "cpu",
        leaf_size=leaf,
        cell_size=cell,
    )
    q = torch.tensor(rng.uniform(-80, 80, (500, 2)), dtype=torch.float32)
    q[:10] = torch.tensor(pts[0][1:11], dtype=torch.float32)  # on shared vertices: ties
    got = nearest_segment(q, index, _dist)
    ref, scores = _brute_force(q, torch.tensor(starts), torch.tensor(ends), _dist)
    torch.testing.assert_close(scores[torch.arange(len(q)), got], scores.amin(1))
    assert torch.equal(got, ref)


@pytest.mark.parametrize("leaf, cell", [(1, 5.0), (4, 10.0), (8, 30.0)])
def test_grouped_nearest_segment_equals_brute_force_with_shuffled_order(leaf, cell):
    """Box-corner groups [Q, 4, 2] (shared pruning, per-point seeds) and a tie-break order
    that is not the segment index, with duplicated segments so that ties cross leaves."""
    rng = np.random.default_rng(10 + leaf)
    pts = [
        np.cumsum(rng.normal(0, 0.7, (60, 2)), axis=0) + rng.uniform(-15, 15, 2) for _ in range(4)
    ]
    pts[3][:8] = pts[1][:8]
    pts[2][20:30] = pts[0][20:30]
    starts = np.concatenate([p[:-1] for p in pts]).astype(np.float32)
    ends = np.concatenate([p[1:] for p in pts]).astype(np.float32)
    group = np.repeat(np.arange(4), 59)
    order = rng.permutation(len(starts)) * 3 + 7
    index = SegmentIndex.build(
        starts,
        ends,
        order,
        group,
        np.stack([starts, ends], 1),
        "cpu",
        leaf_size=leaf,
        cell_size=cell,
    )
    centre = torch.tensor(rng.uniform(-30, 30, (400, 2)), dtype=torch.float32)
    centre[:20] = torch.tensor(pts[1][1:21], dtype=torch.float32)
    heading = torch.tensor(rng.uniform(-3, 3, 400), dtype=torch.float32)
    cx, cy = box_corners(
        centre[:, 0], centre[:, 1], heading, torch.full((400,), 4.5), torch.full((400,), 2.0)
    )
    q = torch.stack([cx, cy], dim=-1)  # [400, 4, 2]
    q[20:40, 0] = torch.tensor(pts[3][:20], dtype=torch.float32)  # shared vertices: ties
    got = nearest_segment(q, index, _dist)
    _, scores = _brute_force(q.reshape(-1, 2), torch.tensor(starts), torch.tensor(ends), _dist)
    best = scores.amin(dim=1, keepdim=True)
    key = torch.where(scores == best, torch.as_tensor(order)[None], torch.iinfo(torch.int64).max)
    assert torch.equal(got.reshape(-1), key.argmin(dim=1))
    assert int((scores == best).sum(dim=1).gt(1).sum()) >= 20  # the ties were exercised


def test_nearest_segment_order_breaks_ties():
    starts = np.array([[0, 0], [0, 0]], np.float32)
    ends = np.array([[1, 0], [1, 0]], np.float32)
    index = SegmentIndex.build(
        starts, ends, np.array([5, 2]), np.array([0, 1]), np.stack([starts, ends], 1), "cpu"
    )
    assert nearest_segment(torch.tensor([[0.5, 1.0]]), index, _dist).item() == 1


def test_box_signed_distance_symmetric_and_rigid_invariant():
    rng = np.random.default_rng(7)
    n = 1000
    v = {
        k: torch.tensor(rng.uniform(lo, hi, n))
        for k, lo, hi in [
            ("dx", -10, 10),
            ("dy", -10, 10),
            ("ha", -7, 7),
            ("hb", -7, 7),
            ("la", 0.2, 4),
            ("wa", 0.2, 2),
            ("lb", 0.2, 4),
            ("wb", 0.2, 2),
        ]
    }
    ab = box_signed_distance(v["dx"], v["dy"], v["ha"], v["la"], v["wa"], v["hb"], v["lb"], v["wb"])
    ba = box_signed_distance(
        -v["dx"], -v["dy"], v["hb"], v["lb"], v["wb"], v["ha"], v["la"], v["wa"]
    )
    torch.testing.assert_close(ab, ba)
    phi = torch.tensor(rng.uniform(-4, 4, n))
    rx = torch.cos(phi) * v["dx"] - torch.sin(phi) * v["dy"]
    ry = torch.sin(phi) * v["dx"] + torch.cos(phi) * v["dy"]
    rot = box_signed_distance(
        rx, ry, v["ha"] + phi, v["la"], v["wa"], v["hb"] + phi, v["lb"], v["wb"]
    )
    torch.testing.assert_close(ab, rot)
