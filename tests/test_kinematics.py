"""Tests of drope_traj.kinematics: forward model, 10 Hz upsampling, closed-loop labels."""

from __future__ import annotations

import math

import pytest
import torch

from drope_traj.core.geometry import wrap_angle
from drope_traj.kinematics import (
    ActionSpace,
    TypeDynamics,
    infer_actions,
    power_bins,
    speed_along_heading,
)
from tests.factories import LOG_10HZ

VEHICLE, PEDESTRIAN, CYCLIST = 1, 2, 3
#: No speed bounds (every type's dynamics default to unbounded), the default 0.5 s / 5 sub-steps.
UNBOUNDED = ActionSpace(accel_bins=(0.0,), yaw_rate_bins=(0.0,))


@pytest.fixture
def space() -> ActionSpace:
    return ActionSpace.from_grid(num_accel=13, num_yaw_rate=13)


def _random_states(n: int, dtype: torch.dtype, gen: torch.Generator) -> torch.Tensor:
    return torch.stack(
        [
            torch.randn(n, generator=gen, dtype=dtype) * 50,
            torch.randn(n, generator=gen, dtype=dtype) * 50,
            (torch.rand(n, generator=gen, dtype=dtype) * 2 - 1) * math.pi,
            torch.rand(n, generator=gen, dtype=dtype) * 20,
        ],
        dim=-1,
    )


def test_power_bins_symmetric_with_zero() -> None:
    bins = power_bins(9, 6.0, 2.0)
    assert bins[0] == -6.0 and bins[-1] == 6.0 and bins[4] == 0.0
    assert all(abs(a + b) < 1e-12 for a, b in zip(bins, reversed(bins), strict=True))
    with pytest.raises(ValueError, match="num >= 2"):
        power_bins(1, 6.0, 2.0)


def test_action_space_validates_and_accepts_mappings() -> None:
    with pytest.raises(ValueError, match="accel_bins"):
        ActionSpace(accel_bins=(1.0, 0.0), yaw_rate_bins=(0.0,))
    space = ActionSpace(accel_bins=[-1, 0, 1], yaw_rate_bins=[0.0], pedestrian={"accel_scale": 0.5})
    assert space.num_actions == 3 and space.pedestrian == TypeDynamics(accel_scale=0.5)
    hash(space)  # frozen and hashable: usable as a cache key


