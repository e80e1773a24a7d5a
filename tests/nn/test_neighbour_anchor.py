"""Leader and nearest-neighbour features: the car-following quantities, in the agent's frame."""

from __future__ import annotations

import math

import pytest
import torch

from drope_traj.nn.neighbour_anchor import NUM_NEIGHBOUR_FEATURES, neighbour_features

CAR = (4.5, 2.0, 1.5)


def scene(pos, heading, speed, valid=None):
    """One scene, one step: per-agent lists -> the function's ``[1, A, 1, ...]`` inputs."""
    a = len(pos)
    return dict(
        pos=torch.tensor(pos, dtype=torch.float64).reshape(1, a, 1, 2),
        heading=torch.tensor(heading, dtype=torch.float64).reshape(1, a, 1),
        speed=torch.tensor(speed, dtype=torch.float64).reshape(1, a, 1),
        size=torch.tensor([CAR] * a, dtype=torch.float64)[None],
        valid=torch.ones(1, a, 1, dtype=torch.bool) if valid is None else valid,
    )


def test_leader_gap_offset_and_closing_speed_and_nearest_in_the_next_lane() -> None:
    # agent 0 drives +x at 10 m/s; agent 1 is 15 m ahead at 5 m/s; agent 2 is beside it, 3.5 m left
    f = neighbour_features(**scene([(0, 0), (15, 0.5), (0, 3.5)], [0, 0, 0], [10, 5, 10]))
    f0 = f[0, 0, 0]
    torch.testing.assert_close(f0[:2], torch.tensor([1.05, 0.05], dtype=f.dtype))  # 10.5 m gap
    torch.testing.assert_close(f0[2:4], torch.tensor([-0.5, 0.0], dtype=f.dtype))  # closing 5 m/s
    assert f0[4] == 1  # leader found
    torch.testing.assert_close(f0[5:7], torch.tensor([0.0, 0.35], dtype=f.dtype))  # nearest: 2
    assert f0[9] == 1
    assert f[0, 2, 0, 4] == 0, "3 m to the side of agent 1 is outside agent 2's corridor"
    assert f[0, 1, 0, 4] == 0, "nobody is ahead of the front car"
    torch.testing.assert_close(f[0, 1, 0, 5:7], torch.tensor([-1.5, -0.05], dtype=f.dtype))


def test_a_rigid_motion_of_the_scene_leaves_every_feature_unchanged() -> None:
    g = torch.Generator().manual_seed(0)
    b, a, t = 2, 7, 5
    pos = torch.rand(b, a, t, 2, generator=g, dtype=torch.float64) * 40
    heading = torch.rand(b, a, t, generator=g, dtype=torch.float64) * 2 * math.pi
    speed = torch.rand(b, a, t, generator=g, dtype=torch.float64) * 15
    size = torch.tensor([CAR] * a, dtype=torch.float64).expand(b, a, 3)
    valid = torch.rand(b, a, t, generator=g) > 0.2
    angle = 0.7
    rot = torch.tensor(
        [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]],
        dtype=torch.float64,
    )
    moved = pos @ rot.T + torch.tensor([1234.0, -567.0], dtype=torch.float64)
    before = neighbour_features(pos, heading, speed, size, valid)
    after = neighbour_features(moved, heading + angle, speed, size, valid)
    assert before.shape == (b, a, t, NUM_NEIGHBOUR_FEATURES)
    torch.testing.assert_close(after, before, rtol=1e-9, atol=1e-9)


def test_invalid_agents_are_nobodys_neighbour_and_get_zeros() -> None:
    valid = torch.tensor([True, False, True]).reshape(1, 3, 1)
    f = neighbour_features(**scene([(0, 0), (8, 0), (30, 0)], [0, 0, 0], [5, 5, 5], valid))
    assert f[0, 0, 0, 4] == 1
    torch.testing.assert_close(f[0, 0, 0, 0], torch.tensor(2.55, dtype=f.dtype))  # agent 2's gap
    assert (f[0, 1] == 0).all()


@pytest.mark.parametrize("ahead", [60.0, -10.0])
def test_no_leader_beyond_reach_or_behind(ahead: float) -> None:
    f = neighbour_features(**scene([(0, 0), (ahead, 0)], [0, 0], [5, 5]))
    assert f[0, 0, 0, 4] == 0 and (f[0, 0, 0, :4] == 0).all()
