"""Log and sim scenes of one scenario as tensors, after checking the rollouts against it.

A *scene* holds 91 steps for every simulated object (valid at the current step): the logged
history, then either the logged future (the log scene) or one rollout (a sim scene). Scene 0 is
the log scene and scenes ``1..R`` are the rollouts, so one tensor ``[N = 1 + R, S, T]`` feeds
every feature at once (../shared/docs/wosac-metrics.md §1.3):

* invalid logged states keep their stored numbers (usually zeros);
* future box sizes are the logged step-10 sizes in every scene;
* sim scenes are valid at every future step; the log scene keeps logged validity.

The rollouts are first checked by ``drope_traj.womd.validation.check_rollouts`` (re-exported
here); the WOMD layout the metrics assume is :mod:`drope_traj.core.layout`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from drope_traj.core.layout import WOMD_CURRENT_INDEX
from drope_traj.womd.arrays import ScenarioArrays
from drope_traj.womd.rollouts import ScenarioRolloutArrays
from drope_traj.womd.validation import (
    check_rollouts,
    check_scenario,
    eval_agent_indices,
    sim_agent_indices,
)


@dataclass
class Scenes:
    """The log scene and R sim scenes of one scenario.

    Shapes: N = 1 + R scenes (0 = log), S sim agents in track order, T = 91 steps, E scored.
    """

    scenario_id: str
    object_id: Tensor  # [S] int64
    object_type: Tensor  # [S] int64
    x: Tensor  # [N, S, T]
    y: Tensor  # [N, S, T]
    z: Tensor  # [N, S, T]
    heading: Tensor  # [N, S, T]
    length: Tensor  # [S, T]
    width: Tensor  # [S, T]
    height: Tensor  # [S, T]
    valid: Tensor  # [N, S, T] bool
    eval_index: Tensor  # [E] int64, positions on the S axis

    @property
    def num_rollouts(self) -> int:
        return int(self.x.shape[0]) - 1

    @property
    def eval_mask(self) -> Tensor:
        """Logged validity of the scored objects at the simulated steps. ``[E, 80]``."""
        return self.valid[0, self.eval_index, WOMD_CURRENT_INDEX + 1 :]


def build_scenes(
    scenario: ScenarioArrays,
    rollouts: ScenarioRolloutArrays,
    num_rollouts: int | None = 32,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> Scenes:
    """Check the rollouts, then assemble log and sim scenes on ``device`` in ``dtype``.

    Values are rounded to float32 first (as the official loader does) even for float64 scenes.
    """
    check_scenario(scenario)
    column = check_rollouts(scenario, rollouts, num_rollouts)
    sim_idx = sim_agent_indices(scenario)
    c = WOMD_CURRENT_INDEX

    def tracks(a: np.ndarray) -> np.ndarray:
        return np.asarray(a, dtype=np.float32)[sim_idx]  # [S, T]

    def scenes(log: np.ndarray, sim: np.ndarray) -> Tensor:
        sim = np.asarray(sim, dtype=np.float32)[:, column]  # [R, S, 80]
        hist = np.broadcast_to(log[None, :, : c + 1], (sim.shape[0], *log[:, : c + 1].shape))
        full = np.concatenate([log[None], np.concatenate([hist, sim], axis=2)], axis=0)
        return torch.as_tensor(full, device=device).to(dtype)  # [N, S, T]

    def held(a: np.ndarray) -> Tensor:
        v = tracks(a).copy()
        v[:, c + 1 :] = v[:, c : c + 1]
        return torch.as_tensor(v, device=device).to(dtype)

    valid_log = np.asarray(scenario.valid, dtype=bool)[sim_idx]  # [S, T]
    valid_sim = valid_log.copy()
    valid_sim[:, c + 1 :] = True
    r = rollouts.num_rollouts
    valid = np.concatenate([valid_log[None], np.broadcast_to(valid_sim, (r, *valid_sim.shape))])
    eval_index = np.searchsorted(sim_idx, eval_agent_indices(scenario))  # sim_idx is sorted
    return Scenes(
        scenario_id=scenario.scenario_id,
        object_id=torch.as_tensor(scenario.object_id[sim_idx].astype(np.int64), device=device),
        object_type=torch.as_tensor(scenario.object_type[sim_idx].astype(np.int64), device=device),
        x=scenes(tracks(scenario.x), rollouts.x),
        y=scenes(tracks(scenario.y), rollouts.y),
        z=scenes(tracks(scenario.z), rollouts.z),
        heading=scenes(tracks(scenario.heading), rollouts.heading),
        length=held(scenario.length),
        width=held(scenario.width),
        height=held(scenario.height),
        valid=torch.as_tensor(valid, device=device),
        eval_index=torch.as_tensor(eval_index, dtype=torch.int64, device=device),
    )


__all__ = [
    "Scenes",
    "build_scenes",
    "check_rollouts",
    "check_scenario",
    "eval_agent_indices",
    "sim_agent_indices",
]
