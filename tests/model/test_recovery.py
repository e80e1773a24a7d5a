"""Lateral perturbations with recovery labels (``drope_traj.model.recovery``)."""

from __future__ import annotations

import math
from dataclasses import fields

import pytest
import torch

from drope_traj.core.errors import ConfigValueError
from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_DT, TOKEN_NUM_STEPS
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.recovery import (
    HeadingRecovery,
    LateralRecovery,
    drift_profile,
    perturb_lateral,
    recovery_profile,
)
from drope_traj.womd.arrays import ObjectType
from tests.factories import synthetic_batch

CHANGED = {
    "agent_pos",
    "agent_heading",
    "agent_speed",
    "agent_vel_local",
    "action",
    "prev_action",
}


def _straight_batch(space: ActionSpace, agent_type: list[int], speed: list[float]) -> SceneBatch:
    """One scene whose agents drive straight along +x, 10 m apart in y, at constant speeds."""
    batch = synthetic_batch(space, batch_size=2, num_agents=len(agent_type), dtype=torch.float64)
    a, t = len(agent_type), TOKEN_NUM_STEPS
    v = torch.tensor(speed, dtype=torch.float64)[:, None].expand(a, t)  # [A, T]
    x = v * torch.arange(t, dtype=torch.float64) * TOKEN_DT  # [A, T]
    y = 10.0 * torch.arange(a, dtype=torch.float64)[:, None].expand(a, t)
    idle = space.num_yaw_rates * (space.num_accels // 2) + space.num_yaw_rates // 2
    labels = torch.full((1, a, t), idle)
    labels[..., -1] = -1
    return SceneBatch(
        **{
            **{f.name: getattr(batch, f.name)[:1] for f in fields(batch) if f.name != "scenarios"},
            "agent_mask": torch.ones(1, a, dtype=torch.bool),
            "agent_type": torch.tensor([agent_type]),
            "agent_pos": torch.stack((x, y), dim=-1)[None],
            "agent_heading": torch.zeros(1, a, t, dtype=torch.float64),
            "agent_speed": v[None].clone(),
            "agent_vel_local": torch.stack((v, torch.zeros_like(v)), dim=-1)[None],
            "agent_log_pos": torch.stack((x, y), dim=-1)[None],
            "agent_log_heading": torch.zeros(1, a, t, dtype=torch.float64),
            "agent_log_speed": v[None].clone(),
            "agent_valid": torch.ones(1, a, t, dtype=torch.bool),
            "action": labels,
            "prev_action": torch.cat((torch.full((1, a, 1), -1), labels[..., :-1]), dim=-1),
        }
    )


def _perturb_one(
    batch: SceneBatch, space: ActionSpace, cfg: LateralRecovery | HeadingRecovery, seed: int
) -> tuple[SceneBatch, int]:
    """The one-driver batch perturbed by ``cfg``, and its ``t0`` (the first labelled step)."""
    out, count = perturb_lateral(batch, space, cfg, torch.Generator().manual_seed(seed))
    assert count == 1
    return out, int((out.action[0, 0] >= 0).float().argmax())


def test_the_profile_holds_the_offset_then_eases_it_back_with_its_derivative_as_rate() -> None:
    start, duration = torch.tensor([3, 0]), torch.tensor([4, 6])
    shift, rate = recovery_profile(
        start, torch.tensor([1.5, -0.8], dtype=torch.float64), duration, TOKEN_NUM_STEPS
    )
    assert torch.equal(shift[0, :4], torch.full((4,), 1.5, dtype=torch.float64))
    assert torch.equal(shift[0, 7:], torch.zeros(TOKEN_NUM_STEPS - 7, dtype=torch.float64))
    assert float(shift[1, 0]) == -0.8 and torch.all(shift[1, 6:] == 0)
    assert torch.all(shift[0, 1:] <= shift[0, :-1])  # monotone return
    # the rate is the time derivative: central differences agree inside the recovery
    central = (shift[:, 2:] - shift[:, :-2]) / (2 * TOKEN_DT)
    inside = rate[:, 1:-1] != 0
    torch.testing.assert_close(rate[:, 1:-1][inside], central[inside], atol=0.12, rtol=0.15)
    assert float(rate[0, 3]) == 0.0 and float(rate[0, 7]) == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_shifted_straight_driver_is_labelled_back_onto_its_logged_line(seed: int) -> None:
    space = ActionSpace.from_grid()
    batch = _straight_batch(space, [ObjectType.VEHICLE], [10.0])
    cfg = LateralRecovery(probability=1.0, min_offset_m=1.0, max_offset_m=1.0)
    out, t0 = _perturb_one(batch, space, cfg, seed)
    y = out.agent_pos[0, 0, :, 1]  # [T]
    side = math.copysign(1.0, float(y[0]))
    # the tokens are the new labels' reconstruction of the shifted path: within quantisation
    torch.testing.assert_close(
        y[: t0 + 1], torch.full((t0 + 1,), side, dtype=y.dtype), atol=0.05, rtol=0
    )
    torch.testing.assert_close(
        out.agent_pos[0, 0, :, 0], batch.agent_log_pos[0, 0, :, 0], atol=0.05, rtol=0
    )
    assert torch.equal(out.agent_log_pos, batch.agent_log_pos)  # the log is kept
    assert torch.all(out.action[0, 0, :t0] == -1)  # holding the offset is never a label
    assert torch.all(out.action[0, 0, t0:-1] >= 0)
    # the first recovery action turns towards the line
    _, yaw_rate = space.decode(out.action[0, 0, t0], out.agent_type[0, 0], dtype=torch.float64)
    assert float(yaw_rate) * side < 0
    # the labels, replayed from the shifted state at the current step (where preprocessing's
    # chains restart), drive back onto the logged line
    s = TOKEN_CURRENT_STEP
    state = torch.cat(
        (out.agent_pos[0, 0, s], out.agent_heading[0, 0, s, None], out.agent_speed[0, 0, s, None])
    )
    path = space.replay(state, out.action[0, 0, s:-1], out.agent_type[0, 0])  # [T - s - 1, 4]
    assert abs(float(path[-1, 1])) < 0.3  # back on y = 0 by the end
    assert float((path[:, :2] - out.agent_pos[0, 0, s + 1 :]).norm(dim=-1).max()) < 0.3


def test_only_moving_always_valid_vehicles_and_cyclists_change_and_only_their_tokens() -> None:
    space = ActionSpace.from_grid()
    types = [ObjectType.VEHICLE, ObjectType.CYCLIST, ObjectType.PEDESTRIAN, ObjectType.VEHICLE]
    batch = _straight_batch(space, types + [ObjectType.VEHICLE], [10.0, 5.0, 1.5, 0.5, 10.0])
    batch.agent_valid[0, 4, 0] = False  # appears one step late
    out, count = perturb_lateral(batch, space, LateralRecovery(probability=1.0), torch.Generator())
    moved = (out.agent_pos - batch.agent_pos).norm(dim=-1).amax(-1)[0] > 0  # [A]
    assert count == 2 and moved.tolist() == [True, True, False, False, False]
    for f in fields(batch):
        before, after = getattr(batch, f.name), getattr(out, f.name)
        if f.name in CHANGED:
            assert torch.equal(before[0, 2:], after[0, 2:]), f.name
        elif isinstance(before, torch.Tensor):
            assert torch.equal(before, after), f.name


def test_no_draw_leaves_the_batch_as_it_is_and_equal_seeds_draw_alike(space: ActionSpace) -> None:
    batch = synthetic_batch(space)
    same, count = perturb_lateral(batch, space, LateralRecovery(probability=0.0), torch.Generator())
    assert count == 0 and same is batch
    cfg = LateralRecovery(probability=1.0, min_speed_mps=0.1)
    a, n = perturb_lateral(batch, space, cfg, torch.Generator().manual_seed(5))
    b, m = perturb_lateral(batch, space, cfg, torch.Generator().manual_seed(5))
    assert n == m and torch.equal(a.agent_pos, b.agent_pos) and torch.equal(a.action, b.action)


def test_the_drift_grows_into_t0_with_the_given_rate_then_returns_with_its_derivative_as_rate():
    start, duration = torch.tensor([6, 3]), torch.tensor([6, 4])
    slope = torch.tensor([1.0, -0.6], dtype=torch.float64)
    shift, rate = drift_profile(start, slope, 4, duration, TOKEN_NUM_STEPS)
    assert torch.all(shift[0, :3] == 0) and torch.all(shift[0, 12:] == 0)  # before t0 - R, after D
    assert float(shift[0, 6]) == pytest.approx(1.0 * 4 * TOKEN_DT / 2)  # delta = slope R dt / 2
    torch.testing.assert_close(rate[:, [6, 3]].diagonal(), slope)  # the heading error at t0
    assert float(shift[0, 7]) > float(shift[0, 6])  # it drifts on a little while steering back
    assert float(shift[1, 0]) < 0  # t0 < R: the drift had begun before the first step
    central = (shift[:, 2:] - shift[:, :-2]) / (2 * TOKEN_DT)
    inside = (rate[:, 1:-1] != 0) & (rate[:, :-2] != 0) & (rate[:, 2:] != 0)
    torch.testing.assert_close(rate[:, 1:-1][inside], central[inside], atol=0.2, rtol=0.3)


@pytest.mark.parametrize("seed", [1, 2, 3])  # draws whose return ends before the last step
def test_a_drifting_straight_driver_reaches_t0_turned_away_and_is_labelled_back(seed: int) -> None:
    space = ActionSpace.from_grid()
    batch = _straight_batch(space, [ObjectType.VEHICLE], [10.0])
    cfg = HeadingRecovery(probability=1.0, min_heading_error_deg=6.0, max_heading_error_deg=6.0)
    out, t0 = _perturb_one(batch, space, cfg, seed)
    assert torch.all(out.action[0, 0, :t0] == -1)  # the drift itself is never a label
    y, heading = out.agent_pos[0, 0, :, 1], out.agent_heading[0, 0]  # [T]
    side = math.copysign(1.0, float(heading[t0]))
    # tokens are the labels' reconstruction of the drifted path: 6 degrees up to the yaw-rate
    # bins' quantisation (the reconstruction's heading lags the drift by under half a degree)
    assert float(heading[t0]) * side == pytest.approx(math.radians(6.0), abs=math.radians(0.5))
    assert float(y[t0]) * side > 0  # off the line on the side it is turned to
    torch.testing.assert_close(
        out.agent_pos[0, 0, :, 0], batch.agent_log_pos[0, 0, :, 0], atol=0.05, rtol=0
    )
    _, yaw_rate = space.decode(out.action[0, 0, t0], out.agent_type[0, 0], dtype=torch.float64)
    assert float(yaw_rate) * side < 0  # the first recovery action turns back
    state = torch.cat((out.agent_pos[0, 0, t0], heading[t0, None], out.agent_speed[0, 0, t0, None]))
    path = space.replay(state, out.action[0, 0, t0:-1], out.agent_type[0, 0])  # [T - t0 - 1, 4]
    # the labels chain from the reconstructed state at the current step, not from t0's own state,
    # so a replay from t0 carries that chain's error as well
    assert float((path[:, :2] - out.agent_pos[0, 0, t0 + 1 :]).norm(dim=-1).max()) < 0.5
    assert abs(float(y[-1])) < 0.05 and abs(float(path[-1, 1])) < 0.3  # back on y = 0 by the end


@pytest.mark.parametrize(
    ("cls", "kwargs", "key"),
    [
        (HeadingRecovery, {"max_heading_error_deg": 50.0}, "max_heading_error_deg"),
        (HeadingRecovery, {"drift_steps": 0}, "drift_steps"),
        (HeadingRecovery, {"probability": -0.1}, "probability"),
        (LateralRecovery, {"label_weight": 0.0}, "label_weight"),
    ],
)
def test_bad_drift_settings_name_their_key(cls: type, kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigValueError, match=f"model.recovery.*{key}"):
        cls(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"probability": 1.5}, "probability"),
        ({"min_offset_m": 2.0, "max_offset_m": 1.0}, "min_offset_m"),
        ({"min_recovery_steps": 0}, "min_recovery_steps"),
        ({"min_speed_mps": 0.0}, "min_speed_mps"),
    ],
)
def test_bad_settings_name_their_key(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigValueError, match=f"model.recovery.*{key}"):
        LateralRecovery(**kwargs)


