"""The DRoPE-Traj network: pose-free tokens, pose-aware attention, logits over actions.

Each of the ``num_layers`` blocks runs, in order,

1. agent-agent self-attention among the agents of each step,
2. map-map self-attention among the map segments,
3. agent->map cross-attention from every agent token to the map,
4. causal temporal self-attention along each agent's own sequence,

each followed by a feed-forward sub-layer (pre-norm residuals). The three spatial attentions are
built from one ``attention`` partial (the config choice ``model/net/attention``), called as
``attention(dim=..., num_heads=...)``; poses ``(x, y, heading)`` go to it with every call. The
temporal attention encodes the step index with a 1-D rotary embedding and keeps a KV cache for
rollout (:mod:`drope_traj.nn.temporal`). An MLP head gives logits over the action vocabulary.

Each spatial relation may be limited to a radius in metres (``a2a_radius``, ``a2m_radius``,
``m2m_radius``): keys farther than that from the query are masked (:func:`within_radius`), once
per forward for all blocks. With every key in reach, an agent's few relevant map tokens are a small
share of a softmax over a whole scene, and the trained policy barely read its map and neighbours
(``results/learning_curve.md``).

The map does not change over a rollout (lights are the last observed ones), so its tokens, and
the agent->map keys and values projected from them, are computed once per scene
(:meth:`DRoPETraj.encode_map`) and reused at every rollout step.

What an attention variant derives from poses alone (RPE: the K nearest keys and their relative-pose
embedding) belongs to the relation, not to a layer, as in QCNet: it is computed once per forward
for each of the three relations, by its first block's layer (``encode_relation``), and handed to
the layers of every block, whose relation parameters are tied to the first's (``share_relation``).
The other variants relate nothing and are unaffected.

Every spatial attention is told which of its queries are real (``query_mask``): agent tokens
where the agent is valid, map tokens that are not padding. Nothing real reads a padded token (the
key masks hide them), so their outputs are zeroed, and RPE skips their edges altogether.

References:
    Zhao et al., "DRoPE: Directional Rotary Position Embedding for Efficient Agent Interaction
    Modeling", 2025. Zhou et al., "Query-Centric Trajectory Prediction" (QCNet), CVPR 2023, for the
    factorised agent / map / time attention.

Shapes: B scenes, A agents, T steps, M map tokens, C channels, V actions.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import torch
from einops import rearrange
from torch import nn

from drope_traj.core.layout import TOKEN_NUM_STEPS
from drope_traj.nn.attention.base import KeyValues, PoseAttention
from drope_traj.nn.encoders import AgentEncoder, AgentInputs, MapEncoder, MapInputs
from drope_traj.nn.layers import MLP, FeedForward, nonempty_key_mask
from drope_traj.nn.map_anchor import (
    NUM_LANE_ERROR_FEATURES,
    NUM_MAP_ANCHOR_FEATURES,
    MapPoints,
    map_anchor_features,
)
from drope_traj.nn.neighbour_anchor import NUM_NEIGHBOUR_FEATURES, neighbour_features
from drope_traj.nn.temporal import KVCache, TemporalAttention

log = logging.getLogger(__name__)

#: ``attention(dim=..., num_heads=...)`` -> a pose attention module (``drope_traj.nn.attention``).
AttentionFactory = Callable[..., nn.Module]
#: One block's agent->map context: the map's projected keys/values and its mask ``[B, M]``.
MapContext = tuple[KeyValues, torch.Tensor]


@dataclass
class EncodedMap:
    """What :meth:`DRoPETraj.encode_map` computes once per scene for every rollout step."""

    blocks: list[MapContext]  # one per block
    points: MapPoints | None = None  # scene-frame map points, for the map-anchor features


def agents_per_step(pose: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Agent-agent attention runs per step: ``pose [B, A, T, 3]`` -> ``[B*T, A, 3]`` and the
    key mask ``[B*T, A]`` of ``valid [B, A, T]``."""
    p = rearrange(pose, "b a t s -> (b t) a s")
    return p, nonempty_key_mask(rearrange(valid, "b a t -> (b t) a"))


