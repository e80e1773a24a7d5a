"""Top-down pictures of closed-loop rollouts: map, logged history and future, sampled futures.

Figures are drawn with matplotlib's object API on the Agg backend (no display needed), one
scene per figure; :func:`rollout_gif` animates one scene step by step.

Shapes: R rollouts, A agents, S simulated steps, M map tokens, P points per token.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from PIL import Image  # noqa: E402

from drope_traj.data.batch import SceneBatch  # noqa: E402
from drope_traj.fileio import AtomicFile  # noqa: E402
from drope_traj.layout import TOKEN_CURRENT_STEP  # noqa: E402
from drope_traj.model.rollout import RolloutResult  # noqa: E402


def map_polylines(batch: SceneBatch, b: int) -> list[np.ndarray]:
    """Scene-frame points ``[P, 2]`` of every real map token of scene ``b``."""
    pts = batch.map_points[b].float().cpu()  # [M, P, 2]
    c, s = batch.map_heading[b].float().cos().cpu(), batch.map_heading[b].float().sin().cpu()  # [M]
    rot = torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)  # [M, 2, 2]
    world = (
        torch.einsum("mij,mpj->mpi", rot, pts) + batch.map_pos[b].float().cpu()[:, None]
    )  # [M, P, 2]
    return [w.numpy() for w, ok in zip(world, batch.map_mask[b].cpu(), strict=True) if ok]


def _extent(
    batch: SceneBatch, b: int, result: RolloutResult, margin: float = 15.0
) -> tuple[float, ...]:
    sim = result.sim_mask[b].cpu()
    pts = torch.cat(
        (
            batch.agent_pos[b, sim][batch.agent_valid[b, sim]].float().cpu(),
            result.pos[b][:, sim].reshape(-1, 2).float().cpu(),
        )
    )  # [N, 2]
    lo, hi = pts.amin(0) - margin, pts.amax(0) + margin
    half = float((hi - lo).max()) / 2
    mid = (lo + hi) / 2
    return float(mid[0]) - half, float(mid[0]) + half, float(mid[1]) - half, float(mid[1]) + half


def draw_scene(
    batch: SceneBatch, b: int, result: RolloutResult, title: str = "", upto: int | None = None
) -> Figure:
    """One scene: grey map, black logged trajectories, coloured rollouts (one colour per agent).

    Args:
        batch: the scenes.
        b: which scene.
        result: its rollouts.
        title: figure title.
        upto: draw rollouts only up to this simulated step (for animation); None = all.
    """
    fig = Figure(figsize=(6, 6), dpi=100)
    ax = fig.add_subplot()
    for line in map_polylines(batch, b):
        ax.plot(line[:, 0], line[:, 1], color="0.75", lw=0.8, zorder=1)
    sim = result.sim_mask[b].nonzero().squeeze(-1).cpu()
    colours = matplotlib.colormaps["tab10"]
    pos, valid = batch.agent_pos[b].float().cpu(), batch.agent_valid[b].cpu()  # [A, T, 2], [A, T]
    roll = result.pos[b].float().cpu()  # [R, A, S, 2]
    stop = roll.shape[2] if upto is None else upto
    for i, a in enumerate(sim.tolist()):
        colour = colours(i % 10)
        logged = pos[a][valid[a]]
        ax.plot(logged[:, 0], logged[:, 1], color="k", lw=1.0, ls="--", zorder=2)
        for r in range(roll.shape[0]):
            path = torch.cat(
                (pos[a, TOKEN_CURRENT_STEP : TOKEN_CURRENT_STEP + 1], roll[r, a, :stop])
            )  # [S + 1, 2]
            ax.plot(path[:, 0], path[:, 1], color=colour, lw=0.8, alpha=0.5, zorder=3)
        ax.scatter(
            pos[a, TOKEN_CURRENT_STEP, 0],
            pos[a, TOKEN_CURRENT_STEP, 1],
            color=colour,
            s=14,
            zorder=4,
        )
    x0, x1, y0, y1 = _extent(batch, b, result)
    ax.set(xlim=(x0, x1), ylim=(y0, y1), aspect="equal", title=title or batch.scenario_id[b])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    return fig


def save_scene(
    batch: SceneBatch, b: int, result: RolloutResult, path: Path, title: str = ""
) -> Path:
    """Draw scene ``b`` to a PNG at ``path`` and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    draw_scene(batch, b, result, title).savefig(path)
    return path


def rollout_gif(batch: SceneBatch, b: int, result: RolloutResult, path: Path, fps: int = 4) -> Path:
    """Animate scene ``b``'s rollouts growing step by step into a GIF (Pillow writes it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = []
    for step in range(1, result.pos.shape[3] + 1):
        canvas = FigureCanvasAgg(
            draw_scene(batch, b, result, f"{batch.scenario_id[b]}  t = {step / 2:.1f} s", step)
        )
        canvas.draw()
        frames.append(Image.fromarray(np.asarray(canvas.buffer_rgba())).convert("P"))
    with AtomicFile(path) as fh:
        frames[0].save(
            fh,
            format="GIF",
            save_all=True,
            append_images=frames[1:],
            duration=int(1000 / fps),
            loop=0,
        )
    return path
