"""``ScenarioRolloutArrays``: simulated futures of one scenario as numpy arrays.

This is what the closed-loop rollout produces, what the metrics score and what the submission
writer serialises. Steps are the 80 WOSAC steps, i.e. WOMD indices 11..90 at 10 Hz, in the
scenario frame (not the per-scene frame of ``SceneBatch``).

Shapes: R rollouts (32 for WOSAC), A simulated objects, 80 steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drope_traj.womd.arrays import ScenarioArrays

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

    def repeat(self, num_rollouts: int) -> ScenarioRolloutArrays:
        """This rollout (R = 1) copied ``num_rollouts`` times, e.g. a deterministic baseline."""
        if self.num_rollouts != 1:
            raise ValueError(
                f"scenario {self.scenario_id}: repeat() takes one rollout, got {self.num_rollouts}"
            )

        def rep(a: np.ndarray) -> np.ndarray:
            return np.repeat(a, num_rollouts, axis=0)

        return ScenarioRolloutArrays(
            self.scenario_id,
            self.object_id,
            rep(self.x),
            rep(self.y),
            rep(self.z),
            rep(self.heading),
        )


def logged_rollouts(
    scenario: ScenarioArrays, num_rollouts: int = NUM_ROLLOUTS
) -> ScenarioRolloutArrays:
    """The logged future of every simulated object as ``num_rollouts`` identical rollouts.

    This is the ceiling of the realism metrics: a policy that reproduced the log exactly. A
    rollout has no gaps, so an invalid logged step holds the object's last valid state.

    Shapes: returns ``[R, S, 80]`` arrays, S objects valid at the current step (track order).
    """
    c = scenario.current_index
    sim = scenario.valid[:, c]
    steps = np.arange(scenario.num_steps)[None]  # [1, T]
    last = np.maximum.accumulate(np.where(scenario.valid[sim], steps, 0), axis=1)  # [S, T]

    def future(a: np.ndarray) -> np.ndarray:
        held = np.take_along_axis(a[sim], last, axis=1)[:, c + 1 :].astype(np.float32)  # [S, 80]
        return np.repeat(held[None], num_rollouts, axis=0)  # [R, S, 80]

    return ScenarioRolloutArrays(
        scenario.scenario_id,
        scenario.object_id[sim].astype(np.int64),
        future(scenario.x),
        future(scenario.y),
        future(scenario.z),
        future(scenario.heading),
    )