def within_radius(
    pos_q: torch.Tensor, pos_kv: torch.Tensor, radius: float | None
) -> torch.Tensor | None:
    """Pairwise permission ``[B, Nq, Nk]`` (True = the key lies within ``radius`` metres of the
    query) of positions ``pos_q [B, Nq, 2]``, ``pos_kv [B, Nk, 2]``; None when ``radius`` is None.

    A distance limit is a function of relative positions only, so it keeps every variant's
    invariances; it is what QCNet's and SMART's radius graphs impose on their relations."""
    if radius is None:
        return None
    # ``not >`` rather than ``<=``: a NaN position keeps its keys, so bad input still shows up as
    # a non-finite loss instead of an empty (zeroed) attention row.
    return ~(torch.cdist(pos_q, pos_kv) > radius)


#: Pairwise permissions ``(agent-agent [B*T, A, A], agent->map [B', R*A*T, M])`` or None each.
PairMasks = tuple[torch.Tensor | None, torch.Tensor | None]


def fold_rollouts(x: torch.Tensor, num_scenes: int) -> torch.Tensor:
    """``[B*R, A, T, C] -> [B, R*A*T, C]``: the R rollouts of a scene share its map, so agent->map
    folds them into the query axis (queries are independent in cross-attention) instead of
    repeating the map R times."""
    r = x.shape[0] // num_scenes
    assert r * num_scenes == x.shape[0], (
        "agent batch must hold a whole number of rollouts per scene"
    )
    return rearrange(x, "(b r) a t c -> b (r a t) c", r=r)


@dataclass(frozen=True)
class RelationInputs:
    """What one spatial relation's attention takes besides its tokens: poses and masks, the same
    for :meth:`PoseAttention.encode_relation` and every layer's call."""

    pose_q: torch.Tensor  # [B, Nq, 3]
    pose_kv: torch.Tensor  # [B, Nk, 3], the keys' poses (KeyValues carry them too)
    key_padding_mask: torch.Tensor  # [B, Nk], True = a key some query may read
    attn_mask: torch.Tensor | None  # [B, Nq, Nk], True = may attend; None = every key
    query_mask: torch.Tensor  # [B, Nq], True = a real query

    def encode(self, attn: PoseAttention) -> object | None:
        """``attn``'s relation of these poses and masks, for every layer of the relation."""
        return attn.encode_relation(
            self.pose_q,
            self.pose_kv,
            key_padding_mask=self.key_padding_mask,
            attn_mask=self.attn_mask,
            query_mask=self.query_mask,
        )

    def attend(
        self,
        attn: PoseAttention,
        x_q: torch.Tensor,
        x_kv: torch.Tensor | KeyValues,
        relation: object | None,
    ) -> torch.Tensor:
        """``attn`` from ``x_q [B, Nq, C]`` to ``x_kv`` (``[B, Nk, C]`` or its KeyValues, whose
        poses are ``pose_kv``) with ``relation`` from :meth:`encode` (None: the layer relates the
        poses itself) -> ``[B, Nq, C]``."""
        return attn(
            x_q=x_q,
            x_kv=x_kv,
            pose_q=self.pose_q,
            pose_kv=self.pose_kv,
            key_padding_mask=self.key_padding_mask,
            causal=False,
            attn_mask=self.attn_mask,
            relation=relation,
            query_mask=self.query_mask,
        )


def map_map_inputs(
    pose: torch.Tensor, mask: torch.Tensor, pair_mask: torch.Tensor | None
) -> RelationInputs:
    """Map-map self-attention of ``pose [B, M, 3]``, ``mask [B, M]``, ``pair_mask [B, M, M]``."""
    readable = nonempty_key_mask(mask)  # [B, M]
    return RelationInputs(pose, pose, readable, pair_mask, readable)


def agent_agent_inputs(
    pose: torch.Tensor, valid: torch.Tensor, pair_mask: torch.Tensor | None
) -> RelationInputs:
    """Agent-agent self-attention per step of ``pose [B, A, T, 3]``, ``valid [B, A, T]``,
    ``pair_mask [B*T, A, A]``: queries and keys ``[B*T, A]``."""
    p, key_mask = agents_per_step(pose, valid)  # [B*T, A, 3], [B*T, A]
    return RelationInputs(p, p, key_mask, pair_mask, rearrange(valid, "b a t -> (b t) a"))


