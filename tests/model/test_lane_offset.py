"""Lateral drift from the lane (``drope_traj.model.lane_offset``)."""

from __future__ import annotations

import math
from dataclasses import replace

import torch

from drope_traj.core.layout import TOKEN_NUM_FUTURE
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.inputs import map_inputs
from drope_traj.model.lane_offset import LaneOffset
from drope_traj.nn.map_anchor import MapPoints
from drope_traj.womd.arrays import MapKind
from tests.factories import synthetic_batch


def _straight_road(space: ActionSpace, lane_y: tuple[float, ...] = (0.0,)) -> SceneBatch:
    """Two scenes whose map is one lane along the x axis per ``lane_y`` (map feature = its index),
    each of ten 10 m tokens, x from -45 to 55 m, all running +x."""
    n = len(lane_y)
    batch = synthetic_batch(space, num_map=10 * n)
    b, m = batch.map_mask.shape
    x = (10.0 * torch.arange(10) - 40.0).repeat(n)  # [M]
    y = torch.tensor(lane_y).repeat_interleave(10)  # [M]
    return replace(
        batch,
        map_mask=torch.ones(b, m, dtype=torch.bool),
        map_pos=torch.stack((x, y), dim=-1).expand(b, m, 2).clone(),
        map_heading=torch.zeros(b, m),
        map_kind=torch.full((b, m), MapKind.LANE),
        map_feature=torch.arange(n).repeat_interleave(10).expand(b, m).clone(),
    )


def _lanes(batch: SceneBatch) -> MapPoints:
    return MapPoints.from_map_inputs(map_inputs(batch))


def test_the_offset_is_the_sideways_distance_to_the_lane_either_way_along_it(
    space: ActionSpace,
) -> None:
    batch = _straight_road(space)
    b, a, s = 2, batch.agent_mask.shape[1], TOKEN_NUM_FUTURE
    x = torch.linspace(-20.0, 20.0, s).expand(b, 1, a, s)
    y = 0.1 * torch.arange(1, s + 1, dtype=torch.float32).expand(b, 1, a, s)  # drifts 0.1 m/step
    heading = torch.zeros(b, 1, a, s)
    heading[:, :, 1] = math.pi  # the second agent drives the other way
    selected = torch.zeros(b, a, dtype=torch.bool)
    selected[:, :2] = True
    metric = LaneOffset()
    metric.update(torch.stack((x, y), dim=-1), heading, selected, _lanes(batch))
    curve = metric.compute()  # [S]
    torch.testing.assert_close(curve, 0.1 * torch.arange(1, s + 1, dtype=torch.float64))
    assert LaneOffset.at_horizons(curve) == {
        "1s": float(curve[1]),
        "4s": float(curve[7]),
        "8s": float(curve[15]),
    }


def test_steps_that_are_not_valid_or_see_no_lane_do_not_count(space: ActionSpace) -> None:
    batch = _straight_road(space)
    b, a, s = 2, batch.agent_mask.shape[1], TOKEN_NUM_FUTURE
    pos = torch.zeros(b, 1, a, s, 2)
    pos[..., 1] = 1.0
    pos[:, :, :, 0, 1] = 500.0  # far off the map at the first step: no lane in reach
    valid = torch.ones(b, a, s, dtype=torch.bool)
    valid[:, :, -1] = False
    metric = LaneOffset()
    metric.update(
        pos, torch.zeros(b, 1, a, s), torch.ones(b, a, dtype=torch.bool), _lanes(batch), valid
    )
    curve = metric.compute()
    assert math.isnan(float(curve[0])) and math.isnan(float(curve[-1]))
    torch.testing.assert_close(curve[1:-1], torch.ones(s - 2, dtype=torch.float64))


def test_only_selected_agents_count_wherever_they_sit_in_the_scene(space: ActionSpace) -> None:
    batch = _straight_road(space)
    b, a, s, r = 2, batch.agent_mask.shape[1], TOKEN_NUM_FUTURE, 2
    offset = 0.1 * torch.arange(1, a + 1, dtype=torch.float32)  # agent i sits (i + 1) / 10 m off
    pos = torch.zeros(b, r, a, s, 2)
    pos[..., 1] = offset[None, None, :, None]
    selected = torch.zeros(b, a, dtype=torch.bool)
    selected[0, [1, 3]] = True  # 0.2 and 0.4 m; every other agent would pull the mean up
    selected[1, 0] = True  # 0.1 m
    valid = torch.ones(b, a, s, dtype=torch.bool)
    valid[0, 3, -1] = False  # the 0.4 m agent leaves before the last step
    metric = LaneOffset()
    metric.update(pos, torch.zeros(b, r, a, s), selected, _lanes(batch), valid)
    curve = metric.compute()
    torch.testing.assert_close(curve[:-1], torch.full((s - 1,), 0.7 / 3, dtype=torch.float64))
    torch.testing.assert_close(curve[-1], torch.tensor(0.3 / 2, dtype=torch.float64))
    nothing = LaneOffset()
    nothing.update(pos, torch.zeros(b, r, a, s), torch.zeros_like(selected), _lanes(batch), valid)
    assert nothing.compute().isnan().all()


def test_own_lane_offset_counts_a_lane_change_in_full_where_the_nearest_lane_saturates(
    space: ActionSpace,
) -> None:
    from drope_traj.model.lane_offset import OwnLaneOffset

    batch = _straight_road(space, (0.0, 3.5))  # a lane and its neighbour 3.5 m to the left
    b, a, s = 2, batch.agent_mask.shape[1], TOKEN_NUM_FUTURE
    x = torch.linspace(-20.0, 20.0, s).expand(b, a, s)
    log_pos = torch.stack((x, torch.zeros_like(x)), -1)  # the log keeps lane 0
    drift = 0.25 * torch.arange(1, s + 1, dtype=torch.float32)  # 0.25 m a step, 4 m at the end
    pos = torch.stack((x, drift.expand(b, a, s)), -1)[:, None]  # [B, 1, A, S, 2]
    selected = torch.zeros(b, a, dtype=torch.bool)
    selected[:, 0] = True
    own = OwnLaneOffset()
    own.update(
        pos,
        selected,
        _lanes(batch),
        batch.map_feature,
        log_pos,
        torch.zeros(b, a, s),
        torch.ones(b, a, s, dtype=torch.bool),
    )
    torch.testing.assert_close(own.compute(), drift.double(), atol=1e-5, rtol=0)
    nearest = LaneOffset()
    nearest.update(pos, torch.zeros(b, 1, a, s), selected, _lanes(batch))
    assert float(nearest.compute()[-1]) < 1.0  # 4 m off its lane, 0.5 m from the next one
    assert set(OwnLaneOffset.at_horizons(own.compute())) == {"1s", "2s", "4s", "8s"}
    # along the log's lane at another speed: no offset (the route, not the log's position)
    slow = torch.stack((0.5 * x, torch.zeros_like(x)), -1)[:, None]
    own.reset()
    own.update(
        slow,
        selected,
        _lanes(batch),
        batch.map_feature,
        log_pos,
        torch.zeros(b, a, s),
        torch.ones(b, a, s, dtype=torch.bool),
    )
    assert float(own.compute().abs().max()) < 1e-4
