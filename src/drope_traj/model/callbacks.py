"""``RolloutPictures``: draw the first scenes' closed-loop rollouts after each evaluation.

The module's validation / test step returns its :class:`~drope_traj.model.rollout.RolloutResult`
for the batches it rolls out; this callback draws the first ``num_scenes`` scenes of the first
such batch to PNGs under ``output_dir`` and hands them to every logger that takes images
(TensorBoard ``add_figure``, W&B ``log_image``; the CSV logger has none, the files are on disk).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from lightning import Callback, LightningModule, Trainer
from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger
from lightning.pytorch.utilities import rank_zero_only

from drope_traj.data.batch import SceneBatch
from drope_traj.model.plotting import draw_scene, rollout_gif

log = logging.getLogger(__name__)


class RolloutPictures(Callback):
    """Rollout PNGs (and optionally one GIF) of the first evaluated scenes.

    Args:
        output_dir: folder for ``<stage>_step<global step>_<scenario>.png``.
        num_scenes: scenes drawn per evaluation.
        every_n_epochs: draw on validation epochs divisible by this (test: always).
        gif: also animate the first scene (``.gif``).
    """

    def __init__(self, output_dir: str, num_scenes: int = 2, every_n_epochs: int = 1, gif: bool = False) -> None:
        super().__init__()
        if num_scenes < 0 or every_n_epochs < 1:
            raise ValueError(f"Expected num_scenes >= 0 and every_n_epochs >= 1, got {num_scenes}, {every_n_epochs}")
        self.output_dir, self.num_scenes, self.every_n_epochs, self.gif = Path(output_dir), num_scenes, every_n_epochs, gif
        self.paths: list[Path] = []
        self._drawn = 0

    def _on_batch_end(self, trainer: Trainer, stage: str, outputs: Any, batch: SceneBatch) -> None:
        if not isinstance(outputs, dict) or "rollout" not in outputs or self._drawn >= self.num_scenes:
            return
        if trainer.sanity_checking or not trainer.is_global_zero:
            return
        result = outputs["rollout"]
        for b in range(min(batch.batch_size, self.num_scenes - self._drawn)):
            name = f"{stage}_step{trainer.global_step:06d}_{batch.scenario_id[b]}"
            fig = draw_scene(batch, b, result, title=f"{batch.scenario_id[b]} ({stage}, step {trainer.global_step})")
            path = self.output_dir / f"{name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(path)
            self.paths.append(path)
            self._log_figure(trainer, f"{stage}/rollout_{self._drawn}", fig, path)
            if self.gif and self._drawn == 0:
                self.paths.append(rollout_gif(batch, b, result, self.output_dir / f"{name}.gif"))
            self._drawn += 1

    @rank_zero_only
    def _log_figure(self, trainer: Trainer, key: str, fig: Any, path: Path) -> None:
        for logger in trainer.loggers:
            if isinstance(logger, TensorBoardLogger):
                logger.experiment.add_figure(key, fig, global_step=trainer.global_step)
            elif isinstance(logger, WandbLogger):
                logger.log_image(key=key, images=[str(path)], step=trainer.global_step)

    def on_validation_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._drawn = 0 if trainer.current_epoch % self.every_n_epochs == 0 else self.num_scenes

    def on_test_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._drawn = 0

    def on_validation_batch_end(self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any,
                                batch_idx: int, dataloader_idx: int = 0) -> None:
        self._on_batch_end(trainer, "val", outputs, batch)

    def on_test_batch_end(self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any,
                          batch_idx: int, dataloader_idx: int = 0) -> None:
        self._on_batch_end(trainer, "test", outputs, batch)
