"""Per-step features on hand-built scenes with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from drope_traj.core.geometry import box_corners
from drope_traj.metrics import features as F
from drope_traj.womd.arrays import MapKind
from tests.factories import road_scenario


def test_kinematics_constant_velocity_and_wrapped_yaw_rate():
    t = torch.arange(91, dtype=torch.float64) * 0.1
    x = 1000.0 + 10.0 * t
    heading = 3.0 + 1.0 * t  # crosses +pi: yaw rate stays 1 rad/s after wrapping
    k = F.kinematic_features(x, torch.zeros_like(x), torch.zeros_like(x), heading, 0.1)
    assert torch.isnan(k.linear_speed[[0, -1]]).all()
    assert torch.isnan(k.linear_acceleration[[0, 1, -2, -1]]).all()
    torch.testing.assert_close(k.linear_speed[1:-1], torch.full((89,), 10.0, dtype=torch.float64))
    torch.testing.assert_close(
        k.linear_acceleration[2:-2], torch.zeros(87, dtype=torch.float64), atol=1e-9, rtol=0
    )
    torch.testing.assert_close(k.angular_speed[1:-1], torch.ones(89, dtype=torch.float64))
    torch.testing.assert_close(
        k.angular_acceleration[2:-2], torch.zeros(87, dtype=torch.float64), atol=1e-6, rtol=0
    )


def _scene(xs, ys, hs, length=4.5, width=2.0, valid=None):
    x = torch.tensor(xs, dtype=torch.float64)[None, :, None]  # [N=1, S, T=1]
    y = torch.tensor(ys, dtype=torch.float64)[None, :, None]
    h = torch.tensor(hs, dtype=torch.float64)[None, :, None]
    s = x.shape[1]
    lw = (
        torch.full((s, 1), length, dtype=torch.float64),
        torch.full((s, 1), width, dtype=torch.float64),
    )
    v = (
        torch.ones_like(x, dtype=torch.bool)
        if valid is None
        else torch.tensor(valid)[None, :, None]
    )
    return x, y, h, lw[0], lw[1], v


def test_distance_to_nearest_object_rounded_boxes():
    # Aligned boxes 10 m apart: the rounding does not matter, gap = 10 - 4.5.
    x, y, h, L, W, v = _scene([0.0, 10.0, 5.5], [0.0, 0.0, 3.0], [0.0, 0.0, 0.0])
    d = F.distance_to_nearest_object(
        x[:, :2], y[:, :2], h[:, :2], L[:2], W[:2], v[:, :2], torch.tensor([0])
    )
    assert d.item() == pytest.approx(5.5)
    # Diagonal neighbour: cores (half 1.55 x 0.3) are 2.4 m apart on both axes, radius 0.7 each.
    d = F.distance_to_nearest_object(
        x[:, [0, 2]], y[:, [0, 2]], h[:, [0, 2]], L[:2], W[:2], v[:, :2], torch.tensor([0])
    )
    assert d.item() == pytest.approx(2.4 * math.sqrt(2) - 1.4)
    # Invalid partner: no pair, 1e10.
    x, y, h, L, W, v = _scene([0.0, 10.0], [0.0, 0.0], [0.0, 0.0], valid=[True, False])
    d = F.distance_to_nearest_object(x, y, h, L, W, v, torch.tensor([0]))
    assert d.item() == F.NO_OBJECT_DISTANCE


def test_time_to_collision_follows_leader_with_raw_headings():
    x, y, h, L, W, v = _scene([0.0, 20.0, 40.0], [0.0, 0.3, 0.0], [0.0, 0.05, 0.0])
    speed = torch.tensor([10.0, 5.0, 0.0], dtype=torch.float64)[None, :, None]
    ttc = F.time_to_collision(x, y, h, L, W, speed, v, torch.tensor([0]))
    # Leader 1 is followed (nearest ahead); gap along the ego axis minus both half extents.
    off = 2.25 * math.cos(0.05) + 1.0 * math.sin(0.05)
    assert ttc.item() == pytest.approx((20.0 - 2.25 - off) / 5.0, rel=1e-9)
    # The same leader with heading + 2 pi is not followed (raw difference > 75 degrees).
    h2 = h.clone()
    h2[0, 1] += 2 * math.pi
    ttc = F.time_to_collision(x, y, h2, L, W, speed, v, torch.tensor([0]))
    assert ttc.item() == pytest.approx((40.0 - 4.5) / 10.0)
    # A faster leader: TTC is capped at 5 s.
    ttc = F.time_to_collision(
        x,
        y,
        h,
        L,
        W,
        torch.tensor([[[1.0], [5.0], [9.0]]], dtype=torch.float64),
        v,
        torch.tensor([0]),
    )
    assert ttc.item() == F.TTC_MAX_SECONDS


def _square_scenario(points):
    sc = road_scenario()
    pts = np.asarray(points, dtype=np.float64)
    sc.map_kind = np.array([MapKind.ROAD_EDGE], np.int8)
    sc.map_subtype = np.zeros(1, np.int8)
    sc.map_id = np.array([1])
    sc.map_point_offsets = np.array([0, len(pts)])
    sc.map_points = np.c_[pts, np.zeros(len(pts))]
    return sc


def _road(sc, qx, qy):
    road = F.RoadEdgeMap.from_scenario(sc, "cpu")
    cx = torch.tensor(qx, dtype=torch.float32)[:, None].expand(-1, 4)
    cy = torch.tensor(qy, dtype=torch.float32)[:, None].expand(-1, 4)
    valid = torch.ones(len(qx), dtype=torch.bool)
    return F.distance_to_road_edge(cx, cy, torch.zeros_like(cx), valid, road)


def test_road_edge_sign_on_cyclic_square_with_wrap():
    # Counter-clockwise square: the road is inside. The nearest feature of (-1, -1) is the
    # start/end vertex, whose sign needs the wrap-around to the last segment.
    sc = _square_scenario([(0, 0), (10, 0), (10, 10), (0, 10), (0, 0)])
    d = _road(sc, [-1.0, 9.0, 5.0, 11.0, 5.0], [-1.0, 9.0, 5.0, 11.0, -2.0])
    assert d.tolist() == pytest.approx([math.sqrt(2), -1.0, -5.0, math.sqrt(2), 2.0], abs=1e-5)


def test_road_edge_open_polyline_ends_use_own_side():
    sc = _square_scenario([(0, 0), (10, 0)])
    d = _road(sc, [-1.0, 5.0, 5.0], [1.0, 1.0, -1.0])
    assert d.tolist() == pytest.approx([-math.sqrt(2), -1.0, 1.0], abs=1e-5)


def test_road_edge_uses_max_over_corners_and_invalid_value():
    sc = road_scenario()
    road = F.RoadEdgeMap.from_scenario(sc, "cpu")
    x = torch.tensor([[0.0, 0.0]])
    y = torch.tensor([[-2.0, -4.5]])
    cx, cy = box_corners(
        x, y, torch.zeros_like(x), torch.full_like(x, 4.5), torch.full_like(x, 2.0)
    )
    valid = torch.tensor([[True, True]])
    d = F.distance_to_road_edge(cx, cy, torch.zeros_like(cx), valid, road)
    assert d[0].tolist() == pytest.approx([-1.0, 1.5], abs=1e-5)
    d = F.distance_to_road_edge(cx, cy, torch.zeros_like(cx), ~valid, road)
    assert (d == F.INVALID_ROAD_EDGE_DISTANCE).all()


@pytest.mark.parametrize("red_from, expected", [(40, [True, False]), (50, [False, False])])
def test_traffic_light_violation_crossing_on_red(red_from, expected):
    sc = road_scenario()
    sc.signal_state[:, 0] = np.where(np.arange(91) >= red_from, 4, 6)
    tl = F.TrafficLightMap.from_scenario(sc, "cpu")
    x = torch.tensor([[[59.5, 60.5, 61.5]]])
    y = torch.full_like(x, -2.0)
    v = torch.ones_like(x, dtype=torch.bool)
    out = F.traffic_light_violation(x, y, v, tl, first_step=44)
    assert out[0, 0].tolist() == expected
    # Not valid in the scene: never a violation.
    assert not F.traffic_light_violation(x, y, ~v, tl, first_step=44).any()


def test_traffic_light_lane_search_exact_far_from_map():
    """Queries near the origin and far off the map agree with brute force."""
    sc = road_scenario()
    tl = F.TrafficLightMap.from_scenario(sc, "cpu")
    q = torch.tensor([[0.0, 0.0], [61.0, -2.0], [-150.0, -2.5], [500.0, 3.0]])
    lanes = tl.nearest_lane(q)
    idx = tl.index
    s, e = idx.start, idx.end
    scores = F._lane_score(q[:, None], s[None], e[None])  # [Q, G]
    best = scores.amin(1, keepdim=True)
    order = torch.where(scores == best, idx.order[None], torch.iinfo(torch.int64).max).argmin(1)
    assert torch.equal(lanes, tl.segment_lane[order])


def test_projection_xy_is_bit_identical_to_projection():
    gen = torch.Generator().manual_seed(3)
    a = 300 * torch.randn(20, 7, 2, generator=gen)
    u = torch.randn(20, 7, 2, generator=gen) * torch.rand(20, 7, 1, generator=gen) * 5
    u[3, 2] = 0.0  # degenerate segment: 0 by definition
    p = a[None] + 40 * torch.randn(9, 20, 7, 2, generator=gen)
    p[0, 0, 0] = a[0, 0]  # on the start point: zero numerator
    want = F._projection(p, a, u)
    assert torch.equal(F._projection_xy(p[..., 0], p[..., 1], a, u), want)
    u[3, 2] = 1e-3
    want = F._projection(p, a, u)
    assert torch.equal(F._projection_xy(p[..., 0], p[..., 1], a, u), want)


def test_road_edge_score_is_bit_identical_to_terms():
    gen = torch.Generator().manual_seed(4)
    start = 200 * torch.randn(500, 3, generator=gen)
    end = start + torch.randn(500, 3, generator=gen) * torch.rand(500, 1, generator=gen) * 3
    end[:20] = start[:20]  # zero-length segments
    q = start[:, None] + 10 * torch.randn(500, 4, 3, generator=gen)
    want = F._road_edge_terms(q, start[:, None], end[:, None])[1]
    assert torch.equal(F._road_edge_score(q, start[:, None], end[:, None]), want)
