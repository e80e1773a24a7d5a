"""Map-anchor features: the nearest lane / road edge in the agent's frame."""

from __future__ import annotations

import math

import pytest
import torch

from drope_traj.nn.encoders import MapInputs
from drope_traj.nn.map_anchor import (
    LANE_HEADING_SCALE_RAD,
    LANE_OFFSET_SCALE_M,
    NUM_LANE_ERROR_FEATURES,
    NUM_MAP_ANCHOR_FEATURES,
    MapPoints,
    map_anchor_features,
)
from drope_traj.womd.arrays import MapKind


def straight_map(
    segments: list[tuple[float, float, float, int]], num_points: int = 11
) -> MapInputs:
    """Straight 20 m segments ``(centre x, centre y, heading, kind)`` of one scene."""
    m = len(segments)
    x = torch.linspace(-10.0, 10.0, num_points, dtype=torch.float64)
    pts = torch.stack((x, torch.zeros_like(x)), -1).expand(1, m, num_points, 2).clone()
    seg = torch.tensor(segments, dtype=torch.float64)
    kind = seg[None, :, 3].long()
    return MapInputs(
        points=pts,
        kind=kind,
        is_lane=kind == MapKind.LANE,
        is_edge=kind == MapKind.ROAD_EDGE,
        subtype=torch.zeros(1, m, dtype=torch.long),
        light=torch.zeros(1, m, dtype=torch.long),
        pos=seg[None, :, :2].clone(),
        heading=seg[None, :, 2].clone(),
        mask=torch.ones(1, m, dtype=torch.bool),
    )


def features(
    m: MapInputs, pos: list[float], heading: float, lane_error: bool = False
) -> torch.Tensor:
    p = torch.tensor([[pos]], dtype=torch.float64)
    h = torch.tensor([[heading]], dtype=torch.float64)
    return map_anchor_features(p, h, MapPoints.from_map_inputs(m), lane_error=lane_error)[0, 0]


def test_lane_and_edge_in_the_agent_frame() -> None:
    m = straight_map([(0.0, 0.0, 0.0, MapKind.LANE), (0.0, -4.0, 0.0, MapKind.ROAD_EDGE)])
    f = features(m, [4.0, 1.0], 0.0)
    assert f.shape == (NUM_MAP_ANCHOR_FEATURES,)
    expected = [0.0, -0.1, 1.0, 0.0, 0.6, -0.1, 0.0, -0.5, 1.0, 1.0]
    torch.testing.assert_close(f, torch.tensor(expected, dtype=torch.float64))
    # The same agent turned 90 degrees to the left: the lane is now behind it and runs to its right.
    f = features(m, [4.0, 1.0], math.pi / 2)
    torch.testing.assert_close(f[2:4], torch.tensor([0.0, -1.0], dtype=torch.float64))
    torch.testing.assert_close(f[0:2], torch.tensor([-0.1, 0.0], dtype=torch.float64))


@pytest.mark.parametrize("lane_error", [False, True])
def test_rigid_motion_of_scene_and_agent_changes_nothing(lane_error: bool) -> None:
    segs = [(0.0, 0.0, 0.3, MapKind.LANE), (12.0, 5.0, 1.2, MapKind.LANE), (3.0, -6.0, 0.3, 3)]
    base = features(straight_map(segs), [5.0, 2.0], 0.7, lane_error)
    a, t = 2.1, torch.tensor([250.0, -40.0], dtype=torch.float64)
    rot = torch.tensor(
        [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], dtype=torch.float64
    )
    moved = [
        (*(rot @ torch.tensor(s[:2], dtype=torch.float64) + t).tolist(), s[2] + a, s[3])
        for s in segs
    ]
    pos = (rot @ torch.tensor([5.0, 2.0], dtype=torch.float64) + t).tolist()
    torch.testing.assert_close(features(straight_map(moved), pos, 0.7 + a, lane_error), base)
    if lane_error:  # the agent sits 0.3-1 m off its lane and turned from it: not a trivial zero
        assert base[-2:].abs().min() > 0.1


def test_own_lane_wins_over_a_nearer_crossing_one() -> None:
    m = straight_map([(0.0, -1.5, 0.0, MapKind.LANE), (0.5, 0.0, math.pi / 2, MapKind.LANE)])
    f = features(m, [0.0, 0.0], 0.0)
    torch.testing.assert_close(f[2:4], torch.tensor([1.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(f[0:2], torch.tensor([0.0, -0.15], dtype=torch.float64))


def test_no_road_in_sight() -> None:
    far = features(straight_map([(300.0, 0.0, 0.0, MapKind.LANE)]), [0.0, 0.0], 0.0)
    torch.testing.assert_close(far[0:2].norm(), torch.tensor(2.0, dtype=torch.float64))  # 20 m
    assert far[8] == 1.0 and far[9] == 0.0  # a lane, no edge
    none = features(straight_map([(0.0, 0.0, 0.0, MapKind.CROSSWALK)]), [0.0, 0.0], 0.0)
    assert torch.count_nonzero(none) == 0


def test_lane_error_is_the_offset_across_the_lane_and_the_heading_error() -> None:
    """A driver 0.3 m left of a lane running at 30 degrees, turned 2 degrees further left."""
    lane = math.radians(30.0)
    m = straight_map([(0.0, 0.0, lane, MapKind.LANE), (0.0, -5.0, lane, MapKind.ROAD_EDGE)])
    along, across = 3.3, 0.3  # between two lane points (2 m apart), so no point is abeam
    pos = [
        along * math.cos(lane) - across * math.sin(lane),
        along * math.sin(lane) + across * math.cos(lane),
    ]
    f = features(m, pos, lane + math.radians(2.0), lane_error=True)
    assert f.shape == (NUM_MAP_ANCHOR_FEATURES + NUM_LANE_ERROR_FEATURES,)
    expected = [
        math.tanh(0.3 / LANE_OFFSET_SCALE_M),
        math.tanh(math.radians(2) / LANE_HEADING_SCALE_RAD),
    ]
    torch.testing.assert_close(f[-2:], torch.tensor(expected, dtype=torch.float64))
    # the first channels are the plain anchor's, and a 0.3 m / 2 degree error barely moves them
    plain = features(m, pos, lane + math.radians(2.0))
    torch.testing.assert_close(f[:NUM_MAP_ANCHOR_FEATURES], plain)
    centred = features(m, [along * math.cos(lane), along * math.sin(lane)], lane)
    assert (plain - centred).abs().max() < 0.06 and f[-2:].abs().min() > 0.25
    # mirrored: right of the lane and turned right read negative
    mirrored = [
        along * math.cos(lane) + across * math.sin(lane),
        along * math.sin(lane) - across * math.cos(lane),
    ]
    g = features(m, mirrored, lane - math.radians(2.0), lane_error=True)
    torch.testing.assert_close(g[-2:], -f[-2:])


def test_lane_error_is_zero_without_a_lane() -> None:
    none = features(straight_map([(0.0, 0.0, 0.0, MapKind.ROAD_EDGE)]), [0.0, 1.0], 0.4, True)
    assert none.shape == (NUM_MAP_ANCHOR_FEATURES + NUM_LANE_ERROR_FEATURES,)
    assert torch.count_nonzero(none[-2:]) == 0
