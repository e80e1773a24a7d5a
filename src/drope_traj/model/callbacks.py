"""Training / evaluation callbacks: rollout pictures, step checkpoints, plain progress lines.

``RolloutPictures`` draws the first scenes' closed-loop rollouts after each evaluation.

The module's validation / test step returns its :class:`~drope_traj.model.rollout.RolloutResult`
for the batches it rolls out; this callback draws the first ``num_scenes`` scenes of the first
such batch to PNGs under ``output_dir`` and hands them to every logger that takes images
(TensorBoard ``add_figure``, W&B ``log_image``; the CSV logger has none, the files are on disk).
"""

from __future__ import annotations

import glob
import logging
import math
import resource
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lightning import Callback, LightningModule, Trainer
from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger
from lightning.pytorch.utilities import rank_zero_only

from drope_traj.core.allocator import release_free_memory
from drope_traj.core.fileio import atomic_write_json, temp_glob
from drope_traj.core.progress import EVERY_S, is_tty, progress_line
from drope_traj.data.batch import SceneBatch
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
    one (``python -m drope_traj.analysis.learning_curve``), so the expensive evaluation happens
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


@dataclass
class _Count:
    """What one stage (training, or one evaluation) has done since it started."""

    start_step: int = 0
    start: float = 0.0
    rate_step: int | None = None  # where the rate starts (after training's first step)
    rate_time: float = 0.0
    last_step: int = 0  # step (training) or scenes (evaluation) at the last line
    last_time: float = 0.0
    lines: int = 0
    total: int | None = None
    done: int = 0  # scenes evaluated
    loss_sum: Any = 0.0  # training losses since the last line (a tensor: no device sync per step)
    loss_count: int = 0


