"""``ScenarioRolloutArrays``: simulated futures of one scenario as numpy arrays.

This is what the closed-loop rollout produces, what the metrics score and what the submission
writer serialises. Steps are the 80 WOSAC steps, i.e. WOMD indices 11..90 at 10 Hz, in the
scenario frame (not the per-scene frame of ``SceneBatch``).

Shapes: R rollouts (32 for WOSAC), A simulated objects, 80 steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_SIM_STEPS = 80
NUM_ROLLOUTS = 32


@dataclass
class ScenarioRolloutArrays:
    scenario_id: str
    object_id: np.ndarray  # [A] int64, Track.id of each simulated object
    x: np.ndarray  # [R, A, 80] float32
    y: np.ndarray  # [R, A, 80] float32
    z: np.ndarray  # [R, A, 80] float32
    heading: np.ndarray  # [R, A, 80] float32

    @property
    def num_rollouts(self) -> int:
        return int(self.x.shape[0])
