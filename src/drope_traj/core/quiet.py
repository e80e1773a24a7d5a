"""Silence the third-party messages a user of drope-traj cannot act on, and nothing else.

Every app calls :func:`quiet_third_party` (through :func:`drope_traj.apps.runtime.hydra_app`).
Each filter names the message, its category and the module it is attributed to, so a new warning
of the same library, or the same text from elsewhere, still shows; ``extras.ignore_warnings=true``
silences every warning. Below every stage: any package may import this module, and it imports
nothing of the project.
"""

from __future__ import annotations

import logging
import warnings

#: (message regex, category, module regex) of each warning filtered, with why it is noise.
WARNINGS: tuple[tuple[str, type[Warning], str], ...] = (
    # torchdata's StatefulDataLoader calls a torch API that torch deprecated (torchdata 0.11).
    (r"'set_vital' is deprecated", UserWarning, r"torchdata\.stateful_dataloader"),
    # Lightning's pytree helper builds torch's deprecated LeafSpec (Lightning 2.6 on torch 2.13).
    (
        r"`isinstance\(treespec, LeafSpec\)` is deprecated",
        FutureWarning,
        r"lightning\.pytorch\.utilities\._pytree",
    ),
    # The shard dataset has a length and splits its shards by worker and rank itself
    # (drope_traj.data.dataset), which is what this caution asks for.
    (
        r"Your `IterableDataset` has `__len__` defined",
        UserWarning,
        r"lightning\.pytorch\.utilities\.data",
    ),
)

#: Loggers whose advertisement lines are dropped: Lightning's start-up tips to install its cloud
#: logger (every training run) and its cloud checkpointing (every ``Trainer.test`` without fit).
ADVERT_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")
#: The packages those tips advertise, as the tips link them.
ADVERTISED = ("[litlogger](https://pypi.org/", "[litmodels](https://pypi.org/")


class _DropAdverts(logging.Filter):
    """Drop Lightning's tips that advertise its cloud services; keep its other lines."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not (message.startswith("💡 Tip:") and any(a in message for a in ADVERTISED))


_ADVERTS = _DropAdverts()


def quiet_third_party() -> None:
    """Install the filters (idempotent: ``warnings`` drops a filter added twice)."""
    for message, category, module in WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category, module=module)
    for name in ADVERT_LOGGERS:
        logger = logging.getLogger(name)
        if _ADVERTS not in logger.filters:
            logger.addFilter(_ADVERTS)


__all__ = ["ADVERTISED", "ADVERT_LOGGERS", "WARNINGS", "quiet_third_party"]
