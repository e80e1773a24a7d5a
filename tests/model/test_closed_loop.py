"""Closed-loop (CAT-K) training targets: the two limits of top_k, untouched agents, module step."""

from __future__ import annotations

import functools

import pytest
import torch

from drope_traj.core.errors import ConfigValueError
from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_STEPS
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.checkpoint_io import init_weights
from drope_traj.model.closed_loop import ClosedLoopTraining, closed_loop_targets
from drope_traj.model.inputs import agent_inputs
from drope_traj.model.module import DRoPETrajModule
from drope_traj.model.rollout import rollout
from drope_traj.model.sampling import Sampler
from tests.factories import synthetic_batch, tiny_net

TOKENS = slice(0, TOKEN_NUM_STEPS - 1)
FUTURE_TOKENS = slice(TOKEN_CURRENT_STEP + 1, TOKEN_NUM_STEPS - 1)


def _late_agent_batch(space: ActionSpace) -> SceneBatch:
    """The synthetic batch with agent 1 of scene 0 appearing only after the current step."""
    batch = synthetic_batch(space, dtype=torch.float64)
    batch.agent_valid[0, 1, : TOKEN_CURRENT_STEP + 1] = False
    batch.action[0, 1, : TOKEN_CURRENT_STEP + 1] = -1
    batch.prev_action[0, 1, : TOKEN_CURRENT_STEP + 2] = -1
    batch.agent_sim_mask[0, 1] = batch.agent_eval_mask[0, 1] = False
    return batch


def test_the_whole_vocabulary_as_candidates_replays_the_log(space: ActionSpace) -> None:
    """top_k = V: every agent executes its nearest action, on kinematic data the logged one."""
    batch = _late_agent_batch(space)
    net = tiny_net(space).double()
    out = closed_loop_targets(net, batch, space, ClosedLoopTraining(top_k=space.num_actions))
    logged = agent_inputs(batch, TOKENS)
    rolled = out.rolled
    assert torch.equal(rolled, batch.agent_valid[:, :, TOKEN_CURRENT_STEP] & batch.agent_mask)
    torch.testing.assert_close(out.agents.pos[rolled], logged.pos[rolled], rtol=0, atol=1e-6)
    torch.testing.assert_close(
        out.agents.heading[rolled], logged.heading[rolled], rtol=0, atol=1e-6
    )
    torch.testing.assert_close(out.agents.speed[rolled], logged.speed[rolled], rtol=0, atol=1e-6)
    expected = batch.action[:, :, TOKENS].masked_fill(~batch.agent_mask[:, :, None], -1)
    assert torch.equal(out.labels, expected)
    assert float(out.drift) < 1e-6


def test_one_candidate_drives_like_the_greedy_rollout(space: ActionSpace) -> None:
    """top_k = 1: the simulated tokens are the greedy policy's own rollout, relabelled towards the
    log."""
    batch = synthetic_batch(space, dtype=torch.float64)
    net = tiny_net(space).double()
    out = closed_loop_targets(net, batch, space, ClosedLoopTraining(top_k=1))
    greedy = rollout(net, batch, space, Sampler(top_k=1), 1, torch.Generator().manual_seed(0))
    rolled = out.rolled  # [B, A]
    sim_pos = greedy.pos[
        :, 0, :, : TOKEN_NUM_STEPS - TOKEN_CURRENT_STEP - 2
    ]  # states after actions 2..16 -> tokens 3..17
    torch.testing.assert_close(
        out.agents.pos[:, :, FUTURE_TOKENS][rolled], sim_pos[rolled], rtol=0, atol=1e-9
    )
    assert torch.equal(
        out.agents.prev_action[:, :, FUTURE_TOKENS][rolled],
        greedy.action[:, 0, :, : TOKEN_NUM_STEPS - TOKEN_CURRENT_STEP - 2][rolled],
    )
    assert bool(out.agents.valid[:, :, FUTURE_TOKENS][rolled].all())
    assert float(out.drift) > 0.1  # an untrained greedy policy leaves the log
    # every simulated step whose logged next state exists has a label (towards the log)
    log_next = batch.agent_valid[:, :, TOKEN_CURRENT_STEP + 2 : TOKEN_NUM_STEPS]  # [B, A, 15]
    assert torch.equal((out.labels[:, :, FUTURE_TOKENS] >= 0)[rolled], log_next[rolled])


def test_agents_not_rolled_keep_their_logged_tokens_and_labels(space: ActionSpace) -> None:
    batch = _late_agent_batch(space)
    out = closed_loop_targets(tiny_net(space).double(), batch, space, ClosedLoopTraining(top_k=1))
    logged = agent_inputs(batch, TOKENS)
    assert not bool(out.rolled[0, 1])
    for name in ("pos", "heading", "speed", "prev_action", "valid"):
        assert torch.equal(getattr(out.agents, name)[0, 1], getattr(logged, name)[0, 1]), name
    assert torch.equal(out.labels[0, 1], batch.action[0, 1, TOKENS])
    # and the history of every agent stays the log
    hist = slice(0, TOKEN_CURRENT_STEP + 1)
    assert torch.equal(out.agents.pos[:, :, hist], logged.pos[:, :, hist])


def test_bad_top_k_names_the_key() -> None:
    with pytest.raises(ConfigValueError, match="model.closed_loop.top_k"):
        ClosedLoopTraining(top_k=0)


def _module(space: ActionSpace, closed_loop: ClosedLoopTraining | None, **net) -> DRoPETrajModule:
    import pytorch_optimizer

    return DRoPETrajModule(
        tiny_net(space, **net).train(),
        space,
        functools.partial(pytorch_optimizer.Adan, lr=1e-3),
        closed_loop=closed_loop,
    )


def test_a_closed_loop_training_step_trains_every_parameter_on_finite_loss(
    space: ActionSpace,
) -> None:
    module = _module(space, ClosedLoopTraining(top_k=3))
    batch = synthetic_batch(space)
    loss, acc, drift = module.closed_loop_loss(batch)
    assert torch.isfinite(loss) and 0 <= float(acc) <= 1 and float(drift) >= 0
    loss.backward()
    grads = [p.grad for p in module.net.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    # with the whole vocabulary as candidates it is the teacher-forced loss
    exact = _module(space, ClosedLoopTraining(top_k=space.num_actions))
    exact.net.load_state_dict(module.net.state_dict())
    batch64 = synthetic_batch(space, dtype=torch.float64)
    exact.net.double()
    torch.testing.assert_close(
        exact.closed_loop_loss(batch64)[0], exact.loss(batch64)[0], rtol=1e-6, atol=1e-6
    )


def test_init_from_loads_weights_only_and_refuses_another_model(
    space: ActionSpace, tmp_path
) -> None:
    source, target = _module(space, None), _module(space, ClosedLoopTraining())
    path = tmp_path / "tf.ckpt"
    torch.save({"state_dict": source.state_dict(), "global_step": 7}, path)
    init_weights(target, path)
    for (name, p), q in zip(source.state_dict().items(), target.state_dict().values(), strict=True):
        assert torch.equal(p, q), name
    wider = _module(space, None, dim=48)
    with pytest.raises(ConfigValueError, match="init_from=.*do not fit this model"):  # exit 64
        init_weights(wider, path)
