"""Likelihood estimators of the WOSAC metrics: smoothed histograms and Bernoulli counts.

The sim distribution of each evaluated object is a histogram of its simulated values, and the
logged values are scored under it (../shared/docs/wosac-metrics.md §3). The official quirks are
kept: NaN samples land in the *last* bin and count in the total, sim samples are never masked,
and the float32 bin edges come from ``FeatureConfig.bin_edges``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from drope_traj.metrics.config import FeatureConfig


def histogram_bins(values: Tensor, edges: Tensor) -> Tensor:
    """Bin index of every value: ``[e_k, e_k+1)``, last bin closed, NaN into the last bin.

    Values outside the range are clipped to it first (so +-inf land in the end bins).

    Shapes: values ``[...]``, edges ``[B + 1]``; returns ``[...]`` int64 in ``[0, B)``.
    """
    num_bins = edges.shape[0] - 1
    clipped = values.clamp(edges[0], edges[-1])
    idx = torch.bucketize(clipped, edges[1:-1], right=True)
    return torch.where(torch.isnan(values), num_bins - 1, idx)


def histogram_log_likelihood(sim: Tensor, log: Tensor, feature: FeatureConfig) -> Tensor:
    """Log-likelihood of logged values under per-object histograms of the sim values.

    With ``independent_timesteps`` (2024/2025) one histogram per object pools every rollout and
    step; otherwise there is one histogram per (object, step) over the rollouts.

    Shapes: sim ``[R, E, T]``, log ``[E, T]``; returns ``[E, T]`` float32.
    """
    edges = torch.as_tensor(feature.bin_edges(), device=sim.device, dtype=sim.dtype)
    num_bins = feature.num_bins
    r, e, t = sim.shape
    sim_bins = histogram_bins(sim, edges)  # [R, E, T]
    log_bins = histogram_bins(log, edges)  # [E, T]
    if feature.independent_timesteps:
        counts = torch.zeros(e, num_bins, dtype=torch.float32, device=sim.device)
        counts.scatter_add_(
            1, sim_bins.permute(1, 0, 2).reshape(e, -1), torch.ones(e, r * t, device=sim.device)
        )
        total = float(r * t)
        chosen = torch.gather(counts, 1, log_bins)  # [E, T]
    else:
        counts = torch.zeros(e, t, num_bins, dtype=torch.float32, device=sim.device)
        counts.scatter_add_(2, sim_bins.permute(1, 2, 0), torch.ones(e, t, r, device=sim.device))
        total = float(r)
        chosen = torch.gather(counts, 2, log_bins.unsqueeze(-1)).squeeze(-1)
    alpha = feature.pseudocount
    prob = (chosen + alpha) / (total + num_bins * alpha)
    return torch.log(prob)


def bernoulli_log_likelihood(sim: Tensor, log: Tensor, feature: FeatureConfig) -> Tensor:
    """Log-likelihood of each object's logged indication under its smoothed sim frequency.

    Shapes: sim ``[R, E]`` bool, log ``[E]`` bool; returns ``[E]`` float32.
    """
    r = sim.shape[0]
    same = (sim == log.unsqueeze(0)).sum(dim=0).to(torch.float32)  # [E]
    alpha = feature.pseudocount
    return torch.log((same + alpha) / (r + 2 * alpha))


def masked_likelihood(log_likelihood: Tensor, mask: Tensor) -> Tensor:
    """``exp`` of the mean log-likelihood over the selected entries (NaN if none is selected).

    Values are selected, not multiplied by the mask, so a masked NaN cannot leak in.
    """
    selected = log_likelihood[mask].to(torch.float64)
    return (
        torch.exp(selected.sum() / selected.numel())
        if selected.numel()
        else selected.new_tensor(float("nan"))
    )
