"""minADE over rollouts as a torchmetrics metric, for validation of multi-rollout predictions.

This is the per-agent minimum (best rollout per agent), the common motion-forecasting minADE.
WOSAC's ``min_average_displacement_error`` differs: it takes the best *whole* rollout (see
``SimAgentsRealism``).
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics import Metric


class MinADE(Metric):
    """Mean over agents of the minimum over rollouts of the average displacement error.

    The ADE of one rollout is the mean 2D (or 3D: the last axis is the coordinate axis)
    Euclidean error over the agent's valid steps. Agents with no valid step, or masked out by
    ``agent_mask``, do not count.

    Shapes (``update``):
        pred ``[B, R, A, T, D]`` rollouts; target ``[B, A, T, D]``; valid ``[B, A, T]`` bool;
        agent_mask ``[B, A]`` bool.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    ade_sum: Tensor
    num_agents: Tensor

    def __init__(self) -> None:
        super().__init__()
        self.add_state(
            "ade_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum"
        )
        self.add_state(
            "num_agents", default=torch.tensor(0, dtype=torch.int64), dist_reduce_fx="sum"
        )

    def update(self, pred: Tensor, target: Tensor, valid: Tensor, agent_mask: Tensor) -> None:
        """Add a batch. Raises ``ValueError`` on shapes that do not line up."""
        if pred.dim() != 5:
            raise ValueError(f"Expected `pred` of shape [B, R, A, T, D], got {list(pred.shape)}")
        b, _, a, t, d = pred.shape
        if tuple(target.shape) != (b, a, t, d):
            raise ValueError(
                f"Expected `target` of shape {[b, a, t, d]} to match `pred`, "
                f"got {list(target.shape)}"
            )
        if tuple(valid.shape) != (b, a, t) or tuple(agent_mask.shape) != (b, a):
            raise ValueError(
                f"Expected `valid` {[b, a, t]} and `agent_mask` {[b, a]}, got "
                f"{list(valid.shape)} and {list(agent_mask.shape)}"
            )
        valid = valid.bool()
        err = torch.linalg.vector_norm(pred - target.unsqueeze(1), dim=-1)  # [B, R, A, T]
        err = torch.where(valid.unsqueeze(1), err, torch.zeros_like(err))
        steps = valid.sum(dim=-1)  # [B, A]
        ade = err.sum(dim=-1) / steps.clamp(min=1).unsqueeze(1)  # [B, R, A]
        best = ade.amin(dim=1)  # [B, A]
        counted = agent_mask.bool() & (steps > 0)
        self.ade_sum += best[counted].double().sum()
        self.num_agents += int(counted.sum())

    def compute(self) -> Tensor:
        """minADE in the input's units (NaN before any agent was counted)."""
        return self.ade_sum / self.num_agents
