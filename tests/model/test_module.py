"""LightningModule: the loss learns (overfit one batch), masks hold, optimizer groups are right."""

from __future__ import annotations

import hydra
import pytest
import torch

from drope_traj.model.module import DRoPETrajModule
from tests.factories import synthetic_batch, tiny_action_space

TINY_SPACE = [
    "data.action_space.num_accel=5",
    "data.action_space.max_accel=4.0",
    "data.action_space.num_yaw_rate=5",
    "data.action_space.max_yaw_rate=0.6",
]


def tiny_module(compose_cfg, *overrides: str) -> DRoPETrajModule:
    cfg = compose_cfg(
        "train",
        [
            *TINY_SPACE,
            "model.net.dim=32",
            "model.net.num_layers=2",
            "model.scheduler=null",
            *overrides,
        ],
    )
    torch.manual_seed(0)
    return hydra.utils.instantiate(cfg.model)


def test_overfits_one_batch(compose_cfg) -> None:
    module = tiny_module(compose_cfg)
    batch = synthetic_batch(tiny_action_space(), batch_size=2, num_agents=4)
    opt = module.configure_optimizers()["optimizer"]
    first = None
    for _ in range(120):
        loss, _ = module.loss(batch)
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
        opt.step()
    final, acc = module.loss(batch)
    assert float(final) < first / 10, (first, float(final))
    assert float(acc) > 0.9


def test_loss_ignores_masked_labels_and_padding(compose_cfg) -> None:
    module = tiny_module(compose_cfg)
    batch = synthetic_batch(tiny_action_space())
    loss, _ = module.loss(batch)
    pad = ~batch.agent_mask
    batch.action[pad] = 3  # labels of padded agents must not count
    assert torch.equal(module.loss(batch)[0], loss)
    batch.action[:] = -1
    with pytest.raises(ValueError, match="no action label"):
        module.loss(batch)


def test_optimizer_groups_cover_every_parameter_once(compose_cfg) -> None:
    module = tiny_module(compose_cfg)
    opt = module.configure_optimizers()["optimizer"]
    groups = [set(map(id, g["params"])) for g in opt.param_groups]
    assert not groups[0] & groups[1]
    assert groups[0] | groups[1] == set(map(id, module.net.parameters()))
    assert opt.param_groups[1]["weight_decay"] == 0.0
    assert all(p.dim() >= 2 for p in opt.param_groups[0]["params"])
    assert type(opt).__name__ == "Adan" and opt.param_groups[0]["lr"] == pytest.approx(1e-2)


def test_mismatched_action_space_fails_at_construction(compose_cfg) -> None:
    cfg = compose_cfg(
        "train",
        [*TINY_SPACE, "model.net.dim=32", "model.net.num_layers=1", "model.net.num_actions=7"],
    )
    with pytest.raises(Exception, match="num_actions"):
        hydra.utils.instantiate(cfg.model)


def test_label_smoothing_smooths_the_training_loss_only(compose_cfg, monkeypatch) -> None:
    import torch.nn.functional as F

    from drope_traj.core.layout import TOKEN_NUM_STEPS

    module = tiny_module(compose_cfg, "model.label_smoothing=0.2")
    module.net.eval()  # no dropout: the same logits for every call below
    batch = synthetic_batch(tiny_action_space())
    steps = slice(0, TOKEN_NUM_STEPS - 1)
    labels = batch.action[:, :, steps].masked_fill(~batch.agent_mask[:, :, None], -1)
    logits = module(batch).flatten(0, 2)  # [B * A * (T - 1), V]
    smoothed = F.cross_entropy(logits, labels.flatten(), ignore_index=-1, label_smoothing=0.2)
    plain = F.cross_entropy(logits, labels.flatten(), ignore_index=-1)
    torch.testing.assert_close(module.loss(batch, smoothing=0.2)[0], smoothed)
    torch.testing.assert_close(module.loss(batch)[0], plain)  # what validation and test report
    assert smoothed > plain
    seen: list[float] = []
    loss_fn = module.loss
    monkeypatch.setattr(module, "loss", lambda b, w=None, s=0.0: seen.append(s) or loss_fn(b, w, s))
    monkeypatch.setattr(module, "log_dict", lambda *a, **k: None)
    module.training_step(batch, 0)
    assert seen == [0.2]


@pytest.mark.parametrize("value", [-0.1, 1.0])
def test_bad_label_smoothing_names_its_key(compose_cfg, value: float) -> None:
    with pytest.raises(Exception, match="model.label_smoothing"):
        tiny_module(compose_cfg, f"model.label_smoothing={value}")