def _eval_hooks(stage: str) -> tuple[Callable[..., None], ...]:
    """:class:`ProgressLog`'s epoch-start, batch-end and epoch-end hooks of one evaluation loop
    (``"test"`` or ``"val"``): the two loops count their scenes alike."""

    def epoch_start(self: ProgressLog, trainer: Trainer, pl_module: LightningModule) -> None:
        self._eval_start(trainer, stage)

    def batch_end(
        self: ProgressLog,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        self._eval_batch(trainer, stage, batch)

    def epoch_end(self: ProgressLog, trainer: Trainer, pl_module: LightningModule) -> None:
        self._eval_end(trainer, stage)

    return epoch_start, batch_end, epoch_end


class ProgressLog(Callback):
    """Plain progress lines of training and evaluation, for output that is no terminal.

    ``make quickstart > log 2>&1`` has no terminal: the rich bar draws nothing there until the
    end, so this callback writes ``train: 20/1400 steps (1 %), loss 2.31, 1.02 steps/s, elapsed
    00:25, ETA 22:30`` (and ``test: 16/32 scenes ...`` in ``drope-eval``, ``val: ...`` during
    training) to the app's log, on rank zero: training's first line after ``first_after`` steps
    (an early ETA), then one every ``every_n_steps`` steps or ``every_s`` seconds, whichever
    comes first, and one at the end. Training's rate leaves out its first step (data start-up);
    its loss is the mean since the previous line (``nan`` if a step's loss was not finite).

    Args:
        every_n_steps: a training line every this many optimiser steps (None: by time only).
        every_s: a line every this many seconds (None: by steps only).
        first_after: steps before the first training line.
        on_tty: on a terminal, where the rich bar shows progress: ``"none"``, ``"first"`` (only
            training's first line, for its ETA: the bar counts one epoch, not the run) or
            ``"all"``.
    """

    def __init__(
        self,
        every_n_steps: int | None = None,
        every_s: float | None = EVERY_S,
        first_after: int = 10,
        on_tty: str = "first",
    ) -> None:
        super().__init__()
        if every_n_steps is not None and every_n_steps < 1:
            raise ValueError(f"Expected every_n_steps >= 1 or null, got {every_n_steps}")
        if every_s is not None and every_s <= 0:
            raise ValueError(f"Expected every_s > 0 or null, got {every_s}")
        if first_after < 1:
            raise ValueError(f"Expected first_after >= 1, got {first_after}")
        if on_tty not in ("none", "first", "all"):
            raise ValueError(f"Expected on_tty 'none', 'first' or 'all', got {on_tty!r}")
        self.every_n_steps, self.every_s, self.first_after = every_n_steps, every_s, first_after
        self.on_tty = on_tty
        self._train = _Count()
        self._eval = _Count()

    def _active(self, trainer: Trainer, first_line: bool = False) -> bool:
        """Whether this rank writes lines now (``first_line``: training's first is due)."""
        if not trainer.is_global_zero or trainer.sanity_checking:
            return False
        tty = is_tty(sys.stdout)
        return not tty or self.on_tty == "all" or (first_line and self.on_tty == "first")

    def _due(self, c: _Count, step: int | None, now: float) -> bool:
        """Whether a line is due: ``every_n_steps`` since the last (training) or ``every_s``."""
        if step is not None and self.every_n_steps is not None:
            if step - c.last_step >= self.every_n_steps:
                return True
        return self.every_s is not None and now - c.last_time >= self.every_s

    @staticmethod
    def _write(c: _Count, line: str, count: int, now: float) -> None:
        log.info("%s", line)
        c.last_step, c.last_time, c.lines = count, now, c.lines + 1

    # -- training ---------------------------------------------------------------------------

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        step = trainer.global_step  # > 0 when resumed
        self._train = _Count(start_step=step, start=time.perf_counter(), last_step=step)
        total = trainer.estimated_stepping_batches  # max_steps, else epochs x batches per epoch
        self._train.total = int(total) if total is not None and math.isfinite(total) else None

    def _train_line(self, step: int, now: float) -> str:
        c = self._train
        loss = f"loss {float(c.loss_sum) / c.loss_count:.4g}" if c.loss_count else ""
        c.loss_sum, c.loss_count = 0.0, 0
        rate_of = None if c.rate_step is None else (step - c.rate_step, now - c.rate_time)
        return progress_line(
            "train", step, c.total, now - c.start, "step", rate_of=rate_of, extra=loss
        )

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        c = self._train
        if not self._active(trainer, first_line=c.lines == 0):
            return
        loss = outputs.get("loss") if isinstance(outputs, dict) else outputs
        if loss is not None:
            c.loss_sum = c.loss_sum + (loss.detach() if hasattr(loss, "detach") else loss)
            c.loss_count += 1
        step, now = trainer.global_step, time.perf_counter()
        if c.rate_step is None:
            if step > c.start_step:  # the first optimiser step is done: the rate starts here
                c.rate_step, c.rate_time, c.last_time = step, now, now
            return
        if (c.lines == 0 and step - c.start_step >= self.first_after) or (
            c.lines > 0 and self._due(c, step, now)
        ):
            self._write(c, self._train_line(step, now), step, now)

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        step = trainer.global_step
        if self._active(trainer) and step != self._train.last_step:
            now = time.perf_counter()
            self._write(self._train, self._train_line(step, now), step, now)

    # -- evaluation (drope-eval's test split, and validation during training) ----------------

    def _eval_start(self, trainer: Trainer, stage: str) -> None:
        """Start counting ``stage``'s scenes (of ``trainer.num_<stage>_batches`` batches)."""
        batches = getattr(trainer, f"num_{stage}_batches")
        loaders = getattr(trainer, f"{stage}_dataloaders")
        now = time.perf_counter()
        self._eval = _Count(start=now, last_time=now)
        num = sum(batches) if isinstance(batches, list) else batches
        loaders = list(loaders) if isinstance(loaders, (list, tuple)) else [loaders]
        first = loaders[0] if loaders else None
        # the shard stream batches itself (a loader with batch_size=None)
        size = getattr(first, "batch_size", None) or getattr(
            getattr(first, "dataset", None), "batch_size", None
        )
        if size and math.isfinite(num):
            self._eval.total = int(num) * int(size)  # at most: the last batch may be short

    def _eval_batch(self, trainer: Trainer, stage: str, batch: Any) -> None:
        if not self._active(trainer):
            return
        c, now = self._eval, time.perf_counter()
        c.done += int(getattr(batch, "batch_size", 1))
        if c.lines == 0 or self._due(c, None, now) or c.done == c.total:
            line = progress_line(stage, c.done, c.total, now - c.start, "scene")
            self._write(c, line, c.done, now)

    def _eval_end(self, trainer: Trainer, stage: str) -> None:
        if not self._active(trainer):
            return
        c, now = self._eval, time.perf_counter()
        if c.done and (c.last_step != c.done or c.total != c.done):  # a short last batch
            self._write(
                c, progress_line(stage, c.done, c.done, now - c.start, "scene"), c.done, now
            )

    on_test_epoch_start, on_test_batch_end, on_test_epoch_end = _eval_hooks("test")
    on_validation_epoch_start, on_validation_batch_end, on_validation_epoch_end = _eval_hooks("val")


class ReleaseFreeMemory(Callback):
    """Every ``every_n_steps`` optimiser steps, return malloc's free pages to the kernel.

    The apps keep large blocks in malloc's heap (:mod:`drope_traj.core.allocator`), which saves
    a step's page faults; when block sizes vary between batches the heap fragments and RSS grows
    without bound (RPE: 15.7 GB by step 104 and climbing, for a 4.4 GiB live peak). One
    trim per ``every_n_steps`` bounds it at the cost of one step's faults
    (``conf/callbacks/release_free_memory.yaml`` has the numbers). 0 turns it off.
    """

    def __init__(self, every_n_steps: int = 5) -> None:
        if every_n_steps < 0:
            raise ValueError(f"every_n_steps must be >= 0, got {every_n_steps}")
        self.every_n_steps = every_n_steps
        self.trims = 0

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        step = trainer.global_step
        if self.every_n_steps and step % self.every_n_steps == 0 and release_free_memory():
            self.trims += 1
