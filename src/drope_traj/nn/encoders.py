"""Token encoders of DRoPE-Traj: pose-free agent tokens and map-segment tokens.

Neither encoder sees an absolute position or heading: agent tokens are built from type, box size,
speed, velocity in the agent's own frame and the previous action; map tokens from the segment's
points in the segment's own frame, its kind / subtype and its traffic-light state. Pose enters the
network only through the attention variant (rotations of queries and keys, or RPE), which is what
makes head-by-head DRoPE invariant to where the scene sits and how it is turned.

Shapes: B scenes, A agents, T steps, M map tokens, P points per token, C channels.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import TypeVar

import torch
from torch import nn

from drope_traj.nn.layers import MLP

_Inputs = TypeVar("_Inputs", bound="PosedInputs")


class PosedInputs:
    """What agent and map inputs share: tensors with scenes along dim 0 and a ``pos`` / ``heading``.

    Mixed into the dataclasses below (it adds no fields).
    """

    pos: torch.Tensor  # [B, ..., 2] float, scene frame
    heading: torch.Tensor  # [B, ...] float

    @property
    def pose(self) -> torch.Tensor:
        """``[B, ..., 3]`` (x, y, heading), what the attention variants rotate by."""
        return torch.cat((self.pos, self.heading[..., None]), dim=-1)

    def repeat_interleave(self: _Inputs, r: int) -> _Inputs:
        """Each scene ``r`` times in a row along B (``[B, ...] -> [B * r, ...]``), for rollouts."""
        return replace(
            self,
            **{f.name: getattr(self, f.name).repeat_interleave(r, dim=0) for f in fields(self)},
        )


@dataclass
class AgentInputs(PosedInputs):
    """What the network reads about agents over a window of steps (ground truth or simulated)."""

    agent_type: torch.Tensor  # [B, A] int64
    size: torch.Tensor  # [B, A, 3] float, length / width / height
    speed: torch.Tensor  # [B, A, T] float, m/s
    vel_local: torch.Tensor  # [B, A, T, 2] float, velocity in the agent's own frame
    prev_action: torch.Tensor  # [B, A, T] int64, -1 = unknown
    pos: torch.Tensor  # [B, A, T, 2] float, scene frame
    heading: torch.Tensor  # [B, A, T] float
    valid: torch.Tensor  # [B, A, T] bool

    #: The fields with a step axis (T); ``agent_type`` and ``size`` hold for the whole window.
    STEP_FIELDS = ("speed", "vel_local", "prev_action", "pos", "heading", "valid")

    def steps(self, t0: int, t1: int) -> AgentInputs:
        """The inputs of steps ``[t0, t1)`` (what one cached decoding call reads)."""
        return replace(self, **{f: getattr(self, f)[:, :, t0:t1] for f in self.STEP_FIELDS})


@dataclass
class MapInputs(PosedInputs):
    """Map segments: static geometry plus the traffic-light state last observed (built from a batch
    by ``drope_traj.model.inputs.map_inputs``)."""

    points: torch.Tensor  # [B, M, P, 2] float, segment's own frame
    kind: torch.Tensor  # [B, M] int64, MapKind (embedded as a category)
    is_lane: torch.Tensor  # [B, M] bool, a lane centre line (the map anchor's candidates)
    is_edge: torch.Tensor  # [B, M] bool, a road edge (the map anchor's off-road distance)
    subtype: torch.Tensor  # [B, M] int64
    light: torch.Tensor  # [B, M] int64, SignalState
    pos: torch.Tensor  # [B, M, 2] float
    heading: torch.Tensor  # [B, M] float
    mask: torch.Tensor  # [B, M] bool


class AgentEncoder(nn.Module):
    """Agent token from pose-free attributes: ``[B, A, T, ...] -> [B, A, T, C]``.

    Args:
        dim: token channels C.
        num_actions: size of the action vocabulary (previous-action embedding; -1 = unknown).
        num_agent_types: size of the ObjectType vocabulary.
        num_map_features: channels of the per-step map-anchor features added to the token
            (:mod:`drope_traj.nn.map_anchor`; 0: none).
        prev_action_dropout: in training, the share of tokens whose previous action is replaced
            by "unknown", so that the policy must read its state from pose and motion instead of
            copying the last action (it copies it closely: results/learning_curve.md).
        num_neighbour_features: channels of the per-step leader / nearest-agent features added
            to the token (:mod:`drope_traj.nn.neighbour_anchor`; 0: none).
    """

    #: Rough unit scales (speed, vx, vy in m/s; length, width, height in m) so that the first
    #: linear layer starts well conditioned.
    FEATURE_SCALE = (10.0, 10.0, 2.0, 5.0, 2.0, 2.0)

    def __init__(
        self,
        dim: int,
        num_actions: int,
        num_agent_types: int = 5,
        num_map_features: int = 0,
        prev_action_dropout: float = 0.0,
        num_neighbour_features: int = 0,
    ) -> None:
        super().__init__()
        if not 0.0 <= prev_action_dropout < 1.0:
            raise ValueError(f"prev_action_dropout must be in [0, 1), got {prev_action_dropout}")
        self.prev_action_dropout = prev_action_dropout
        self.register_buffer("scale", torch.tensor(self.FEATURE_SCALE), persistent=False)
        self.motion = MLP(len(self.FEATURE_SCALE), dim, dim)
        self.type_emb = nn.Embedding(num_agent_types, dim)
        self.action_emb = nn.Embedding(num_actions + 1, dim)
        self.anchor = MLP(num_map_features, dim, dim) if num_map_features else None
        self.neighbours = MLP(num_neighbour_features, dim, dim) if num_neighbour_features else None
        self.out = MLP(dim, dim, dim)

    def forward(
        self,
        agents: AgentInputs,
        map_features: torch.Tensor | None = None,
        neighbour_features: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Shapes: ``map_features [B, A, T, F]`` (with ``num_map_features``),
        ``neighbour_features [B, A, T, F']`` (with ``num_neighbour_features``); returns
        ``[B, A, T, C]``."""
        t = agents.speed.shape[-1]
        size = agents.size[:, :, None, :].expand(-1, -1, t, -1)  # [B, A, T, 3]
        feats = torch.cat((agents.speed[..., None], agents.vel_local, size), dim=-1)  # [B, A, T, 6]
        x = self.motion(feats / self.scale)  # [B, A, T, C]
        prev = agents.prev_action  # [B, A, T]
        if self.training and self.prev_action_dropout > 0.0:
            drop = torch.rand(prev.shape, device=prev.device) < self.prev_action_dropout
            prev = prev.masked_fill(drop, -1)
        x = x + self.type_emb(agents.agent_type)[:, :, None] + self.action_emb(prev + 1)
        if self.anchor is not None:
            if map_features is None:
                raise ValueError("this AgentEncoder adds map features: pass map_features")
            x = x + self.anchor(map_features)
        if self.neighbours is not None:
            if neighbour_features is None:
                raise ValueError("this AgentEncoder adds neighbour features: pass them")
            x = x + self.neighbours(neighbour_features)
        return self.out(x)  # [B, A, T, C]


