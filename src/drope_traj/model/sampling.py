"""Sampling of the next action from the policy's logits: temperature, top-k and nucleus (top-p).

References:
    Holtzman et al., "The Curious Case of Neural Text Degeneration", ICLR 2020 (nucleus sampling).

Shapes: N independent draws, V actions.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Sampler:
    """Draws one action per row of logits.

    Args:
        temperature: divides the logits; 0 means greedy (argmax, no randomness).
        top_k: keep only the ``top_k`` most likely actions (None: all).
        top_p: keep the smallest set of actions whose probability reaches ``top_p`` (None: all).

    Raises:
        ValueError: for a negative temperature, ``top_k < 1`` or ``top_p`` outside (0, 1].
    """

    temperature: float = 1.0
    top_k: int | None = None
    top_p: float | None = 0.95

    def __post_init__(self) -> None:
        if self.temperature < 0:
            raise ValueError(f"Expected temperature >= 0, but got {self.temperature}")
        if self.top_k is not None and self.top_k < 1:
            raise ValueError(f"Expected top_k >= 1 or None, but got {self.top_k}")
        if self.top_p is not None and not 0.0 < self.top_p <= 1.0:
            raise ValueError(f"Expected top_p in (0, 1] or None, but got {self.top_p}")

    def filter_logits(self, logits: torch.Tensor) -> torch.Tensor:
        """Temperature-scaled logits with the excluded actions set to ``-inf``.

        Shapes: ``[N, V] -> [N, V]`` (float32: sampling is done in full precision).
        """
        logits = logits.float() / self.temperature  # [N, V]
        if self.top_k is not None and self.top_k < logits.shape[-1]:
            kth = logits.topk(self.top_k, dim=-1).values[:, -1:]  # [N, 1]
            logits = logits.masked_fill(logits < kth, float("-inf"))
        if self.top_p is not None and self.top_p < 1.0:
            drop = outside_nucleus(logits.softmax(dim=-1), self.top_p)  # [N, V]
            logits = logits.masked_fill(drop, float("-inf"))
        return logits

    def __call__(
        self,
        logits: torch.Tensor,
        generator: torch.Generator | None = None,
        rows: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One action per row. Shapes: logits ``[N, V]``, rows ``[N]`` bool -> ``[N]`` int64.

        ``rows`` (optional) names the rows that need an action (e.g. the simulated agents of a
        padded batch); the others get -1 and cost nothing. One uniform number is still drawn for
        every row, so a row's action does not depend on which other rows are drawn.
        """
        if self.temperature == 0:
            action = logits.argmax(dim=-1)  # [N]
            return action if rows is None else action.masked_fill(~rows, -1)
        n = logits.shape[0]
        u = torch.rand(n, 1, generator=generator, device=logits.device, dtype=torch.float64)
        if rows is None:
            return invert_cdf(self.filter_logits(logits).softmax(dim=-1), u)
        action = torch.full((n,), -1, dtype=torch.long, device=logits.device)  # [N]
        action[rows] = invert_cdf(self.filter_logits(logits[rows]).softmax(dim=-1), u[rows])
        return action


def outside_nucleus(probs: torch.Tensor, top_p: float, candidates: int = 64) -> torch.Tensor:
    """True for the actions outside the nucleus: the smallest set of actions, most likely first,
    whose probability reaches ``top_p``. Shapes: ``[N, V] -> [N, V]`` bool.

    A trained policy's nucleus holds a handful of its 1089 actions, so it is looked for among the
    ``candidates`` most likely (``topk``) and only rows whose nucleus is wider are sorted in full:
    the full sort was a fifth of a 32-rollout evaluation on a CPU. Both paths accumulate the same
    descending probabilities, so the set is the one a full sort gives.
    """
    k = min(candidates, probs.shape[-1])
    top, order = probs.topk(k, dim=-1)  # [N, k], descending
    mass = top.cumsum(dim=-1)  # [N, k]
    drop = torch.ones_like(probs, dtype=torch.bool).scatter(-1, order, mass - top >= top_p)
    wide = (mass[:, -1] < top_p).nonzero().squeeze(-1)  # rows whose nucleus exceeds k actions
    if wide.numel() > 0:
        sorted_probs, full_order = probs[wide].sort(dim=-1, descending=True)  # [W, V]
        drop_sorted = sorted_probs.cumsum(dim=-1) - sorted_probs >= top_p  # mass before it
        drop[wide] = drop_sorted.scatter(-1, full_order, drop_sorted)
    return drop


def invert_cdf(probs: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """The action whose CDF step holds ``u``: ``[N, V]``, ``[N, 1]`` float64 in [0, 1) -> ``[N]``.

    One uniform number per row instead of the V exponentials ``torch.multinomial`` draws: with
    1089 actions the draws were an eighth of a cached rollout step on a CPU. An action of
    probability 0 is never returned (its CDF step is empty); the CDF is accumulated in float64 so
    that rounding cannot shift mass between neighbouring actions.
    """
    cdf = probs.double().cumsum(dim=-1)  # [N, V]
    index = torch.searchsorted(cdf, u * cdf[:, -1:], right=True).squeeze(-1)  # [N]
    # u * total can round up to total itself; the last action with mass takes that draw
    last = probs.shape[-1] - 1 - (probs.flip(-1) > 0).int().argmax(dim=-1)  # [N]
    return torch.minimum(index, last)  # [N]
