"""The step-based learning-rate schedule: built for a run's length, and extended on a resume.

The scheduler factory is a partial taking ``(optimizer, total_steps=...)`` (``model.scheduler``).
Resuming with a larger ``trainer.max_steps`` rebuilds the restored schedule for the new total and
continues it at the restored step (:func:`extended_schedule`), i.e. the run follows the schedule it
would have had with the new ``max_steps`` from the start.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from drope_traj.core.errors import ConfigValueError

#: Builds the LR scheduler as ``scheduler(optimizer, total_steps=...)``.
SchedulerFactory = Callable[..., torch.optim.lr_scheduler.LRScheduler]


def schedule_kwargs(factory: SchedulerFactory, total: int) -> dict[str, Any]:
    """The keywords that make ``factory`` a schedule of ``total`` steps."""
    kwargs: dict[str, Any] = {"total_steps": total}
    pct_start = getattr(factory, "keywords", {}).get("pct_start")
    if pct_start is not None and float(pct_start * total) == 1.0:
        # OneCycleLR divides by (pct_start * total - 1): a one-step warm-up is a 0/0 in torch.
        kwargs["pct_start"] = 2.0 / total
    return kwargs


def extended_schedule(
    old: Any, factory: SchedulerFactory, total: int
) -> torch.optim.lr_scheduler.LRScheduler | None:
    """The restored scheduler ``old`` rebuilt for ``total`` steps and moved to its step, or None
    when it already plans ``total`` steps (or has no ``total_steps``): a run resumed with the same
    ``max_steps`` keeps its restored scheduler untouched (bitwise resume).

    Lightning restores the scheduler's state, ``total_steps`` included, after
    ``configure_optimizers``; a one-cycle schedule of the old run would then fail at its old end
    ("Tried to step N times"). Restarting the schedule instead (a new warm-up) would need a
    weights-only load, which the train app does not offer yet.

    Raises:
        ConfigValueError: ``old`` has done more steps than ``total``.
    """
    old_total = getattr(old, "total_steps", None)
    if old_total is None or old_total == total:
        return None
    done = int(old.last_epoch)
    if done > total:
        raise ConfigValueError(
            f"the checkpoint has done {done} scheduler steps, more than this run's {total}: "
            f"set trainer.max_steps to at least {done}"
        )
    new = factory(old.optimizer, **schedule_kwargs(factory, total))
    new.last_epoch, new._step_count = done - 1, max(int(getattr(old, "_step_count", 1)), 2)
    new.step()  # sets every group's lr to the new schedule's value at step ``done``
    return new
