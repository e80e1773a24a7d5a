"""``RolloutCallback`` hands the rollouts of both evaluation stages, and only those, to its hook."""

from __future__ import annotations

from types import SimpleNamespace

from drope_traj.model.rollout_callback import RolloutCallback


class Recorder(RolloutCallback):
    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def on_rollout(self, trainer, stage, batch, rollout) -> None:
        self.calls.append((trainer, stage, batch, rollout))


def test_rollouts_of_validation_and_test_batches_reach_on_rollout() -> None:
    cb, trainer, module = Recorder(), SimpleNamespace(), SimpleNamespace()
    cb.on_validation_batch_end(trainer, module, {"rollout": "r1", "loss": 0}, "b1", 0)
    cb.on_test_batch_end(trainer, module, {"rollout": "r2"}, "b2", 3, 1)
    assert cb.calls == [(trainer, "val", "b1", "r1"), (trainer, "test", "b2", "r2")]


def test_batches_without_a_rollout_are_passed_over() -> None:
    cb = Recorder()
    cb.on_validation_batch_end(SimpleNamespace(), SimpleNamespace(), {"loss": 0}, "b", 0)
    cb.on_test_batch_end(SimpleNamespace(), SimpleNamespace(), None, "b", 0)
    assert cb.calls == []