def agent_map_inputs(
    pose: torch.Tensor, valid: torch.Tensor, map_ctx: MapContext, pair_mask: torch.Tensor | None
) -> RelationInputs:
    """Agent->map cross-attention from ``pose [B, A, T, 3]``, ``valid [B, A, T]`` to one block's
    ``map_ctx`` (mask ``[B', M]``, ``B = B' * R``), ``pair_mask [B', R*A*T, M]``: queries
    ``[B', R*A*T]``."""
    map_kv, m_mask = map_ctx
    return RelationInputs(
        fold_rollouts(pose, m_mask.shape[0]),  # [B', R*A*T, 3]
        map_kv.pose,  # [B', M, 3]
        nonempty_key_mask(m_mask),  # [B', M]
        pair_mask,
        fold_rollouts(valid[..., None], m_mask.shape[0])[..., 0],  # [B', R*A*T]
    )


class Block(nn.Module):
    """One layer of factorised attention (agent-agent, map-map, agent->map, time)."""

    def __init__(
        self,
        attention: AttentionFactory,
        dim: int,
        num_heads: int,
        ff_mult: int,
        dropout: float,
        rope_base: float,
    ) -> None:
        super().__init__()
        self.map_norm, self.map_attn = nn.LayerNorm(dim), attention(dim=dim, num_heads=num_heads)
        self.map_ff = FeedForward(dim, ff_mult, dropout)
        self.a2a_norm, self.a2a_attn = nn.LayerNorm(dim), attention(dim=dim, num_heads=num_heads)
        self.a2a_ff = FeedForward(dim, ff_mult, dropout)
        self.a2m_norm, self.a2m_kv_norm = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.a2m_attn = attention(dim=dim, num_heads=num_heads)
        self.a2m_ff = FeedForward(dim, ff_mult, dropout)
        self.time_norm = nn.LayerNorm(dim)
        self.time_attn = TemporalAttention(dim, num_heads, rope_base, dropout)
        self.time_ff = FeedForward(dim, ff_mult, dropout)

    def share_relations(self, first: Block) -> None:
        """Tie this block's relation parameters to ``first``'s (one relation encoder each)."""
        for attn, owner in zip(self.spatial_attentions(), first.spatial_attentions(), strict=True):
            attn.share_relation(owner)

    def spatial_attentions(self) -> tuple[nn.Module, nn.Module, nn.Module]:
        """The map-map, agent-agent and agent->map attention layers."""
        return self.map_attn, self.a2a_attn, self.a2m_attn

    def map_relation(
        self, pose: torch.Tensor, mask: torch.Tensor, pair_mask: torch.Tensor | None = None
    ) -> object | None:
        """Map-map relation, shared by every block. Shapes: pose ``[B, M, 3]``, mask ``[B, M]``,
        pair_mask ``[B, M, M]`` (True = may attend) or None."""
        return map_map_inputs(pose, mask, pair_mask).encode(self.map_attn)

    def forward_map(
        self,
        m: torch.Tensor,
        pose: torch.Tensor,
        mask: torch.Tensor,
        relation: object | None = None,
        pair_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Map-map self-attention. Shapes: m ``[B, M, C]``, pose ``[B, M, 3]``, mask ``[B, M]``,
        pair_mask ``[B, M, M]`` or None."""
        h = self.map_norm(m)  # [B, M, C]
        m = m + map_map_inputs(pose, mask, pair_mask).attend(self.map_attn, h, h, relation)
        return self.map_ff(m)  # [B, M, C]

    def project_map(self, m: torch.Tensor, pose: torch.Tensor) -> KeyValues:
        """Agent->map keys/values of this block's map tokens ``m [B, M, C]``, ``pose [B, M, 3]``."""
        return self.a2m_attn.project_kv(self.a2m_kv_norm(m), pose)  # k, v: [B, H, M, D]

    def agent_relations(
        self,
        pose: torch.Tensor,
        valid: torch.Tensor,
        map_ctx: MapContext,
        pair_masks: PairMasks = (None, None),
    ) -> tuple[object | None, object | None]:
        """Agent-agent and agent->map relations, shared by every block (shapes as
        :meth:`forward_agents`)."""
        a2a = agent_agent_inputs(pose, valid, pair_masks[0]).encode(self.a2a_attn)
        a2m = agent_map_inputs(pose, valid, map_ctx, pair_masks[1]).encode(self.a2m_attn)
        return a2a, a2m

    def forward_agents(
        self,
        x: torch.Tensor,
        pose: torch.Tensor,
        valid: torch.Tensor,
        map_ctx: MapContext,
        cache: KVCache | None,
        relations: tuple[object | None, object | None] = (None, None),
        pair_masks: PairMasks = (None, None),
    ) -> torch.Tensor:
        """Agent sub-layers. Shapes: x ``[B, A, T, C]``, pose ``[B, A, T, 3]``, valid ``[B, A, T]``;
        ``map_ctx`` = this block's map keys/values ``[B', H, M, D]`` (from :meth:`project_map`)
        and mask ``[B', M]``, where ``B = B' * R`` holds R rollouts of each scene in a row;
        ``relations`` from :meth:`agent_relations` (None: each layer relates its own poses);
        ``pair_masks`` from :meth:`DRoPETraj.agent_pair_masks` (None: every key)."""
        b, a, t, _ = x.shape
        h = rearrange(self.a2a_norm(x), "b a t c -> (b t) a c")
        a2a = agent_agent_inputs(pose, valid, pair_masks[0])  # queries [B*T, A]
        y = a2a.attend(self.a2a_attn, h, h, relations[0])
        x = self.a2a_ff(x + rearrange(y, "(b t) a c -> b a t c", b=b))  # [B, A, T, C]

        map_kv, m_mask = map_ctx
        r = b // m_mask.shape[0]
        h = fold_rollouts(self.a2m_norm(x), m_mask.shape[0])
        a2m = agent_map_inputs(pose, valid, map_ctx, pair_masks[1])  # queries [B', R*A*T]
        y = a2m.attend(self.a2m_attn, h, map_kv, relations[1])
        x = self.a2m_ff(x + rearrange(y, "b (r a t) c -> (b r) a t c", r=r, a=a))  # [B, A, T, C]

        h = rearrange(self.time_norm(x), "b a t c -> (b a) t c")
        y = self.time_attn(h, rearrange(valid, "b a t -> (b a) t"), cache)  # [B * A, T, C]
        return self.time_ff(x + rearrange(y, "(b a) t c -> b a t c", b=b))  # [B, A, T, C]


class DRoPETraj(nn.Module):
    """Next-action model over agent tokens, map tokens and time.

    Args:
        attention: partial building every spatial attention layer (``model/net/attention``).
        num_actions: size V of the action vocabulary (from the kinematic action space).
        dim: token channels C (paper: 64).
        num_heads: attention heads H.
        num_layers: number of :class:`Block` s.
        ff_mult: feed-forward width as a multiple of ``dim``.
        dropout: dropout in feed-forward and temporal attention.
        max_steps: longest token sequence per agent (sizes the rollout KV cache).
        temporal_rope_base: wavelength scale of the temporal rotary encoding.
        num_agent_types: ObjectType vocabulary size.
        num_map_kinds: MapKind vocabulary size.
        num_map_subtypes: subtypes per map kind.
        num_light_states: SignalState vocabulary size.
        a2a_radius: agents attend to agents within this many metres at the same step
            (None: to all, as the paper's attention is written). The defaults here and below
            are ``conf/model/default.yaml``'s (tests/test_configs.py compares them).
        a2m_radius: agents attend to map tokens within this many metres (None: to all).
        m2m_radius: map tokens attend to map tokens within this many metres (None: to all).
        map_anchor: add to every agent token where its nearest lane and road edge lie in its own
            frame (:mod:`drope_traj.nn.map_anchor`; False: the map reaches agents only through
            agent->map attention, as in the paper).
        prev_action_dropout: in training, the share of agent tokens whose previous action is
            hidden (:class:`~drope_traj.nn.encoders.AgentEncoder`; 0: none, as in the paper).
        neighbour_anchor: add to every agent token where its leader and its nearest neighbour
            lie in its own frame and how fast they close (:mod:`drope_traj.nn.neighbour_anchor`;
            False: other agents reach it only through attention, as in the paper).
        lane_error: with ``map_anchor``, also add the agent's lateral offset from its lane and
            its heading error against it at lane-keeping scale (centimetres and degrees count;
            :mod:`drope_traj.nn.map_anchor`).
    """

    def __init__(
        self,
        attention: AttentionFactory,
        num_actions: int,
        dim: int = 64,
        num_heads: int = 4,
        num_layers: int = 4,
        ff_mult: int = 4,
        dropout: float = 0.0,
        max_steps: int = TOKEN_NUM_STEPS - 1,
        temporal_rope_base: float = 100.0,
        num_agent_types: int = 5,
        num_map_kinds: int = 8,
        num_map_subtypes: int = 16,
        num_light_states: int = 9,
        a2a_radius: float | None = 50.0,
        a2m_radius: float | None = 30.0,
        m2m_radius: float | None = 50.0,
        map_anchor: bool = True,
        prev_action_dropout: float = 0.0,
        neighbour_anchor: bool = False,
        lane_error: bool = False,
    ) -> None:
        super().__init__()
        if lane_error and not map_anchor:
            raise ValueError(
                "lane_error=True needs map_anchor=True (it measures the anchor's lane)"
            )
        for name, radius in (("a2a", a2a_radius), ("a2m", a2m_radius), ("m2m", m2m_radius)):
            if radius is not None and not radius > 0:
                raise ValueError(f"Expected {name}_radius > 0 or None, but got {radius}")
        self.a2a_radius, self.a2m_radius, self.m2m_radius = (
            None if r is None else float(r) for r in (a2a_radius, a2m_radius, m2m_radius)
        )
        if num_actions < 1:
            raise ValueError(f"Expected num_actions >= 1, but got {num_actions}")
        self.num_actions, self.num_heads, self.max_steps = num_actions, num_heads, max_steps
        self.map_anchor, self.neighbour_anchor = bool(map_anchor), bool(neighbour_anchor)
        self.lane_error = bool(lane_error)
        self.agent_encoder = AgentEncoder(
            dim,
            num_actions,
            num_agent_types,
            (NUM_MAP_ANCHOR_FEATURES + NUM_LANE_ERROR_FEATURES * self.lane_error)
            if map_anchor
            else 0,
            prev_action_dropout,
            NUM_NEIGHBOUR_FEATURES if neighbour_anchor else 0,
        )
        self.map_encoder = MapEncoder(dim, num_map_kinds, num_map_subtypes, num_light_states)
        self.blocks = nn.ModuleList(
            Block(attention, dim, num_heads, ff_mult, dropout, temporal_rope_base)
            for _ in range(num_layers)
        )
        for block in self.blocks[1:]:
            block.share_relations(self.blocks[0])
        self.head = nn.Sequential(nn.LayerNorm(dim), MLP(dim, dim, num_actions))
        log.info(
            "DRoPETraj: %d layers, dim %d, %s trainable parameters",
            num_layers,
            dim,
            f"{self.num_parameters:,}",
        )

    @property
    def anchors(self) -> dict[str, bool]:
        """Which anchor features the network adds (``map_anchor``, ``neighbour_anchor``,
        ``lane_error``): checkpoints record them, so that a mismatch names its cause, not
        missing weights or a wrong input width."""
        return {
            "map_anchor": self.map_anchor,
            "neighbour_anchor": self.neighbour_anchor,
            "lane_error": self.lane_error,
        }

    @property
    def attention_radii(self) -> dict[str, float | None]:
        """The radius settings (``a2a_radius`` ...): they change what the network computes but
        live in no weight, so checkpoints record them beside the state dict."""
        return {
            "a2a_radius": self.a2a_radius,
            "a2m_radius": self.a2m_radius,
            "m2m_radius": self.m2m_radius,
        }

    @property
    def num_parameters(self) -> int:
        """Trainable parameter count."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def encode_map(self, map_inputs: MapInputs) -> EncodedMap:
        """Each block's agent->map keys and values, from its map tokens after map-map attention.

        Computed once per scene: a rollout reuses them at every step, so a rollout step projects
        and rotates no map key.

        Returns:
            one ``(KeyValues with k, v [B, H, M, D] and pose [B, M, 3], mask [B, M])`` per block,
            and the map points in the scene frame when the network adds map-anchor features.
        """
        m, pose, mask = self.map_encoder(map_inputs), map_inputs.pose, map_inputs.mask  # [B, M, C]
        pair_mask = within_radius(map_inputs.pos, map_inputs.pos, self.m2m_radius)  # [B, M, M]
        relation = self.blocks[0].map_relation(pose, mask, pair_mask)
        out = []
        for block in self.blocks:
            m = block.forward_map(m, pose, mask, relation, pair_mask)
            out.append((block.project_map(m, pose), mask))
        points = MapPoints.from_map_inputs(map_inputs) if self.map_anchor else None
        return EncodedMap(out, points)

    def decode(
        self,
        agents: AgentInputs,
        map_ctx: EncodedMap,
        caches: list[KVCache] | None = None,
        select: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Action logits for agent tokens, given the encoded map.

        Args:
            agents: inputs over T steps; with ``caches`` they continue the cached steps.
            map_ctx: output of :meth:`encode_map`, for the B scenes or for B / R of them when the
                batch holds R rollouts of each scene in a row (the map is then shared).
            caches: one :class:`KVCache` per block (rollout), extended in place; None = the
                sequence starts at step 0 and nothing is kept.
            select: bool ``[B, A, T]``: return only these tokens' logits. The head is as wide as
                the vocabulary (~1 000 actions) and 30-40 % of a training batch's tokens are
                padding or unlabelled, so the loss asks for the labelled ones only.

        Returns:
            ``[B, A, T, V]`` logits of the action from each step to the next; ``[N, V]`` for the
            ``N`` selected tokens (in ``x[select]`` order) with ``select``.
        """
        anchor = None if map_ctx.points is None else self.anchor_features(agents, map_ctx.points)
        neighbours = (
            neighbour_features(agents.pos, agents.heading, agents.speed, agents.size, agents.valid)
            if self.neighbour_anchor
            else None
        )
        x, pose, valid = self.agent_encoder(agents, anchor, neighbours), agents.pose, agents.valid
        ctx = map_ctx.blocks
        pair_masks = self.agent_pair_masks(agents.pos, ctx[0])
        relations = self.blocks[0].agent_relations(pose, valid, ctx[0], pair_masks)
        for i, block in enumerate(self.blocks):
            cache = None if caches is None else caches[i]
            x = block.forward_agents(x, pose, valid, ctx[i], cache, relations, pair_masks)
        if select is not None:
            x = x[select]  # [N, C]
        return self.head(x)  # [B, A, T, V] or [N, V]

    def anchor_features(self, agents: AgentInputs, points: MapPoints) -> torch.Tensor:
        """Map-anchor features ``[B, A, T, F]`` of every agent step (R rollouts per scene share
        its map points, as in agent->map attention)."""
        b, a = agents.pos.shape[:2]
        pos = fold_rollouts(agents.pos, points.centre.shape[0])  # [B', R*A*T, 2]
        heading = fold_rollouts(agents.heading[..., None], points.centre.shape[0])[..., 0]
        feats = map_anchor_features(
            pos, heading, points, lane_error=self.lane_error
        )  # [B', R*A*T, F]
        return rearrange(feats, "b (r a t) f -> (b r) a t f", r=b // points.centre.shape[0], a=a)

    def agent_pair_masks(self, pos: torch.Tensor, map_ctx: MapContext) -> PairMasks:
        """The radius limits of agent-agent (per step) and agent->map attention, shared by every
        block. Shapes: pos ``[B, A, T, 2]``; returns ``[B*T, A, A]`` and ``[B', R*A*T, M]``."""
        p = rearrange(pos, "b a t s -> (b t) a s")  # [B*T, A, 2]
        a2a = within_radius(p, p, self.a2a_radius)
        map_kv, m_mask = map_ctx
        p_q = fold_rollouts(pos, m_mask.shape[0])  # [B', R*A*T, 2]
        a2m = within_radius(p_q, map_kv.pose[..., :2], self.a2m_radius)
        return a2a, a2m

    def forward(
        self, agents: AgentInputs, map_inputs: MapInputs, select: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Teacher-forced logits ``[B, A, T, V]`` for a whole sequence (``[N, V]`` of the
        ``select``-ed tokens, see :meth:`decode`)."""
        return self.decode(agents, self.encode_map(map_inputs), select=select)

    def empty_caches(self) -> list[KVCache]:
        """Fresh temporal KV caches, one per block, for sequences of up to ``max_steps``."""
        return [KVCache(self.max_steps) for _ in self.blocks]