def test_a_module_with_recovery_perturbs_by_step_and_trains_on_the_shifted_batch(
    space: ActionSpace,
) -> None:
    import functools

    import pytorch_optimizer

    from drope_traj.model.module import DRoPETrajModule
    from tests.factories import tiny_net

    module = DRoPETrajModule(
        tiny_net(space).train(),
        space,
        functools.partial(pytorch_optimizer.Adan, lr=1e-3),
        recovery=LateralRecovery(probability=1.0, min_speed_mps=0.1),
    )
    batch = synthetic_batch(space)
    first, n = module._perturbed(batch)
    again, m = module._perturbed(batch)
    assert n == m > 0 and torch.equal(first.agent_pos, again.agent_pos)  # same step, same draw
    loss, _ = module.loss(first)
    assert torch.isfinite(loss) and not torch.equal(loss, module.loss(batch)[0])


def test_label_weight_weighs_the_relabelled_tokens_in_the_training_loss(
    space: ActionSpace, monkeypatch: pytest.MonkeyPatch
) -> None:
    import functools

    import pytorch_optimizer
    import torch.nn.functional as F

    from drope_traj.model.module import DRoPETrajModule
    from tests.factories import tiny_net

    cfg = HeadingRecovery(probability=1.0, min_speed_mps=0.1, label_weight=5.0)
    module = DRoPETrajModule(
        tiny_net(space).train(),
        space,
        functools.partial(pytorch_optimizer.Adan, lr=1e-3),
        recovery=cfg,
    )
    batch = synthetic_batch(space)
    perturbed, _ = module._perturbed(batch)
    relabelled = (perturbed.action != batch.action) & (perturbed.action >= 0)  # [B, A, T]
    assert relabelled.any()
    weight = 1.0 + 4.0 * relabelled.float()
    weighted, _ = module.loss(perturbed, weight)
    steps = slice(0, TOKEN_NUM_STEPS - 1)
    labels = perturbed.action[:, :, steps].masked_fill(~perturbed.agent_mask[:, :, None], -1)
    ce = F.cross_entropy(
        module(perturbed).flatten(0, 2), labels.flatten(), ignore_index=-1, reduction="none"
    )
    w = weight[:, :, steps].flatten() * (labels.flatten() >= 0)
    torch.testing.assert_close(weighted, (ce * w).sum() / w.sum())
    assert not torch.allclose(weighted, module.loss(perturbed)[0])
    # training_step hands exactly that weight to the loss
    seen: list[torch.Tensor | None] = []
    loss_fn = module.loss
    monkeypatch.setattr(module, "loss", lambda b, w=None, s=0.0: seen.append(w) or loss_fn(b, w, s))
    monkeypatch.setattr(module, "log_dict", lambda *a, **k: None)
    module.training_step(batch, 0)
    assert seen and torch.equal(seen[0], weight)
