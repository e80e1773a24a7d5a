"""Next-action cross-entropy of the policy: the training losses (teacher-forced, closed-loop) and
the evaluation loss.

Every loss here is over the labelled tokens alone (an action label ``>= 0``), as the network
computes their logits alone (``select``). Shapes: B scenes, A agents, T steps, N labelled tokens,
V actions.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from drope_traj.core.layout import TOKEN_NUM_STEPS
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.model.closed_loop import ClosedLoopTraining, closed_loop_targets
from drope_traj.model.inputs import agent_inputs, map_inputs, moving_vehicles
from drope_traj.nn.network import DRoPETraj

#: The steps whose next action is predicted (teacher forcing): all but the last.
PREDICTED_STEPS = slice(0, TOKEN_NUM_STEPS - 1)


def logged_labels(batch: SceneBatch) -> torch.Tensor:
    """The logged next-action labels ``[B, A, T - 1]`` of the predicted steps, -1 on padding."""
    return batch.action[:, :, PREDICTED_STEPS].masked_fill(~batch.agent_mask[:, :, None], -1)


def labelled(labels: torch.Tensor, batch: SceneBatch) -> torch.Tensor:
    """Tokens with an action label (``labels >= 0``); a batch without any is an error."""
    known = labels >= 0
    if not bool(known.any()):
        raise ValueError(f"batch of scenarios {batch.scenario_id} holds no action label")
    return known


def cross_entropy(
    logits: torch.Tensor,
    labels: torch.Tensor,
    weight: torch.Tensor | None = None,
    smoothing: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean (``weight [N]``-weighted, ``smoothing``-smoothed) cross-entropy and top-1
    accuracy of ``logits [N, V]`` against ``labels [N]``."""
    if weight is None:
        loss = F.cross_entropy(logits.float(), labels, label_smoothing=smoothing)
    else:
        ce = F.cross_entropy(
            logits.float(), labels, reduction="none", label_smoothing=smoothing
        )  # [N]
        loss = (ce * weight).sum() / weight.sum()
    acc = (logits.detach().argmax(-1) == labels).float().mean()
    return loss, acc


def teacher_forced_loss(
    net: DRoPETraj,
    batch: SceneBatch,
    weight: torch.Tensor | None = None,
    smoothing: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Masked cross-entropy and top-1 accuracy of next-action prediction on the logged tokens;
    ``weight [B, A, T]`` (optional) weighs each token's cross-entropy in the mean, ``smoothing``
    is the label smoothing of the targets."""
    labels = logged_labels(batch)
    known = labelled(labels, batch)  # [B, A, T - 1]
    inputs = agent_inputs(batch, PREDICTED_STEPS)
    logits = net(inputs, map_inputs(batch), select=known)  # [N, V]
    w = None if weight is None else weight[:, :, PREDICTED_STEPS][known]  # [N]
    return cross_entropy(logits, labels[known], w, smoothing)


def closed_loop_loss(
    net: DRoPETraj,
    batch: SceneBatch,
    space: ActionSpace,
    closed_loop: ClosedLoopTraining,
    smoothing: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Loss and accuracy on the policy's own tokens, relabelled towards the log
    (:func:`~drope_traj.model.closed_loop.closed_loop_targets`), and the drift; ``smoothing`` as
    in :func:`teacher_forced_loss`."""
    targets = closed_loop_targets(net, batch, space, closed_loop)
    known = labelled(targets.labels, batch)  # [B, A, T - 1]
    logits = net(targets.agents, map_inputs(batch), select=known)  # [N, V]
    ce, acc = cross_entropy(logits, targets.labels[known], None, smoothing)
    return ce, acc, targets.drift


def evaluation_loss(
    net: DRoPETraj, batch: SceneBatch
) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, int] | None]:
    """Teacher-forced loss and accuracy over every labelled token, and ``(loss, tokens)`` over
    the tokens of moving vehicles alone (None when the batch holds none): model selection
    should not be blind to the few tokens that drive."""
    labels = logged_labels(batch)
    known = labelled(labels, batch)  # [B, A, T - 1]
    logits = net(agent_inputs(batch, PREDICTED_STEPS), map_inputs(batch), select=known)  # [N, V]
    ce = F.cross_entropy(logits.float(), labels[known], reduction="none")  # [N]
    acc = (logits.argmax(-1) == labels[known]).float().mean()
    moving = moving_vehicles(batch)[:, :, None].expand_as(known)[known]  # [N]
    count = int(moving.sum())
    return ce.mean(), acc, ((ce * moving).sum() / count, count) if count else None
