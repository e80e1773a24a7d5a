"""Which objects a WOSAC submission must simulate and score, and whether rollouts fit a scenario.

``check_rollouts`` applies the official validator's rules plus the extra ones of
../shared/docs/womd-format.md §4.2 (scenario id, duplicates, finite values), raising
``ValueError`` that names the scenario, object, rollout and step. It lives with the rollouts in
``womd/`` so that the submission writer and the metrics (``metrics/scene.py``) share it without
importing each other.
"""

from __future__ import annotations

import numpy as np

from drope_traj.core.layout import WOMD_CURRENT_INDEX, WOMD_NUM_FUTURE, WOMD_NUM_STEPS
from drope_traj.womd.arrays import ScenarioArrays
from drope_traj.womd.rollouts import ScenarioRolloutArrays


def sim_agent_indices(scenario: ScenarioArrays) -> np.ndarray:
    """Indices (track order) of the objects that must be simulated: valid at the current step."""
    return np.nonzero(scenario.valid[:, scenario.current_index])[0]


def eval_agent_indices(scenario: ScenarioArrays) -> np.ndarray:
    """Track indices of the scored objects: the SDC plus ``tracks_to_predict``, by ascending id."""
    idx = np.unique(np.r_[scenario.tracks_to_predict.astype(np.int64), scenario.sdc_index])
    return idx[np.argsort(scenario.object_id[idx], kind="stable")]


#: Logged state fields the metrics read; each must be finite wherever the state is valid.
LOGGED_STATE = ("x", "y", "z", "heading", "length", "width", "height")


def check_scenario(scenario: ScenarioArrays) -> None:
    """The scenario must carry the logged future (91 steps, current index 10) and a finite
    state wherever its log is valid (a NaN would be scored silently, naming nothing)."""
    sid = scenario.scenario_id
    if scenario.num_steps != WOMD_NUM_STEPS or scenario.current_index != WOMD_CURRENT_INDEX:
        raise ValueError(
            f"scenario {sid}: WOSAC metrics need {WOMD_NUM_STEPS} logged steps with current index "
            f"{WOMD_CURRENT_INDEX}, got {scenario.num_steps} steps, current index "
            f"{scenario.current_index} (test-split scenarios have no logged future)"
        )
    valid = np.asarray(scenario.valid, bool)
    for name in LOGGED_STATE:
        values = np.asarray(getattr(scenario, name))
        bad = valid & ~np.isfinite(values)
        if bad.any():
            a, t = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"scenario {sid}: logged {name} is {values[a, t]} at {int(bad.sum())} valid "
                f"state(s), first track {a} (id {int(scenario.object_id[a])}) step {t}; the "
                "scores would be NaN or wrong"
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
    expected = (r, ids.shape[0], WOMD_NUM_FUTURE)
    for name in ("x", "y", "z", "heading"):
        shape = np.shape(getattr(rollouts, name))
        if len(shape) != 3 or shape[0] != r or shape[1] != ids.shape[0]:
            raise ValueError(
                f"scenario {sid}: rollouts.{name} must have shape [R, A, {WOMD_NUM_FUTURE}] = "
                f"{list(expected)}, got {list(shape)}"
            )
        if shape[2] != WOMD_NUM_FUTURE:
            raise ValueError(
                f"scenario {sid}: rollouts.{name} has {shape[2]} steps, expected {WOMD_NUM_FUTURE} "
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
            f"scenario {sid}: duplicate object ids {dup.tolist()}: "
            f"object {int(dup[0])} is simulated "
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
        raise ValueError(
            f"scenario {sid}: sim agents {missing.tolist()} are missing from the rollouts"
        )
    for name in ("x", "y", "z", "heading"):
        values = np.asarray(getattr(rollouts, name))
        bad = ~np.isfinite(values)
        if bad.any():
            ri, ai, ti = (int(v[0]) for v in np.nonzero(bad))
            raise ValueError(
                f"scenario {sid}: non-finite rollouts.{name} ({values[ri, ai, ti]}) for object "
                f"{int(ids[ai])} in rollout {ri} at step {WOMD_CURRENT_INDEX + 1 + ti} "
                f"({int(bad.sum())} such values)"
            )
    order = np.argsort(ids)
    return order[np.searchsorted(ids[order], sim_ids)]
