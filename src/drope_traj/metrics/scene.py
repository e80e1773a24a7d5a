"""Log and sim scenes of one scenario as tensors, after checking the rollouts against it.

A *scene* holds 91 steps for every simulated object (valid at the current step): the logged
history, then either the logged future (the log scene) or one rollout (a sim scene). Scene 0 is
the log scene and scenes ``1..R`` are the rollouts, so one tensor ``[N = 1 + R, S, T]`` feeds
every feature at once (../shared/docs/wosac-metrics.md §1.3):

* invalid logged states keep their stored numbers (usually zeros);
* future box sizes are the logged step-10 sizes in every scene;
* sim scenes are valid at every future step; the log scene keeps logged validity.

``check_rollouts`` applies the official validator's rules plus the extra ones of
../shared/docs/womd-format.md §4.2 (scenario id, duplicates, finite values), raising
``ValueError`` that names the scenario, object, rollout and step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from drope_traj.womd.arrays import ScenarioArrays
from drope_traj.womd.rollouts import NUM_SIM_STEPS, ScenarioRolloutArrays

#: WOMD layout the metrics assume.
NUM_STEPS = 91
CURRENT_INDEX = 10
DT = 0.1


def sim_agent_indices(scenario: ScenarioArrays) -> np.ndarray:
    """Indices (track order) of the objects that must be simulated: valid at the current step."""
    return np.nonzero(scenario.valid[:, scenario.current_index])[0]


def eval_agent_indices(scenario: ScenarioArrays) -> np.ndarray:
    """Track indices of the scored objects: the SDC plus ``tracks_to_predict``, by ascending id."""
    idx = np.unique(np.r_[scenario.tracks_to_predict.astype(np.int64), scenario.sdc_index])
    return idx[np.argsort(scenario.object_id[idx], kind="stable")]


def check_scenario(scenario: ScenarioArrays) -> None:
    """The scenario must carry the logged future (91 steps, current index 10)."""
    sid = scenario.scenario_id
    if scenario.num_steps != NUM_STEPS or scenario.current_index != CURRENT_INDEX:
        raise ValueError(
            f"scenario {sid}: WOSAC metrics need {NUM_STEPS} logged steps with current index "
            f"{CURRENT_INDEX}, got {scenario.num_steps} steps, current index "
            f"{scenario.current_index} (test-split scenarios have no logged future)"
        )
    sim = set(sim_agent_indices(scenario).tolist())
    for i in eval_agent_indices(scenario):
        if int(i) not in sim:
            raise ValueError(
                f"scenario {sid}: evaluated object {int(scenario.object_id[i])} is not valid at "
                f"the current step, so it cannot be simulated"
            )


def check_rollouts(
    scenario: ScenarioArrays, rollouts: ScenarioRolloutArrays, num_rollouts: int | None = 32
) -> np.ndarray:
    """Validate rollouts against their scenario; return the rollout column of each sim agent.

    Args:
        scenario: the logged scenario.
        rollouts: its simulated futures.
        num_rollouts: required rollout count (32 officially); ``None`` accepts any count >= 1.

    Returns:
        ``[S]`` int64: for each sim agent (track order) its index on the rollouts' object axis.

    Raises:
        ValueError: wrong scenario id, rollout count, step count or shapes; missing, extra or
            duplicate objects; NaN or inf values. The message names what is wrong.
    """
    sid = scenario.scenario_id
    if rollouts.scenario_id != sid:
        raise ValueError(
            f"rollouts are for scenario {rollouts.scenario_id!r}, not for scenario {sid!r}"
        )
    ids = np.asarray(rollouts.object_id).astype(np.int64)
    if ids.ndim != 1:
        raise ValueError(f"scenario {sid}: rollouts.object_id must be 1-D, got shape {ids.shape}")
    r = rollouts.num_rollouts
    expected = (r, ids.shape[0], NUM_SIM_STEPS)
    for name in ("x", "y", "z", "heading"):
        shape = np.shape(getattr(rollouts, name))
        if len(shape) != 3 or shape[0] != r or shape[1] != ids.shape[0]:
            raise ValueError(
                f"scenario {sid}: rollouts.{name} must have shape [R, A, {NUM_SIM_STEPS}] = "
                f"{list(expected)}, got {list(shape)}"
            )
        if shape[2] != NUM_SIM_STEPS:
            raise ValueError(
                f"scenario {sid}: rollouts.{name} has {shape[2]} steps, expected {NUM_SIM_STEPS} "
                f"(steps 11..90)"
            )
    if num_rollouts is not None and r != num_rollouts:
        raise ValueError(
            f"scenario {sid}: incorrect number of rollouts (actual: {r}, expected: {num_rollouts})"
        )
    if r < 1:
        raise ValueError(f"scenario {sid}: rollouts hold no rollout")
    uniq, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        dup = uniq[counts > 1]
        raise ValueError(
            f"scenario {sid}: duplicate object ids {dup.tolist()}: object {int(dup[0])} is simulated "
            f"{int(counts[counts > 1][0])} times in every rollout (all {r} share the object axis)"
        )
    sim_idx = sim_agent_indices(scenario)
    sim_ids = scenario.object_id[sim_idx].astype(np.int64)
    extra = np.setdiff1d(ids, sim_ids)
    if extra.size:
        raise ValueError(
            f"scenario {sid}: objects {extra.tolist()} are not sim agents (not valid at step "
            f"{scenario.current_index})"
        )
    missing = np.setdiff1d(sim_ids, ids)
    if missing.size:
        raise ValueError(f"scenario {sid}: sim agents {missing.tolist()} are missing from the rollouts")
    for name in ("x", "y", "z", "heading"):
        values = np.asarray(getattr(rollouts, name))
        bad = ~np.isfinite(values)
        if bad.any():
            ri, ai, ti = (int(v[0]) for v in np.nonzero(bad))
            raise ValueError(
                f"scenario {sid}: non-finite rollouts.{name} ({values[ri, ai, ti]}) for object "
                f"{int(ids[ai])} in rollout {ri} at step {CURRENT_INDEX + 1 + ti} "
                f"({int(bad.sum())} such values)"
            )
    order = np.argsort(ids)
    return order[np.searchsorted(ids[order], sim_ids)]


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
        return self.valid[0, self.eval_index, CURRENT_INDEX + 1 :]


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
    c = CURRENT_INDEX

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
