"""Closed-loop rollout: the policy drives every simulated agent for 16 steps at 2 Hz.

From the logged history (steps 0..2), the network gives each agent a distribution over the next
action; one action per agent is drawn, the kinematic model turns it into the next state, and the
new state becomes the next token. ``R`` rollouts of a scene run side by side on the batch axis
(scene ``b``, rollout ``r`` sits at row ``b * R + r``), so 32 WOSAC rollouts are one batched loop.

With ``use_cache`` the temporal attention keeps its keys and values (:class:`~drope_traj.nn.
temporal.KVCache`): each step feeds one new token per agent. Without it the whole sequence is
re-run every step. The two give the same actions for the same generator (tested), the cache is
only faster (``drope-bench rollout``). The map is encoded once per scene and shared by all
rollouts and steps.

Shapes: B scenes, R rollouts, A agents, S simulated steps (16), V actions.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_FUTURE
from drope_traj.data.batch import SceneBatch, rigid_motion
from drope_traj.kinematics import ActionSpace
from drope_traj.model.inputs import agent_inputs, map_inputs
from drope_traj.model.sampling import Sampler
from drope_traj.nn.encoders import AgentInputs
from drope_traj.nn.network import DRoPETraj


@dataclass
class RolloutResult:
    """Simulated futures of a batch of scenes, in the batch's scene frame."""

    state0: torch.Tensor  # [B, A, 4] (x, y, heading, speed) at the current step
    state: torch.Tensor  # [B, R, A, S, 4] states after each of the S actions
    action: torch.Tensor  # [B, R, A, S] int64, -1 for agents that are not simulated
    sim_mask: torch.Tensor  # [B, A] bool, simulated agents

    @property
    def pos(self) -> torch.Tensor:
        """``[B, R, A, S, 2]`` positions at the 2 Hz future steps."""
        return self.state[..., :2]

    def moved(
        self, angle: torch.Tensor, shift: torch.Tensor, inverse: bool = False
    ) -> RolloutResult:
        """Every state in the frame of :meth:`SceneBatch.moved` (``inverse``: back from it)."""

        def move(state: torch.Tensor) -> torch.Tensor:  # [B, ..., 4]
            pos, heading = rigid_motion(state[..., :2], state[..., 2], angle, shift, inverse)
            return torch.cat((pos, heading[..., None], state[..., 3:]), dim=-1)

        return RolloutResult(move(self.state0), move(self.state), self.action, self.sim_mask)

    def upsample_10hz(self, agent_type: torch.Tensor, space: ActionSpace) -> torch.Tensor:
        """The 80 WOSAC states ``[B, R, A, 5 * S, 4]``: each action held for its 0.5 s."""
        r = self.state.shape[1]
        state0 = self.state0[:, None].expand(-1, r, -1, -1)  # [B, R, A, 4]
        types = agent_type[:, None].expand(-1, r, -1)  # [B, R, A]
        return space.upsample(state0, self.action, types)


def logged_states(batch: SceneBatch) -> torch.Tensor:
    """``[B, A, T, 4]`` logged (x, y, heading, speed) at every token step (the targets)."""
    return torch.cat(
        (batch.agent_log_pos, batch.agent_log_heading[..., None], batch.agent_log_speed[..., None]),
        dim=-1,
    )


def token_states(batch: SceneBatch) -> torch.Tensor:
    """``[B, A, T, 4]`` (x, y, heading, speed) of the tokens: the labels' reconstruction."""
    return torch.cat(
        (batch.agent_pos, batch.agent_heading[..., None], batch.agent_speed[..., None]), dim=-1
    )


def current_state(batch: SceneBatch) -> torch.Tensor:
    """``[B, A, 4]`` (x, y, heading, speed) at the current step, where the rollout starts: the
    token state, which preprocessing resets to the log there."""
    return token_states(batch)[:, :, TOKEN_CURRENT_STEP]


def state_tokens(
    state: torch.Tensor, action: torch.Tensor, agents: AgentInputs, valid: torch.Tensor
) -> AgentInputs:
    """Agent inputs of one new step from kinematic states.

    The kinematic model has no side slip, so the velocity in the agent's own frame is
    ``(speed, 0)``.

    Shapes: state ``[N, A, 4]``, action ``[N, A]``, valid ``[N, A]`` -> inputs with T = 1.
    """
    speed = state[..., 3:4]  # [N, A, 1]
    return AgentInputs(
        agent_type=agents.agent_type,
        size=agents.size,
        speed=speed,
        vel_local=torch.stack((speed, torch.zeros_like(speed)), dim=-1),  # [N, A, 1, 2]
        prev_action=action[..., None],
        pos=state[:, :, None, :2],
        heading=state[:, :, None, 2],
        valid=valid[..., None],
    )


def _cat_steps(a: AgentInputs, b: AgentInputs) -> AgentInputs:
    """Append the steps of ``b`` to ``a`` (static fields from ``a``)."""
    return replace(
        a, **{f: torch.cat((getattr(a, f), getattr(b, f)), 2) for f in AgentInputs.STEP_FIELDS}
    )


@torch.no_grad()
def rollout(
    net: DRoPETraj,
    batch: SceneBatch,
    space: ActionSpace,
    sampler: Sampler,
    num_rollouts: int,
    generator: torch.Generator | None = None,
    use_cache: bool = True,
    num_steps: int = TOKEN_NUM_FUTURE,
) -> RolloutResult:
    """Simulate ``num_rollouts`` futures of every scene in ``batch``.

    Args:
        net: the policy (put it in eval mode first; dropout would make rollouts noisy).
        batch: scenes with a logged history up to ``TOKEN_CURRENT_STEP``.
        space: action space the policy's logits index.
        sampler: how an action is drawn from the logits.
        num_rollouts: R, futures per scene.
        generator: random source of the draws (seed it for reproducible rollouts).
        use_cache: keep the temporal KV cache (fast) or re-run the history each step.
        num_steps: S, 2 Hz steps to simulate.

    Returns:
        :class:`RolloutResult` with ``[B, R, A, S, ...]`` states and actions.
    """
    b, a = batch.agent_mask.shape
    r = num_rollouts
    sim = (batch.agent_sim_mask & batch.agent_mask).repeat_interleave(r, dim=0)  # [B * R, A]
    hist = agent_inputs(batch, slice(0, TOKEN_CURRENT_STEP + 1)).repeat_interleave(r)  # T = 3
    map_ctx = net.encode_map(map_inputs(batch))  # per scene; the network shares it over rollouts
    state0 = current_state(batch)  # [B, A, 4]
    state, types = state0.repeat_interleave(r, dim=0), hist.agent_type  # [B * R, A, 4], [B * R, A]
    caches = net.empty_caches() if use_cache else None
    new, seq = hist, hist
    states, actions = [], []
    for step in range(num_steps):
        logits = net.decode(new if use_cache else seq, map_ctx, caches)[:, :, -1]  # [B * R, A, V]
        action = sampler(logits.flatten(0, 1), generator, rows=sim.flatten()).view(b * r, a)
        state = space.step(state, action, types)  # [B * R, A, 4]
        states.append(state)
        actions.append(action)
        if step < num_steps - 1:
            new = state_tokens(state, action.clamp(min=0), hist, sim)
            seq = new if use_cache else _cat_steps(seq, new)
    return RolloutResult(
        state0=state0,
        state=torch.stack(states, dim=2).view(b, r, a, num_steps, 4),
        action=torch.stack(actions, dim=2).view(b, r, a, num_steps),
        sim_mask=batch.agent_sim_mask & batch.agent_mask,
    )
