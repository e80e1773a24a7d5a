"""From batched rollouts to what metrics and submissions read.

``to_scenario_rollouts`` turns a :class:`~drope_traj.model.rollout.RolloutResult` (2 Hz, scene
frame, padded) into one :class:`~drope_traj.womd.rollouts.ScenarioRolloutArrays` per scene (the
80 WOSAC steps at 10 Hz, scenario frame, simulated agents only). ``load_scenarios`` re-reads the
logged scenarios of a batch from their source TFRecords (through ``source`` / ``record_index``),
because the realism metrics need the full 10 Hz log and map that the 2 Hz batch drops.

Shapes: B scenes, R rollouts, A agents, S 2 Hz steps.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np


from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.rollout import RolloutResult
from drope_traj.womd import ScenarioArrays, protos, scenario_to_arrays
from drope_traj.womd.rollouts import ScenarioRolloutArrays
from drope_traj.womd.tfrecord import iter_records_with_offsets


def to_scenario_rollouts(batch: SceneBatch, result: RolloutResult, space: ActionSpace) -> list[ScenarioRolloutArrays]:
    """One :class:`ScenarioRolloutArrays` per scene: 10 Hz, scenario frame, simulated agents.

    Positions get the scene's ``origin`` added back in float64; z stays at the current step's
    value (the policy is planar).
    """
    states = result.upsample_10hz(batch.agent_type, space).double().cpu()  # [B, R, A, 80, 4]
    origin = batch.origin.double().cpu()  # [B, 2]
    out = []
    for b in range(batch.batch_size):
        idx = result.sim_mask[b].nonzero().squeeze(-1).cpu()  # [A_sim]
        s = states[b][:, idx]  # [R, A_sim, 80, 4]
        z = batch.agent_z[b, idx.to(batch.agent_z.device)].double().cpu()[None, :, None].expand_as(s[..., 0])
        out.append(ScenarioRolloutArrays(
            scenario_id=batch.scenario_id[b],
            object_id=batch.agent_id[b, idx.to(batch.agent_id.device)].cpu().numpy().astype(np.int64),
            x=(s[..., 0] + origin[b, 0]).numpy().astype(np.float32),
            y=(s[..., 1] + origin[b, 1]).numpy().astype(np.float32),
            z=z.numpy().astype(np.float32),
            heading=s[..., 2].numpy().astype(np.float32),
        ))
    return out


def load_scenarios(batch: SceneBatch) -> list[ScenarioArrays]:
    """The logged scenarios of ``batch``, re-read from ``batch.source`` at ``batch.record_index``.

    Raises:
        ValueError: if a record is missing from its file or holds another scenario id.
    """
    wanted: dict[str, dict[int, int]] = defaultdict(dict)  # source -> record index -> batch row
    for b, (src, rec) in enumerate(zip(batch.source, batch.record_index.tolist())):
        wanted[src][int(rec)] = b
    found: dict[int, ScenarioArrays] = {}
    for src, rows in wanted.items():
        last = max(rows)
        for index, _, payload in iter_records_with_offsets(src):
            if index in rows:
                found[rows[index]] = scenario_to_arrays(protos.Scenario.FromString(payload))
            if index >= last:
                break
    out = []
    for b in range(batch.batch_size):
        if b not in found:
            raise ValueError(f"record {int(batch.record_index[b])} not found in {batch.source[b]}")
        if found[b].scenario_id != batch.scenario_id[b]:
            raise ValueError(f"record {int(batch.record_index[b])} of {batch.source[b]} holds scenario "
                             f"{found[b].scenario_id}, expected {batch.scenario_id[b]}")
        out.append(found[b])
    return out


__all__ = ["load_scenarios", "to_scenario_rollouts"]

