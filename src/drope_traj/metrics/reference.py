"""Floor and ceiling of the realism metrics: constant velocity and the logged future.

A realism number alone says little: on generated scenes a constant-velocity rollout already
scores a meta-metric around 0.5 and the log itself scores ~0.85, not 1. So every realism
number is reported between these two references *on the same scenes*, and as **gap closed**::

    gap_closed = (model - cv) / (log - cv)

0 is constant velocity, 1 is the log (for rates and ADE, where lower is better, the same formula
still gives 1 at the log's value). The references are deterministic per scenario, so their
per-scenario scores are cached (:class:`ScoreCache`) and cost nothing after the first time.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor

from drope_traj.core.fileio import atomic_write_json
from drope_traj.metrics.keys import GAP_FIELDS

log = logging.getLogger(__name__)


def gap_closed(model: float, floor: float, ceiling: float) -> float:
    """``(model - floor) / (ceiling - floor)``; NaN when the references coincide or are NaN."""
    span = ceiling - floor
    if not math.isfinite(span) or abs(span) < 1e-12 or not math.isfinite(model):
        return float("nan")
    return (model - floor) / span


def gap_closed_table(
    model: Mapping[str, float], cv: Mapping[str, float], logged: Mapping[str, float]
) -> dict[str, float]:
    """:func:`gap_closed` of every :data:`GAP_FIELDS` entry present in all three mappings."""
    return {
        k: gap_closed(float(model[k]), float(cv[k]), float(logged[k]))
        for k in GAP_FIELDS
        if k in model and k in cv and k in logged
    }


class ScoreCache:
    """Per-scenario score vectors keyed by a string, in memory and optionally in a JSON file.

    The file is read once at construction and rewritten atomically
    (:func:`~drope_traj.core.fileio.atomic_write_json`) by :meth:`flush`, so a killed job leaves
    either the old or the new cache, never a torn one. Values are plain lists of floats (JSON,
    non-finite as null), never pickles.

    Args:
        path: the JSON file; None keeps the cache in memory only.
    """

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self._scores: dict[str, list[float]] = {}
        self._dirty = False
        if self.path is not None and self.path.exists():
            try:
                data = json.loads(self.path.read_text())
                self._scores = {
                    str(k): [math.nan if x is None else float(x) for x in v]
                    for k, v in data["scores"].items()
                }
            except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
                log.warning(
                    "reference score cache %s is unreadable (%s); starting empty", self.path, err
                )

    def __len__(self) -> int:
        return len(self._scores)

    def get(self, key: str) -> Tensor | None:
        values = self._scores.get(key)
        return None if values is None else torch.tensor(values, dtype=torch.float64)

    def put(self, key: str, scores: Tensor) -> None:
        self._scores[key] = [float(x) for x in scores.detach().cpu().double().tolist()]
        self._dirty = True

    def flush(self) -> None:
        """Write the file if anything changed (no-op for an in-memory cache)."""
        if self.path is None or not self._dirty:
            return
        strict = {k: [x if math.isfinite(x) else None for x in v] for k, v in self._scores.items()}
        atomic_write_json(
            self.path, {"scores": strict}, indent=None, sort_keys=False, allow_nan=False
        )
        self._dirty = False


__all__ = ["ScoreCache", "gap_closed", "gap_closed_table"]
