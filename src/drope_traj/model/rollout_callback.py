"""``RolloutCallback``: one place that picks the rollouts out of Lightning's evaluation hooks.

The module's validation / test step returns ``{"rollout": RolloutResult, ...}`` for the batches it
rolls out and something else for the others. Callbacks that use rollouts (pictures, submission
shards) subclass this and implement :meth:`RolloutCallback.on_rollout` instead of repeating
Lightning's two batch-end hooks and the check of their ``outputs``.
"""

from __future__ import annotations

from typing import Any

from lightning import Callback, LightningModule, Trainer

from drope_traj.data.batch import SceneBatch
from drope_traj.model.rollout import RolloutResult

__all__ = ["RolloutCallback"]


class RolloutCallback(Callback):
    """Calls :meth:`on_rollout` for every validation or test batch that was rolled out."""

    def on_rollout(
        self, trainer: Trainer, stage: str, batch: SceneBatch, rollout: RolloutResult
    ) -> None:
        """Hook: ``rollout`` of ``batch`` in ``stage`` (``"val"`` or ``"test"``). No-op.

        The module is ``trainer.lightning_module``.
        """

    def on_validation_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, *_: int
    ) -> None:
        """Lightning hook (``batch_idx``, ``dataloader_idx`` unused)."""
        self._batch_end(trainer, "val", outputs, batch)

    def on_test_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, *_: int
    ) -> None:
        """Lightning hook (``batch_idx``, ``dataloader_idx`` unused)."""
        self._batch_end(trainer, "test", outputs, batch)

    def _batch_end(self, trainer: Trainer, stage: str, outputs: Any, batch: Any) -> None:
        if isinstance(outputs, dict) and "rollout" in outputs:
            self.on_rollout(trainer, stage, batch, outputs["rollout"])
