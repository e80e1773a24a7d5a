"""From batched rollouts to what metrics and submissions read.

``to_scenario_rollouts`` turns a :class:`~drope_traj.model.rollout.RolloutResult` (2 Hz, scene
frame, padded) into one :class:`~drope_traj.womd.rollouts.ScenarioRolloutArrays` per scene (the
80 WOSAC steps at 10 Hz, scenario frame, simulated agents only). ``logged_scenarios`` returns
the logged scenarios of a batch (the full 10 Hz log and map the realism metrics need, which the
2 Hz batch drops), rebuilt from the shards' log payload: no raw TFRecord is read (unlike
``womd.load_scenarios``, which reads TFRecord files).

Shapes: B scenes, R rollouts, A agents, S 2 Hz steps.
"""

from __future__ import annotations

import numpy as np

from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.rollout import RolloutResult
from drope_traj.womd.arrays import ScenarioArrays
from drope_traj.womd.rollouts import ScenarioRolloutArrays


def to_scenario_rollouts(
    batch: SceneBatch, result: RolloutResult, space: ActionSpace
) -> list[ScenarioRolloutArrays]:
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
        z = (
            batch.agent_z[b, idx.to(batch.agent_z.device)]
            .double()
            .cpu()[None, :, None]
            .expand_as(s[..., 0])
        )
        out.append(
            ScenarioRolloutArrays(
                scenario_id=batch.scenario_id[b],
                object_id=batch.agent_id[b, idx.to(batch.agent_id.device)]
                .cpu()
                .numpy()
                .astype(np.int64),
                x=(s[..., 0] + origin[b, 0]).numpy().astype(np.float32),
                y=(s[..., 1] + origin[b, 1]).numpy().astype(np.float32),
                z=z.numpy().astype(np.float32),
                heading=s[..., 2].numpy().astype(np.float32),
            )
        )
    return out


def logged_scenarios(batch: SceneBatch) -> list[ScenarioArrays]:
    """The logged scenarios of ``batch``: ``batch.scenarios``, rebuilt from the shards' log payload.

    No raw input file is read (the shards carry what closed-loop scoring needs).

    Raises:
        ValueError: if the batch was loaded without the log payload
            (``SceneStream(groups=("model",))``) or a scenario does not belong to its scene.
    """
    if batch.scenarios is None:
        raise ValueError(
            "this batch carries no logged scenarios: load it with the shard member group 'log' "
            "(SceneStream(..., groups=('model', 'log')), as the val / test loaders do)"
        )
    if len(batch.scenarios) != batch.batch_size:
        raise ValueError(
            f"batch of {batch.batch_size} scenes carries {len(batch.scenarios)} logged scenarios"
        )
    for b, sc in enumerate(batch.scenarios):
        if sc.scenario_id != batch.scenario_id[b]:
            raise ValueError(
                f"scene {b} ({batch.scenario_id[b]}) carries the log of scenario {sc.scenario_id}"
            )
    return list(batch.scenarios)


__all__ = ["logged_scenarios", "to_scenario_rollouts"]
