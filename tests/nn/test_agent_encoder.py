"""The agent encoder's previous-action dropout: hidden in training only, as "unknown"."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from drope_traj.nn.encoders import AgentEncoder, AgentInputs


def random_agents(b: int = 2, a: int = 5, t: int = 6, num_actions: int = 9) -> AgentInputs:
    g = torch.Generator().manual_seed(0)
    return AgentInputs(
        agent_type=torch.randint(0, 5, (b, a), generator=g),
        size=torch.rand(b, a, 3, generator=g) * 4,
        speed=torch.rand(b, a, t, generator=g) * 10,
        vel_local=torch.randn(b, a, t, 2, generator=g),
        prev_action=torch.randint(0, num_actions, (b, a, t), generator=g),
        pos=torch.randn(b, a, t, 2, generator=g) * 20,
        heading=torch.randn(b, a, t, generator=g),
        valid=torch.ones(b, a, t, dtype=torch.bool),
    )


def encoder(p: float) -> AgentEncoder:
    torch.manual_seed(0)  # the same weights for every p
    return AgentEncoder(dim=16, num_actions=9, prev_action_dropout=p)


def test_evaluation_ignores_the_dropout() -> None:
    agents = random_agents()
    plain, dropping = encoder(0.0).eval(), encoder(0.5).eval()
    torch.testing.assert_close(dropping(agents), plain(agents))


def test_training_hides_previous_actions_as_unknown() -> None:
    agents = random_agents()
    unknown = replace(agents, prev_action=torch.full_like(agents.prev_action, -1))
    reference = encoder(0.0).eval()(unknown)
    # p close to 1: every token's previous action is hidden, exactly as if it were unknown.
    torch.testing.assert_close(encoder(1.0 - 1e-9).train()(agents), reference)
    # p = 0.5: some tokens hidden, some kept (the two sets differ from each other).
    out = encoder(0.5).train()(agents)
    kept = encoder(0.0).eval()(agents)
    hidden = (out - reference).abs().amax(-1) < 1e-6  # [B, A, T]
    same = (out - kept).abs().amax(-1) < 1e-6
    assert bool((hidden | same).all()) and 0.2 < float(hidden.float().mean()) < 0.8


@pytest.mark.parametrize("p", [-0.1, 1.0])
def test_a_share_outside_zero_to_one_is_refused(p: float) -> None:
    with pytest.raises(ValueError, match="prev_action_dropout"):
        AgentEncoder(dim=16, num_actions=9, prev_action_dropout=p)
