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
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from PIL import Image  # noqa: E402

from drope_traj.core.fileio import AtomicFile  # noqa: E402
from drope_traj.core.layout import TOKEN_CURRENT_STEP  # noqa: E402
from drope_traj.data.batch import SceneBatch  # noqa: E402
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
            batch.agent_log_pos[b, sim][batch.agent_valid[b, sim]].float().cpu(),
            result.pos[b][:, sim].reshape(-1, 2).float().cpu(),
        )
    )  # [N, 2]
    lo, hi = pts.amin(0) - margin, pts.amax(0) + margin
    half = float((hi - lo).max()) / 2
    mid = (lo + hi) / 2
    return float(mid[0]) - half, float(mid[0]) + half, float(mid[1]) - half, float(mid[1]) + half


def _draw(
    batch: SceneBatch, b: int, result: RolloutResult, title: str
) -> tuple[Figure, LineCollection, np.ndarray]:
    """Scene ``b``'s figure, its rollouts' collection and their paths ``[A_sim * R, S + 1, 2]``.

    Every group of lines is one ``LineCollection`` (map, logs, rollouts): one artist instead of
    hundreds, so that a frame of the GIF redraws in milliseconds.
    """
    fig = Figure(figsize=(6, 6), dpi=100)
    ax = fig.add_subplot()
    ax.add_collection(
        LineCollection(map_polylines(batch, b), colors="0.75", linewidths=0.8, zorder=1)
    )
    sim = result.sim_mask[b].nonzero().squeeze(-1).cpu()  # [A_sim]
    colours = matplotlib.colormaps["tab10"](np.arange(len(sim)) % 10)  # [A_sim, 4]
    pos, valid = (
        batch.agent_log_pos[b].float().cpu(),
        batch.agent_valid[b].cpu(),
    )  # [A, T, 2], [A, T]
    logged = [pos[a][valid[a]].numpy() for a in sim.tolist()]
    ax.add_collection(LineCollection(logged, colors="k", linewidths=1.0, linestyles="--", zorder=2))
    roll = result.pos[b][:, sim].float().cpu()  # [R, A_sim, S, 2]
    num_rollouts = roll.shape[0]
    start = pos[sim, TOKEN_CURRENT_STEP]  # [A_sim, 2]
    paths = torch.cat((start[None, :, None].expand(num_rollouts, -1, 1, 2), roll), dim=2)
    paths = paths.transpose(0, 1).reshape(-1, roll.shape[2] + 1, 2).numpy()  # agent-major
    rollouts = LineCollection(
        list(paths),
        colors=np.repeat(colours, num_rollouts, axis=0),
        linewidths=0.8,
        alpha=0.5,
        zorder=3,
    )
    ax.add_collection(rollouts)
    ax.scatter(start[:, 0], start[:, 1], color=colours, s=14, zorder=4)
    x0, x1, y0, y1 = _extent(batch, b, result)
    ax.set(xlim=(x0, x1), ylim=(y0, y1), aspect="equal", title=title or batch.scenario_id[b])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    return fig, rollouts, paths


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
    fig, rollouts, paths = _draw(batch, b, result, title)
    if upto is not None:
        rollouts.set_segments(list(paths[:, : upto + 1]))
    return fig


def save_scene(
    batch: SceneBatch, b: int, result: RolloutResult, path: Path, title: str = ""
) -> Path:
    """Draw scene ``b`` to a PNG at ``path`` and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    draw_scene(batch, b, result, title).savefig(path)
    return path


def rollout_gif(batch: SceneBatch, b: int, result: RolloutResult, path: Path, fps: int = 4) -> Path:
    """Animate scene ``b``'s rollouts growing step by step into a GIF (Pillow writes it).

    The figure is drawn once; each frame only shortens the rollouts' paths and retitles it.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, rollouts, paths = _draw(batch, b, result, batch.scenario_id[b])
    canvas = FigureCanvasAgg(fig)
    frames = []
    for step in range(1, paths.shape[1]):
        rollouts.set_segments(list(paths[:, : step + 1]))
        fig.axes[0].set_title(f"{batch.scenario_id[b]}  t = {step / 2:.1f} s")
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
