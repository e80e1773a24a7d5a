"""Map-anchor features: the nearest lane / road edge in the agent's frame."""

from __future__ import annotations

import math

import torch

from drope_traj.nn.encoders import MapInputs
from drope_traj.nn.map_anchor import NUM_MAP_ANCHOR_FEATURES, MapPoints, map_anchor_features
from drope_traj.womd.arrays import MapKind


def straight_map(
    segments: list[tuple[float, float, float, int]], num_points: int = 11
) -> MapInputs:
    """Straight 20 m segments ``(centre x, centre y, heading, kind)`` of one scene."""
    m = len(segments)
    x = torch.linspace(-10.0, 10.0, num_points, dtype=torch.float64)
    pts = torch.stack((x, torch.zeros_like(x)), -1).expand(1, m, num_points, 2).clone()
    seg = torch.tensor(segments, dtype=torch.float64)
    return MapInputs(
        points=pts,
        kind=seg[None, :, 3].long(),
        subtype=torch.zeros(1, m, dtype=torch.long),
        light=torch.zeros(1, m, dtype=torch.long),
        pos=seg[None, :, :2].clone(),
        heading=seg[None, :, 2].clone(),
        mask=torch.ones(1, m, dtype=torch.bool),
    )


def features(m: MapInputs, pos: list[float], heading: float) -> torch.Tensor:
    p = torch.tensor([[pos]], dtype=torch.float64)
    h = torch.tensor([[heading]], dtype=torch.float64)
    return map_anchor_features(p, h, MapPoints.from_map_inputs(m))[0, 0]  # [F]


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


def test_rigid_motion_of_scene_and_agent_changes_nothing() -> None:
    segs = [(0.0, 0.0, 0.3, MapKind.LANE), (12.0, 5.0, 1.2, MapKind.LANE), (3.0, -6.0, 0.3, 3)]
    base = features(straight_map(segs), [5.0, 2.0], 0.7)
    a, t = 2.1, torch.tensor([250.0, -40.0], dtype=torch.float64)
    rot = torch.tensor(
        [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], dtype=torch.float64
    )
    moved = [
        (*(rot @ torch.tensor(s[:2], dtype=torch.float64) + t).tolist(), s[2] + a, s[3])
        for s in segs
    ]
    pos = (rot @ torch.tensor([5.0, 2.0], dtype=torch.float64) + t).tolist()
    torch.testing.assert_close(features(straight_map(moved), pos, 0.7 + a), base)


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
