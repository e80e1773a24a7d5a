"""Callbacks that make chosen training steps non-finite, and record whether the weights moved."""

from __future__ import annotations

from typing import Any

import torch
from lightning import Callback, LightningModule, Trainer

#: batch_idx -> whether the step changed any parameter (filled by ``Poison``).
CHANGED: dict[int, bool] = {}


class Poison(Callback):
    """NaN inputs (hence loss) on ``loss_steps``; a NaN gradient (finite loss) on ``grad_steps``."""

    def __init__(self, loss_steps: list[int] = (), grad_steps: list[int] = ()) -> None:
        self.loss_steps, self.grad_steps = set(loss_steps), set(grad_steps)
        self._before: list[torch.Tensor] = []
        CHANGED.clear()

    def on_train_batch_start(
        self, trainer: Trainer, pl_module: LightningModule, batch: Any, batch_idx: int
    ) -> None:
        self._before = [p.detach().clone() for p in pl_module.parameters()]
        if batch_idx in self.loss_steps:
            batch.agent_pos.fill_(float("nan"))

    def on_after_backward(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if trainer.fit_loop.epoch_loop.batch_idx in self.grad_steps:
            next(p for p in pl_module.parameters() if p.grad is not None).grad.view(-1)[0] = float(
                "inf"
            )

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        CHANGED[batch_idx] = any(
            not torch.equal(a, p) for a, p in zip(self._before, pl_module.parameters(), strict=True)
        )
