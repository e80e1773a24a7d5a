"""The non-finite guard of training: what a NaN / inf loss, gradient or weight is told as.

``DRoPETrajModule`` checks every step after backward (and the DDP all-reduce), before clipping
and the update, and every checkpoint before it is written; ``model.on_nonfinite`` says whether a
bad step stops the run (``"fail"``) or is skipped (``"skip"``). A checkpoint with a non-finite
parameter is never written.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from drope_traj.core.errors import DataError

#: What a non-finite training step does (``on_nonfinite``).
NONFINITE_POLICIES = ("fail", "skip")
#: The error's last words: how to go on instead.
SKIP_HINT = " (model.on_nonfinite=skip skips such steps instead)"


class NonFiniteError(DataError, RuntimeError):
    """A training step's loss or gradient, or a parameter about to be saved, is not finite."""


class SkipStep(Exception):
    """Raised inside the optimizer's closure to skip the update (caught in ``optimizer_step``)."""


def describe_step(step: int, scenario_ids: Sequence[str], what: str) -> str:
    """``what`` is not finite at training ``step``, on the batch of ``scenario_ids`` (so that
    the bad scenes can be found)."""
    ids = ", ".join(scenario_ids) if scenario_ids else "?"
    return f"non-finite training step {step}: {what} on the batch of scenarios [{ids}]"


def nonfinite_step(
    grads: list[tuple[str, torch.Tensor]], loss_finite: bool, check_gradients: bool
) -> str | None:
    """What of a step is not finite (the loss, else the first named gradient of ``grads``), or
    None; ``check_gradients`` False leaves the gradients to fp16 AMP's grad scaler, which skips
    steps with inf gradients itself."""
    finite = loss_finite
    if finite and grads and check_gradients:
        norms = torch._foreach_norm([g for _, g in grads])
        finite = bool(torch.isfinite(torch.stack(norms)).all())
    if finite:
        return None
    if not loss_finite:
        return "loss is not finite"
    bad = [n for n, g in grads if not bool(torch.isfinite(g).all())]
    what = f"gradient of {bad[0]}" + (
        f" (and {len(bad) - 1} more parameters)" if len(bad) > 1 else ""
    )
    return what + " is not finite"


def nonfinite_tensors(state: dict[str, Any]) -> list[str]:
    """The names of the floating-point tensors of ``state`` (a state dict) that hold a NaN or
    inf."""
    return [
        name
        for name, value in state.items()
        if torch.is_tensor(value)
        and value.is_floating_point()
        and not bool(torch.isfinite(value).all())
    ]


def check_finite_checkpoint(checkpoint: dict[str, Any]) -> None:
    """Refuse to write ``checkpoint`` when a floating-point tensor of its state dict is not finite.

    Raises:
        NonFiniteError: naming the step and the first such parameter.
    """
    bad = nonfinite_tensors(checkpoint["state_dict"])
    if bad:
        raise NonFiniteError(
            "refusing to write a checkpoint at step "
            f"{checkpoint.get('global_step', '?')}: parameter {bad[0]}"
            + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else "")
            + " is not finite"
        )
