"""``RolloutPictures``: draw the first scenes' closed-loop rollouts after each evaluation.

The module's validation / test step returns its :class:`~drope_traj.model.rollout.RolloutResult`
for the batches it rolls out; this callback draws the first ``num_scenes`` scenes of the first
such batch to PNGs under ``output_dir`` and hands them to every logger that takes images
(TensorBoard ``add_figure``, W&B ``log_image``; the CSV logger has none, the files are on disk).
"""

from __future__ import annotations

import glob
import logging
import resource
import time
from pathlib import Path
from typing import Any

from lightning import Callback, LightningModule, Trainer
from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger
from lightning.pytorch.utilities import rank_zero_only

from drope_traj.data.batch import SceneBatch
from drope_traj.fileio import atomic_write_json, temp_glob
from drope_traj.model.plotting import draw_scene, rollout_gif
from drope_traj.model.rollout import RolloutResult
from drope_traj.model.rollout_callback import RolloutCallback

log = logging.getLogger(__name__)


class RolloutPictures(RolloutCallback):
    """Rollout PNGs (and optionally one GIF) of the first evaluated scenes.

    Args:
        output_dir: folder for ``<stage>_step<global step>_<scenario>.png``.
        num_scenes: scenes drawn per evaluation.
        every_n_epochs: draw on validation epochs divisible by this (test: always).
        gif: also animate the first scene (``.gif``).
    """

    def __init__(
        self, output_dir: str, num_scenes: int = 2, every_n_epochs: int = 1, gif: bool = False
    ) -> None:
        super().__init__()
        if num_scenes < 0 or every_n_epochs < 1:
            raise ValueError(
                "Expected num_scenes >= 0 and every_n_epochs >= 1, "
                f"got {num_scenes}, {every_n_epochs}"
            )
        self.output_dir, self.num_scenes, self.every_n_epochs, self.gif = (
            Path(output_dir),
            num_scenes,
            every_n_epochs,
            gif,
        )
        self.paths: list[Path] = []
        self._drawn = 0

    def on_rollout(
        self, trainer: Trainer, stage: str, batch: SceneBatch, rollout: RolloutResult
    ) -> None:
        """Draw the scenes of ``batch`` still wanted this evaluation (on rank zero)."""
        if self._drawn >= self.num_scenes:
            return
        if trainer.sanity_checking or not trainer.is_global_zero:
            return
        for b in range(min(batch.batch_size, self.num_scenes - self._drawn)):
            name = f"{stage}_step{trainer.global_step:06d}_{batch.scenario_id[b]}"
            fig = draw_scene(
                batch,
                b,
                rollout,
                title=f"{batch.scenario_id[b]} ({stage}, step {trainer.global_step})",
            )
            path = self.output_dir / f"{name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(path)
            self.paths.append(path)
            self._log_figure(trainer, f"{stage}/rollout_{self._drawn}", fig, path)
            if self.gif and self._drawn == 0:
                self.paths.append(rollout_gif(batch, b, rollout, self.output_dir / f"{name}.gif"))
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


class StepCheckpoints(Callback):
    """Save a checkpoint at given optimiser steps (e.g. log-spaced), for learning curves.

    Lightning's ``ModelCheckpoint`` saves every n steps; a learning curve wants few checkpoints
    spread over orders of magnitude (100, 200, 400, ...) that are then scored closed loop one by
    one (``python -m drope_traj.bench.learning_curve``), so the expensive evaluation happens
    after training and can be repeated with other metrics. Beside each ``step_<N>.ckpt`` a
    ``step_<N>.json`` records the scenes seen, the training wall time and the trainer process's
    CPU time up to that step (carried across a resume).

    Args:
        dirpath: folder for ``step_<NNNNNN>.ckpt`` and ``.json``.
        steps: global steps at which to save; the last training step is always saved too.
    """

    def __init__(self, dirpath: str, steps: list[int]) -> None:
        super().__init__()
        if any(int(s) < 1 for s in steps):
            raise ValueError(f"Expected steps >= 1, got {list(steps)}")
        self.dirpath = Path(dirpath)
        self.steps = sorted({int(s) for s in steps})
        self.scenes_seen = 0
        self._wall = self._cpu = 0.0  # totals of earlier (resumed-from) runs
        self._start_wall = self._start_cpu = 0.0

    @staticmethod
    def _cpu_now() -> float:
        usage = resource.getrusage(resource.RUSAGE_SELF)
        return usage.ru_utime + usage.ru_stime

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._start_wall, self._start_cpu = time.perf_counter(), self._cpu_now()

    def _totals(self) -> tuple[float, float]:
        return (
            self._wall + time.perf_counter() - self._start_wall,
            self._cpu + self._cpu_now() - self._start_cpu,
        )

    def state_dict(self) -> dict[str, Any]:
        wall, cpu = self._totals()
        return {"scenes_seen": self.scenes_seen, "wall_s": wall, "cpu_s": cpu}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.scenes_seen = int(state_dict["scenes_seen"])
        self._wall, self._cpu = float(state_dict["wall_s"]), float(state_dict["cpu_s"])

    def _save(self, trainer: Trainer) -> None:
        path = self.dirpath / f"step_{trainer.global_step:06d}.ckpt"
        if path.exists() and path.with_suffix(".json").exists():
            # done; a checkpoint without its record (a stop in between) is redone. The same test on
            # every rank (a shared folder), since save_checkpoint holds a barrier
            return
        trainer.save_checkpoint(path)
        if trainer.is_global_zero:
            wall, cpu = self._totals()
            record = {
                "step": trainer.global_step,
                "scenes_seen": self.scenes_seen,
                "train_wall_s": round(wall, 1),
                "train_cpu_s": round(cpu, 1),
            }
            for stale in self.dirpath.glob(temp_glob(glob.escape(path.stem) + ".json")):
                stale.unlink(missing_ok=True)  # of a record write that was killed
            atomic_write_json(path.with_suffix(".json"), record)
        log.info("step checkpoint: %s", path)

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        self.scenes_seen += int(getattr(batch, "batch_size", 0)) * trainer.world_size
        if trainer.global_step in self.steps:
            self._save(trainer)

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._save(trainer)
