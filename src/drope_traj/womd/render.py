"""Top-down pictures of a :class:`~drope_traj.womd.arrays.ScenarioArrays` (matplotlib, Agg).

One picture shows the static map (each kind its own style), traffic-signal states at the chosen
step as coloured stop points, every object valid at that step as an oriented box with a heading
tick, history (solid) and future (dashed) paths, the AV ("SDC") in red and the scored objects
(``tracks_to_predict``) outlined in black.

Polylines of one style go into a single ``LineCollection`` so that maps with tens of thousands
of points draw in well under a second.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

from drope_traj.core.fileio import AtomicFile
from drope_traj.core.geometry import box_corners
from drope_traj.womd.arrays import MapKind, ObjectType, ScenarioArrays, SignalState

__all__ = ["RenderError", "check_drawable", "draw_scenario", "render_scenario"]


class RenderError(ValueError):
    """A scenario cannot be drawn (non-finite coordinates); the message names track and step."""


def _first_bad(
    arrays: ScenarioArrays, name: str, values: np.ndarray, mask: np.ndarray
) -> str | None:
    """``"x is NaN at 3 valid states, first track 2 (id 5) step 10"`` or None when all finite."""
    bad = mask & ~np.isfinite(values)
    if not bad.any():
        return None
    a, t = (int(i) for i in np.argwhere(bad)[0])
    return (
        f"{name} is {values[a, t]} at {int(bad.sum())} valid state(s), first track {a} "
        f"(id {int(arrays.object_id[a])}) step {t}"
    )


def check_drawable(arrays: ScenarioArrays) -> list[str]:
    """Check the fields a picture uses; returns warnings, raises :class:`RenderError` on errors.

    Errors (nothing sensible can be drawn): a non-finite x, y, heading, length or width of a
    valid state, a non-finite map point or stop point of a present signal. Warnings (drawn
    without that highlight): an ``sdc_index`` or ``tracks_to_predict`` index outside the tracks.
    Every message starts with ``scenario <id>:``.
    """
    where = f"scenario {arrays.scenario_id}"
    errors = [
        m
        for m in (
            _first_bad(arrays, name, getattr(arrays, name), arrays.valid)
            for name in ("x", "y", "heading", "length", "width")
        )
        if m
    ]
    bad_points = ~np.isfinite(arrays.map_points).all(axis=-1)
    if bad_points.any():
        point = int(np.flatnonzero(bad_points)[0])
        feature = int(np.searchsorted(arrays.map_point_offsets, point, side="right") - 1)
        errors.append(
            f"{int(bad_points.sum())} non-finite map point(s), first point {point} of map feature "
            f"{feature} (id {int(arrays.map_id[feature])})"
        )
    stops = arrays.signal_present[..., None] & ~np.isfinite(arrays.signal_stop_point)
    if stops.any():
        t, s, _ = (int(i) for i in np.argwhere(stops)[0])
        errors.append(
            f"non-finite stop point of signal {s} "
            f"(lane id {int(arrays.signal_lane_id[s])}) at step {t}"
        )
    if errors:
        raise RenderError(f"{where}: cannot draw: " + "; ".join(errors))
    warnings = []
    n = arrays.num_objects
    if not 0 <= arrays.sdc_index < n:
        warnings.append(
            f"{where}: sdc_track_index {arrays.sdc_index} is outside the {n} tracks "
            "(0..{}): no object is drawn as the AV".format(n - 1)
        )
    outside = [int(i) for i in arrays.tracks_to_predict if not 0 <= i < n]
    if outside:
        warnings.append(
            f"{where}: tracks_to_predict {outside} outside the {n} tracks: not outlined"
        )
    return warnings


# RoadLine.RoadLineType -> (colour, dashed)
_ROAD_LINE_STYLE = {
    0: ("#9e9e9e", False),
    1: ("#8a8a8a", True),  # broken single white
    2: ("#8a8a8a", False),  # solid single white
    3: ("#8a8a8a", False),  # solid double white
    4: ("#d9a400", True),  # broken single yellow
    5: ("#d9a400", True),  # broken double yellow
    6: ("#d9a400", False),  # solid single yellow
    7: ("#d9a400", False),  # solid double yellow
    8: ("#d9a400", True),  # passing double yellow
}
_OBJECT_COLOUR = {  # ObjectType -> face colour (legend label: the type's label)
    ObjectType.VEHICLE: "#3b7dd8",
    ObjectType.PEDESTRIAN: "#2ca02c",
    ObjectType.CYCLIST: "#ff8c00",
    ObjectType.OTHER: "#8c564b",
    ObjectType.UNSET: "#7f7f7f",
}
_SDC_COLOUR = "#d62728"
_SIGNAL_STYLE = {  # SignalState -> (colour, marker)
    SignalState.UNKNOWN: ("#9e9e9e", "o"),
    SignalState.ARROW_STOP: ("#e31a1c", "^"),
    SignalState.ARROW_CAUTION: ("#ffbf00", "^"),
    SignalState.ARROW_GO: ("#1a9641", "^"),
    SignalState.STOP: ("#e31a1c", "o"),
    SignalState.CAUTION: ("#ffbf00", "o"),
    SignalState.GO: ("#1a9641", "o"),
    SignalState.FLASHING_STOP: ("#e31a1c", "s"),
    SignalState.FLASHING_CAUTION: ("#ffbf00", "s"),
}


def _segments(arrays: ScenarioArrays, mask: np.ndarray, closed: bool = False) -> list[np.ndarray]:
    out = []
    offsets = arrays.map_point_offsets
    for m in np.flatnonzero(mask):
        pts = arrays.map_points[offsets[m] : offsets[m + 1], :2]  # [n, 2]
        if closed and len(pts) > 2:
            pts = np.vstack([pts, pts[:1]])
        if len(pts) >= 2:
            out.append(pts)
    return out


def _draw_map(ax: Axes, arrays: ScenarioArrays) -> list:
    kind = arrays.map_kind
    handles = []
    for k, face, edge, label, hatch in (
        (MapKind.CROSSWALK, "#e6e6e6", "#8c8c8c", "crosswalk", "////"),
        (MapKind.SPEED_BUMP, "#ffd8a8", "#e08a00", "speed bump", None),
        (MapKind.DRIVEWAY, "#efe4d2", "#b59b73", "driveway", None),
    ):
        polys = [Polygon(p, closed=True) for p in _segments(arrays, kind == k) if len(p) >= 3]
        if polys:
            ax.add_collection(
                PatchCollection(
                    polys, facecolor=face, edgecolor=edge, hatch=hatch, linewidth=0.6, zorder=1
                )
            )
            handles.append(Patch(facecolor=face, edgecolor=edge, hatch=hatch, label=label))
    lanes = _segments(arrays, kind == MapKind.LANE)
    if lanes:
        ax.add_collection(
            LineCollection(
                lanes, colors="#c3cbd6", linewidths=0.7, linestyles=(0, (4, 3)), zorder=2
            )
        )
        handles.append(Line2D([], [], color="#c3cbd6", lw=1, ls=(0, (4, 3)), label="lane centre"))
    for (colour, dashed), label in (
        (("#8a8a8a", False), "white line"),
        (("#8a8a8a", True), "white line (broken)"),
        (("#d9a400", False), "yellow line"),
        (("#d9a400", True), "yellow line (broken)"),
        (("#9e9e9e", False), None),
    ):
        types = [t for t, style in _ROAD_LINE_STYLE.items() if style == (colour, dashed)]
        mask = (kind == MapKind.ROAD_LINE) & np.isin(arrays.map_subtype, types)
        lines = _segments(arrays, mask)
        if lines:
            style = (0, (3, 3)) if dashed else "solid"
            ax.add_collection(
                LineCollection(lines, colors=colour, linewidths=1.0, linestyles=style, zorder=3)
            )
            if label:
                handles.append(Line2D([], [], color=colour, lw=1, ls=style, label=label))
    edges = _segments(arrays, kind == MapKind.ROAD_EDGE)
    if edges:
        ax.add_collection(LineCollection(edges, colors="#262626", linewidths=1.5, zorder=3))
        handles.append(Line2D([], [], color="#262626", lw=1.5, label="road edge"))
    signs = np.flatnonzero((kind == MapKind.STOP_SIGN) & (np.diff(arrays.map_point_offsets) > 0))
    if len(signs):
        pos = arrays.map_points[arrays.map_point_offsets[signs]]  # [n, 3]
        ax.scatter(
            pos[:, 0],
            pos[:, 1],
            marker="8",
            s=55,
            c="#7a0010",
            edgecolors="white",
            linewidths=1.2,
            zorder=6,
        )
        handles.append(
            Line2D(
                [],
                [],
                marker="8",
                ls="",
                color="#7a0010",
                markeredgecolor="white",
                markersize=8,
                label="stop sign",
            )
        )
    return handles


def _draw_signals(ax: Axes, arrays: ScenarioArrays, step: int) -> list:
    present = arrays.signal_present[step]  # [S]
    handles = []
    for state in np.unique(arrays.signal_state[step][present]):
        colour, marker = _SIGNAL_STYLE.get(int(state), ("#9e9e9e", "o"))
        sel = present & (arrays.signal_state[step] == state)
        pts = arrays.signal_stop_point[step][sel]  # [n, 3]
        ax.scatter(
            pts[:, 0],
            pts[:, 1],
            marker=marker,
            s=60,
            c=colour,
            edgecolors="black",
            linewidths=0.6,
            zorder=7,
        )
        label = f"signal: {SignalState.label_of(state).replace('_', ' ')}"
        handles.append(
            Line2D(
                [],
                [],
                marker=marker,
                ls="",
                color=colour,
                markeredgecolor="black",
                markersize=7,
                label=label,
            )
        )
    return handles


def _draw_paths(ax: Axes, arrays: ScenarioArrays, step: int, colours: list[str]) -> list:
    history, future = [], []
    hist_colours, fut_colours = [], []
    for a in range(arrays.num_objects):
        for segs, cols, sl in (
            (history, hist_colours, slice(0, step + 1)),
            (future, fut_colours, slice(step, None)),
        ):
            valid = arrays.valid[a, sl]
            pts = np.stack([arrays.x[a, sl], arrays.y[a, sl]], -1)  # [t, 2]
            # split at invalid steps so gaps are not bridged by straight lines
            runs = np.split(np.arange(len(valid)), np.flatnonzero(np.diff(valid.astype(int))) + 1)
            for run in runs:
                if len(run) >= 2 and valid[run[0]]:
                    segs.append(pts[run])
                    cols.append(colours[a])
    ax.add_collection(
        LineCollection(
            history, colors=hist_colours, linewidths=2.4, alpha=0.9, zorder=8, capstyle="round"
        )
    )
    ax.add_collection(
        LineCollection(
            future, colors=fut_colours, linewidths=1.3, alpha=0.75, linestyles=(0, (3, 2)), zorder=8
        )
    )
    return [
        Line2D([], [], color="#555555", lw=2.4, label="history"),
        Line2D([], [], color="#555555", lw=1.3, ls=(0, (3, 2)), label="future"),
    ]


def _draw_agents(ax: Axes, arrays: ScenarioArrays, step: int, colours: list[str]) -> list:
    idx = np.flatnonzero(arrays.valid[:, step])  # [N]
    boxes = (arrays.x, arrays.y, arrays.heading, arrays.length, arrays.width)
    cx, cy = box_corners(*(torch.from_numpy(v[idx, step].astype(np.float64)) for v in boxes))
    corners = torch.stack((cx, cy), dim=-1).numpy()  # [N, 4, 2]
    scored = {int(i) for i in arrays.tracks_to_predict if 0 <= i < arrays.num_objects}
    edge = ["black" if a in scored else "white" for a in idx]
    width = [1.6 if a in scored else 0.6 for a in idx]
    boxes = PatchCollection(
        [Polygon(c, closed=True) for c in corners],
        facecolor=[colours[a] for a in idx],
        edgecolor=edge,
        linewidths=width,
        alpha=0.95,
        zorder=10,
    )
    ax.add_collection(boxes)
    front = (corners[:, 0] + corners[:, 3]) / 2.0  # [N, 2] middle of the front edge
    centre = corners.mean(axis=1)  # [N, 2]
    ax.add_collection(
        LineCollection(np.stack([centre, front], 1), colors="black", linewidths=0.9, zorder=11)
    )
    handles = []
    types_present = set(arrays.object_type[idx].tolist())
    for obj_type, colour in _OBJECT_COLOUR.items():
        if obj_type in types_present:
            handles.append(Patch(facecolor=colour, edgecolor="white", label=obj_type.label))
    handles.append(Patch(facecolor=_SDC_COLOUR, edgecolor="white", label="AV (sdc)"))
    if scored:
        handles.append(
            Patch(facecolor="none", edgecolor="black", linewidth=1.6, label="to predict")
        )
    return handles


def _extent(arrays: ScenarioArrays, margin: float) -> tuple[float, float, float, float]:
    valid = arrays.valid
    if valid.any():
        xs, ys = arrays.x[valid], arrays.y[valid]
    elif len(arrays.map_points):
        xs, ys = arrays.map_points[:, 0], arrays.map_points[:, 1]
    else:
        xs, ys = np.zeros(1), np.zeros(1)
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    half = max(xs.max() - xs.min(), ys.max() - ys.min()) / 2 + margin
    return cx - half, cx + half, cy - half, cy + half


def draw_scenario(
    ax: Axes,
    arrays: ScenarioArrays,
    step: int | None = None,
    margin: float = 15.0,
    legend: bool = True,
) -> None:
    """Draw ``arrays`` at ``step`` (default: the current step) onto ``ax``.

    The view covers every valid object position of the scenario plus ``margin`` metres.

    Raises:
        RenderError: ``step`` outside the scenario or a field :func:`check_drawable` rejects.
    """
    step = arrays.current_index if step is None else step
    if not 0 <= step < arrays.num_steps:
        raise RenderError(
            f"scenario {arrays.scenario_id}: step {step} outside 0..{arrays.num_steps - 1}"
        )
    check_drawable(arrays)
    colours = [
        _OBJECT_COLOUR.get(int(t), _OBJECT_COLOUR[ObjectType.UNSET]) for t in arrays.object_type
    ]
    if 0 <= arrays.sdc_index < arrays.num_objects:
        colours[arrays.sdc_index] = _SDC_COLOUR
    handles = _draw_map(ax, arrays)
    handles += _draw_signals(ax, arrays, step)
    handles += _draw_paths(ax, arrays, step, colours)
    handles += _draw_agents(ax, arrays, step, colours)
    x0, x1, y0, y1 = _extent(arrays, margin)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_facecolor("#f7f7f5")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    t = arrays.timestamps[step] if arrays.num_steps else 0.0
    ax.set_title(
        f"scenario {arrays.scenario_id}  step {step} (t = {t:.1f} s)  "
        f"{int(arrays.valid[:, step].sum())} objects",
        fontsize=10,
    )
    if legend:
        ax.legend(
            handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
        )


def render_scenario(
    arrays: ScenarioArrays,
    path: str | os.PathLike,
    step: int | None = None,
    size: float = 10.0,
    dpi: int = 150,
) -> Path:
    """Write a top-down PNG of ``arrays`` to ``path`` atomically and return the path."""
    path = Path(path)
    fig = Figure(figsize=(size * 1.3, size), dpi=dpi)  # no pyplot: no global figure state
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    draw_scenario(ax, arrays, step)
    fig.tight_layout()
    with AtomicFile(
        path
    ) as fh:  # a file object: the format comes from path's suffix, not fh's name
        fig.savefig(fh, dpi=dpi, format=path.suffix.lstrip(".") or None)
    return path
