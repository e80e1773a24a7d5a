"""``SceneBatch``: the padded, model-ready batch the DataModule yields.

Time axis: the 2 Hz token layout of :mod:`drope_traj.core.layout`: WOMD's 10 Hz indices
0, 5, ..., 90, so T = ``TOKEN_NUM_STEPS`` = 19 with the current step at ``TOKEN_CURRENT_STEP`` = 2
(3 history steps incl. current, 16 future steps = 8 s).

Positions are in a per-scene frame: the scenario frame translated by ``origin`` (the sdc's
position at the current step) so that float32 keeps millimetre precision. No rotation is
applied, so headings are the scenario's (wrapped to [-pi, pi)). Add ``origin`` back to get the
scenario frame (for metrics and submissions).

Shapes: B scenes, A agents (padded), T 2 Hz steps, M map tokens (padded), P points per token.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

from drope_traj.core.geometry import wrap_angle
from drope_traj.womd.arrays import ScenarioArrays


def rigid_motion(
    pos: torch.Tensor,
    heading: torch.Tensor,
    angle: torch.Tensor,
    shift: torch.Tensor,
    inverse: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Turn poses by ``angle [B]`` about the frame origin, then move them by ``shift [B, 2]``
    (``inverse``: undo that). Shapes: pos ``[B, ..., 2]``, heading ``[B, ...]``."""
    view = (-1,) + (1,) * (heading.dim() - 1)
    a = (-angle if inverse else angle).to(pos.dtype).reshape(view)  # [B, 1, ...]
    t = shift.to(pos.dtype).reshape(view + (2,))  # [B, 1, ..., 2]
    if inverse:
        pos = pos - t
    cos, sin = torch.cos(a), torch.sin(a)
    x, y = pos[..., 0], pos[..., 1]
    out = torch.stack((cos * x - sin * y, sin * x + cos * y), dim=-1)
    return (out if inverse else out + t), wrap_angle(heading + a)


@dataclass
class SceneBatch:
    # --- agents ---------------------------------------------------------------------------------
    agent_mask: torch.Tensor  # [B, A] bool, real (not padding) agent
    agent_id: torch.Tensor  # [B, A] int64, WOMD Track.id
    agent_type: torch.Tensor  # [B, A] int64, ObjectType (1 vehicle, 2 pedestrian, 3 cyclist)
    agent_size: torch.Tensor  # [B, A, 3] float, length / width / height at the current step
    # tokens: the labels' kinematic reconstruction (what the network reads, as in rollout)
    agent_pos: torch.Tensor  # [B, A, T, 2] float, scene frame (relative to origin)
    agent_heading: torch.Tensor  # [B, A, T] float, rad in [-pi, pi)
    agent_speed: torch.Tensor  # [B, A, T] float, m/s (signed along heading)
    agent_vel_local: torch.Tensor  # [B, A, T, 2] float, velocity in the agent's own frame
    # the log at 2 Hz (targets, minADE, lane offsets); equal to the tokens at the current step
    agent_log_pos: torch.Tensor  # [B, A, T, 2] float, scene frame
    agent_log_heading: torch.Tensor  # [B, A, T] float, rad in [-pi, pi)
    agent_log_speed: torch.Tensor  # [B, A, T] float, m/s (signed along heading)
    agent_valid: torch.Tensor  # [B, A, T] bool
    action: torch.Tensor  # [B, A, T] int64, action taken from step t to t+1; -1 = masked
    prev_action: torch.Tensor  # [B, A, T] int64, action from t-1 to t (feature); -1 = unknown
    agent_sim_mask: torch.Tensor  # [B, A] bool, must be simulated (WOSAC: valid at current)
    agent_eval_mask: torch.Tensor  # [B, A] bool, scored (sdc + tracks_to_predict)
    agent_z: torch.Tensor  # [B, A] float, centre z at the current step (submissions need z)
    sdc_index: torch.Tensor  # [B] int64, index of the sdc on the agent axis
    # --- map ------------------------------------------------------------------------------------
    map_mask: torch.Tensor  # [B, M] bool
    map_points: torch.Tensor  # [B, M, P, 2] float, points in the segment's own frame
    map_pos: torch.Tensor  # [B, M, 2] float, segment midpoint, scene frame
    map_heading: torch.Tensor  # [B, M] float
    map_kind: torch.Tensor  # [B, M] int64, MapKind
    map_subtype: torch.Tensor  # [B, M] int64
    map_light: torch.Tensor  # [B, M, T] int64, SignalState per 2 Hz step (0 = none / unknown)
    map_feature: torch.Tensor  # [B, M] int64, map feature (polyline) the token was cut from
    # --- provenance -----------------------------------------------------------------------------
    origin: torch.Tensor  # [B, 2] float64, scene-frame origin in scenario coordinates
    scenario_id: list[str]
    source: list[str]  # TFRecord path the scenario came from
    record_index: torch.Tensor  # [B] int64, record number in that file
    # --- evaluation payload ---------------------------------------------------------------------
    #: The logged 10 Hz scenario of each scene (scenario frame) that closed-loop scoring reads,
    #: rebuilt from the shard's ``log_*`` members; ``None`` when the loader skipped them (training).
    scenarios: list[ScenarioArrays] | None = None

    def to(self, device: torch.device | str) -> SceneBatch:
        """Move every tensor field to ``device`` (Lightning calls this via ``transfer_batch``)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to(device) if isinstance(v, torch.Tensor) else v
        return SceneBatch(**out)

    def pin_memory(self) -> SceneBatch:
        """Page-locked copy of every tensor field (called by the DataLoader's ``pin_memory``)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.pin_memory() if isinstance(v, torch.Tensor) else v
        return SceneBatch(**out)

    def moved(self, angle: torch.Tensor, shift: torch.Tensor) -> SceneBatch:
        """The same scenes in another frame: agents and map turned by ``angle [B]`` about the
        frame origin and moved by ``shift [B, 2]`` (traffic lights travel with their lanes).

        Quantities in an agent's or a segment's own frame (velocities, segment points) do not
        change. ``origin`` and ``scenarios`` are kept as they are: the moved batch is for asking
        whether a policy's rollouts depend on the frame, whose results are moved back
        (``RolloutResult.moved(..., inverse=True)``) before they are scored."""
        agent_pos, agent_heading = rigid_motion(self.agent_pos, self.agent_heading, angle, shift)
        log_pos, log_heading = rigid_motion(
            self.agent_log_pos, self.agent_log_heading, angle, shift
        )
        map_pos, map_heading = rigid_motion(self.map_pos, self.map_heading, angle, shift)
        return replace(
            self,
            agent_pos=agent_pos,
            agent_heading=agent_heading,
            agent_log_pos=log_pos,
            agent_log_heading=log_heading,
            map_pos=map_pos,
            map_heading=map_heading,
        )

    @property
    def batch_size(self) -> int:
        return int(self.agent_mask.shape[0])
