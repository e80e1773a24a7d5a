"""Numpy helpers of ragged rows and polylines: where an element sits in its row, arc length.

The CSR layouts of the WOMD reader, the metrics' map tables and the scene builder index their
rows the same way through these (no torch here: the reader imports them).
"""

from __future__ import annotations

import numpy as np


def arc_length(points: np.ndarray) -> np.ndarray:
    """Distance along a polyline from its first point: ``[n, 2] -> [n]``, starting at 0."""
    seg = np.hypot(*np.diff(points, axis=0).T)  # [n-1]
    return np.concatenate([[0.0], np.cumsum(seg)])


def index_in_row(counts: np.ndarray) -> np.ndarray:
    """Position of every element inside its row, for rows of ``counts`` elements laid end to end.

    ``[R] -> [sum(counts)]``: ``index_in_row([2, 3]) == [0, 1, 0, 1, 2]``.
    """
    counts = np.asarray(counts)
    return np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)


__all__ = ["arc_length", "index_in_row"]