def test_decode_per_type_and_mask(space: ActionSpace) -> None:
    idx = torch.tensor([0, space.num_actions - 1, -1])
    accel, yaw = space.decode(idx, torch.tensor([VEHICLE, PEDESTRIAN, VEHICLE]))
    assert accel.tolist() == pytest.approx([-6.0, 6.0 * space.pedestrian.accel_scale, 0.0])
    assert yaw.tolist() == pytest.approx([-1.0, 1.0 * space.pedestrian.yaw_rate_scale, 0.0])
    center = (space.num_accels // 2) * space.num_yaw_rates + space.num_yaw_rates // 2
    accel, yaw = space.decode(torch.tensor([center]), torch.tensor([VEHICLE]))
    assert accel.item() == 0.0 and yaw.item() == 0.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_forward_model_closed_forms(dtype: torch.dtype) -> None:
    state = torch.tensor([[1.0, 2.0, 0.3, 4.0]], dtype=dtype)
    # Constant speed, straight: moves speed * dt along the heading.
    out = UNBOUNDED.step(state, torch.zeros(1, dtype=torch.long), torch.tensor([VEHICLE]))
    expected = torch.tensor(
        [[1.0 + 2.0 * math.cos(0.3), 2.0 + 2.0 * math.sin(0.3), 0.3, 4.0]], dtype=dtype
    )
    torch.testing.assert_close(out, expected)
    # Constant acceleration: distance v*dt + a*dt^2/2 (midpoint rule is exact here).
    out = UNBOUNDED.integrate(
        state, torch.full((1, 1), 2.0, dtype=dtype), torch.zeros(1, 1, dtype=dtype)
    )[:, -1]
    dist = 4.0 * 0.5 + 0.5 * 2.0 * 0.25
    torch.testing.assert_close(
        out[0, :2], state[0, :2] + dist * torch.tensor([math.cos(0.3), math.sin(0.3)], dtype=dtype)
    )
    # Constant yaw rate at constant speed stays on the circle of radius v / w (to 1e-3 m).
    w = 0.8
    out = UNBOUNDED.integrate(
        state, torch.zeros(1, 8, dtype=dtype), torch.full((1, 8), w, dtype=dtype)
    )[:, 4::5]
    radius = 4.0 / w
    centre = state[0, :2] + radius * torch.tensor([-math.sin(0.3), math.cos(0.3)], dtype=dtype)
    dist = (out[0, :, :2] - centre).norm(dim=-1)
    torch.testing.assert_close(dist, torch.full_like(dist, radius), atol=2e-3, rtol=0)


def test_pedestrian_turns_in_place_and_does_not_reverse(space: ActionSpace) -> None:
    state = torch.tensor([[5.0, -3.0, 0.0, 0.0]], dtype=torch.float64)
    ped = torch.tensor([PEDESTRIAN])
    out = space.integrate(
        state,
        torch.tensor([[-1.0]], dtype=torch.float64),
        torch.tensor([[2.0]], dtype=torch.float64),
        agent_type=ped,
    )[:, -1]
    assert out[0, :2].tolist() == [5.0, -3.0]  # braking at rest keeps it at rest
    assert out[0, 2].item() == pytest.approx(1.0)  # ... while the heading turns
    assert out[0, 3].item() == 0.0
    brake = torch.tensor([[-1.0]], dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64)
    veh = space.integrate(state, *brake, agent_type=torch.tensor([VEHICLE]))[:, -1]
    assert veh[0, 3].item() == pytest.approx(-0.5)  # vehicles may reverse
    untyped = space.integrate(state, *brake)[:, -1]  # no agent type: the vehicle's bounds
    assert untyped[0, 3].item() == pytest.approx(-0.5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_upsample_matches_step_and_replay(space: ActionSpace, dtype: torch.dtype) -> None:
    gen = torch.Generator().manual_seed(0)
    state0 = _random_states(64, dtype, gen).reshape(8, 8, 4)  # arbitrary batch shape
    types = torch.randint(1, 4, (8, 8), generator=gen)
    action = torch.randint(-1, space.num_actions, (8, 8, 16), generator=gen)  # -1: masked
    fine = space.upsample(state0, action, types)  # [8, 8, 80, 4]
    coarse = space.replay(state0, action, types)  # [8, 8, 16, 4]
    assert fine.shape == (8, 8, 80, 4) and fine.dtype == dtype and coarse.shape == (8, 8, 16, 4)
    torch.testing.assert_close(fine[..., 4::5, :], coarse, rtol=0, atol=0)
    stepped, state = [], state0
    for s in range(16):
        state = space.step(state, action[..., s], types)
        stepped.append(state)
    torch.testing.assert_close(
        torch.stack(stepped, dim=-2), coarse, rtol=0, atol=0
    )  # the same sub-steps
    # Continuity: 0.1 s steps move at most |v| * 0.1 (+ accel term).
    prev = torch.cat((state0[..., None, :], fine[..., :-1, :]), dim=-2)
    step = (fine[..., :2] - prev[..., :2]).norm(dim=-1)
    bound = 0.1 * torch.maximum(prev[..., 3].abs(), fine[..., 3].abs()) + 1e-4
    assert (step <= bound).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_inverse_recovers_grid_actions_exactly(space: ActionSpace, dtype: torch.dtype) -> None:
    """States made from grid actions are labelled with those actions and replayed exactly."""
    gen = torch.Generator().manual_seed(1)
    n, steps = 50, 18
    types = torch.full((n,), VEHICLE)
    truth = torch.randint(0, space.num_actions, (n, steps), generator=gen)
    state0 = _random_states(n, dtype, gen)
    states = torch.cat((state0[:, None], space.replay(state0, truth, types)), dim=1)  # [n, 19, 4]
    valid = torch.ones(n, steps + 1, dtype=torch.bool)
    res = infer_actions(states[..., :2], states[..., 2], states[..., 3], valid, types, space)
    assert (res.action[:, :steps] == truth).all()
    assert (res.action[:, -1] == -1).all()
    tol = 1e-3 if dtype == torch.float32 else 1e-9
    torch.testing.assert_close(res.state, states, atol=tol, rtol=0)


def test_closed_loop_error_stays_bounded(space: ActionSpace) -> None:
    """Off-grid controls: closed-loop labels keep the error small at every horizon."""
    gen = torch.Generator().manual_seed(2)
    n = 100
    state0 = _random_states(n, torch.float64, gen)
    accel = torch.randn(n, 90, generator=gen, dtype=torch.float64)
    yaw = torch.randn(n, 90, generator=gen, dtype=torch.float64) * 0.2
    fine = torch.cat((state0[:, None], LOG_10HZ.integrate(state0, accel, yaw)), dim=1)
    log = fine[:, ::5]  # [n, 19, 4]
    types = torch.full((n,), VEHICLE)
    res = infer_actions(
        log[..., :2], log[..., 2], log[..., 3], torch.ones(n, 19, dtype=torch.bool), types, space
    )
    err = (res.state[..., :2] - log[..., :2]).norm(dim=-1)  # [n, 19]
    assert err.mean() < 0.1
    # No drift: the error at 9 s is no larger than at 2 s (+ noise).
    assert err[:, -1].mean() < err[:, 4].mean() + 0.05


def test_masks_for_gaps_and_late_objects(space: ActionSpace) -> None:
    steps = 10
    t = torch.arange(steps, dtype=torch.float64)
    pos = torch.stack((5.0 * 0.5 * t, torch.zeros(steps, dtype=torch.float64)), dim=-1)
    pos = pos.expand(3, steps, 2).clone()
    heading = torch.zeros(3, steps, dtype=torch.float64)
    speed = torch.full((3, steps), 5.0, dtype=torch.float64)
    valid = torch.ones(3, steps, dtype=torch.bool)
    valid[1, :4] = False  # appears late
    valid[2, 5] = False  # one missing step
    pos[2, 5] = float("nan")  # invalid states may hold anything
    res = infer_actions(pos, heading, speed, valid, torch.full((3,), VEHICLE), space)
    assert (res.action[0, :-1] >= 0).all() and res.action[0, -1] == -1
    assert (res.action[1, :4] == -1).all() and (res.action[1, 4:-1] >= 0).all()
    assert res.action[2, 4] == -1 and res.action[2, 5] == -1 and (res.action[2, 6:-1] >= 0).all()
    assert torch.isfinite(res.state).all()
    # The chain restarts from the log after the gap.
    torch.testing.assert_close(res.state[2, 6, :2], pos[2, 6])
    # A reset re-anchors at the requested step.
    reset = torch.zeros(steps, dtype=torch.bool)
    reset[2] = True
    res = infer_actions(
        pos + 0.013, heading, speed, valid, torch.full((3,), VEHICLE), space, reset=reset
    )
    torch.testing.assert_close(res.state[0, 2, :2], pos[0, 2] + 0.013)


def test_speed_along_heading_and_wrap() -> None:
    h = torch.tensor([0.0, math.pi / 2, math.pi])
    v = speed_along_heading(torch.tensor([3.0, 0.0, 2.0]), torch.tensor([0.0, 4.0, 0.0]), h)
    torch.testing.assert_close(v, torch.tensor([3.0, 4.0, -2.0]))
    w = wrap_angle(torch.tensor([7.83, -4.70, math.pi]))
    assert ((w >= -math.pi) & (w < math.pi)).all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_runs_on_gpu(space: ActionSpace) -> None:
    state = torch.zeros(4, 4, device="cuda")
    types = torch.ones(4, dtype=torch.long, device="cuda")
    out = space.upsample(state, torch.arange(4, device="cuda")[:, None], types)
    assert out.device.type == "cuda" and out.shape == (4, 5, 4)
