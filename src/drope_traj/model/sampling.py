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
    top_p: float | None = None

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
            probs, order = logits.softmax(dim=-1).sort(dim=-1, descending=True)  # [N, V]
            drop_sorted = probs.cumsum(dim=-1) - probs >= self.top_p  # mass before this action
            drop = drop_sorted.scatter(-1, order, drop_sorted)  # [N, V], back to action order
            logits = logits.masked_fill(drop, float("-inf"))
        return logits

    def __call__(
        self, logits: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """One action per row. Shapes: logits ``[N, V]`` -> ``[N]`` int64."""
        if self.temperature == 0:
            return logits.argmax(dim=-1)
        probs = self.filter_logits(logits).softmax(dim=-1)  # [N, V]
        return sample_categorical(probs, generator)


def sample_categorical(
    probs: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """One draw per row of ``probs [N, V]`` by inverting its CDF -> ``[N]`` int64.

    One uniform number per row instead of the V exponentials ``torch.multinomial`` draws: with
    1089 actions the draws were an eighth of a cached rollout step on a CPU. An action of
    probability 0 is never returned (its CDF step is empty); the CDF is accumulated in float64 so
    that rounding cannot shift mass between neighbouring actions.
    """
    cdf = probs.double().cumsum(dim=-1)  # [N, V]
    u = torch.rand(probs.shape[0], 1, generator=generator, device=probs.device, dtype=torch.float64)
    index = torch.searchsorted(cdf, u * cdf[:, -1:], right=True).squeeze(
        -1
    )  # [N]: first action with cdf > u
    # u * total can round up to total itself; the last action with mass takes that draw
    last = probs.shape[-1] - 1 - (probs.flip(-1) > 0).int().argmax(dim=-1)  # [N]
    return torch.minimum(index, last)  # [N]