class MapEncoder(nn.Module):
    """PointNet-style segment encoder: shared point MLP, max-pool, then kind / light embeddings.

    Args:
        dim: token channels C.
        num_map_kinds: size of the MapKind vocabulary.
        num_map_subtypes: subtypes per kind (lane / road-line / road-edge types); the embedding
            is over (kind, subtype) pairs because a subtype's meaning depends on the kind.
        num_light_states: size of the SignalState vocabulary.
        point_scale: metres per unit of the point coordinates fed to the MLP.
    """

    def __init__(
        self,
        dim: int,
        num_map_kinds: int = 8,
        num_map_subtypes: int = 16,
        num_light_states: int = 9,
        point_scale: float = 10.0,
    ) -> None:
        super().__init__()
        self.num_map_subtypes, self.point_scale = num_map_subtypes, point_scale
        self.point_mlp = MLP(4, dim, dim)
        self.kind_emb = nn.Embedding(num_map_kinds * num_map_subtypes, dim)
        self.light_emb = nn.Embedding(num_light_states, dim)
        self.out = MLP(dim, dim, dim)

    def forward(self, map_inputs: MapInputs) -> torch.Tensor:
        """Shapes: returns ``[B, M, C]``."""
        pts = map_inputs.points / self.point_scale  # [B, M, P, 2]
        step = torch.diff(pts, dim=2, append=pts[:, :, -1:])  # [B, M, P, 2], last point: 0
        x = self.point_mlp(torch.cat((pts, step), dim=-1)).amax(dim=2)  # [B, M, C]
        kind = map_inputs.kind * self.num_map_subtypes + map_inputs.subtype  # [B, M]
        return self.out(x + self.kind_emb(kind) + self.light_emb(map_inputs.light))  # [B, M, C]
