"""Rollout pictures: what each figure draws, and a GIF whose frames grow step by step."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageSequence

from drope_traj.core.layout import TOKEN_CURRENT_STEP
from drope_traj.data.batch import SceneBatch
from drope_traj.model.plotting import draw_scene, rollout_gif
from drope_traj.model.rollout import RolloutResult

NUM_ROLLOUTS = 3


def logged_rollouts(batch: SceneBatch) -> RolloutResult:
    """Every rollout = the logged future, shifted sideways by 2 m per rollout index."""
    future = torch.cat(
        (batch.agent_pos, batch.agent_heading[..., None], batch.agent_speed[..., None]), dim=-1
    )[:, :, TOKEN_CURRENT_STEP + 1 :]  # [B, A, S, 4]
    shift = torch.tensor([0.0, 2.0, 0.0, 0.0]) * torch.arange(NUM_ROLLOUTS)[:, None, None, None]
    state = future[:, None] + shift  # [B, R, A, S, 4]
    sim = batch.agent_sim_mask
    return RolloutResult(
        state0=future[:, :, 0],
        state=state,
        action=torch.zeros(state.shape[:-1], dtype=torch.long),
        sim_mask=sim,
    )


def test_scene_draws_every_map_token_log_and_rollout(batch: SceneBatch) -> None:
    result = logged_rollouts(batch)
    ax = draw_scene(batch, 1, result).axes[0]
    map_lines, logs, rollouts = ax.collections[:3]
    num_sim = int(result.sim_mask[1].sum())
    assert len(map_lines.get_segments()) == int(batch.map_mask[1].sum())
    assert len(logs.get_segments()) == num_sim
    paths = rollouts.get_segments()
    steps = result.state.shape[3]
    assert len(paths) == num_sim * NUM_ROLLOUTS
    assert all(len(p) == steps + 1 for p in paths)  # from the current position on
    first_sim = int(result.sim_mask[1].nonzero()[0])
    np.testing.assert_allclose(paths[1][1:], result.pos[1, 1, first_sim].numpy(), atol=1e-5)
    partial = draw_scene(batch, 1, result, upto=4).axes[0].collections[2].get_segments()
    assert all(len(p) == 5 for p in partial)


def test_gif_has_one_frame_per_step_and_the_rollouts_grow(
    batch: SceneBatch, tmp_path: Path
) -> None:
    result = logged_rollouts(batch)
    path = rollout_gif(batch, 0, result, tmp_path / "scene.gif")
    frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(path))]
    assert len(frames) == result.state.shape[3]
    assert frames[0].shape == (600, 600, 3)
    inked = [int((f.astype(int).sum(-1) < 600).sum()) for f in frames]  # non-white pixels
    assert inked[-1] > inked[0], inked
