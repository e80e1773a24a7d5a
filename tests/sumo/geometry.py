"""Geometry helpers for the plausibility tests, written from the WOMD arrays alone."""

from __future__ import annotations

import numpy as np
from shapely import contains_xy, union_all
from shapely.geometry import Polygon

from drope_traj.womd.arrays import MapKind, ScenarioArrays


def segments(scene: ScenarioArrays, kind: int, subtype: int | None = None) -> np.ndarray:
    """All consecutive-point segments of features of one kind. Shape: ``[S, 2, 2]``."""
    out = []
    for m in np.flatnonzero(scene.map_kind == kind):
        if subtype is not None and scene.map_subtype[m] != subtype:
            continue
        p = scene.polyline(m)[:, :2]
        if len(p) >= 2:
            out.append(np.stack([p[:-1], p[1:]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 2))


def point_segment_distance(points: np.ndarray, segs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point to every segment and the closest-point parameter.

    Shapes: points ``[N, 2]``, segs ``[S, 2, 2]`` -> ``[N, S]`` each.
    """
    a, b = segs[None, :, 0], segs[None, :, 1]  # [1, S, 2]
    ab = b - a
    t = np.clip(((points[:, None] - a) * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0, 1)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None] - closest, axis=-1), t


def on_road(scene: ScenarioArrays, points: np.ndarray) -> np.ndarray:
    """WOSAC-style off-road test: the nearest road-edge segment has the road on its left, so a
    point to the left of it (positive cross product) is on the road. Shape: ``[N]`` bool."""
    segs = segments(scene, MapKind.ROAD_EDGE)
    dist, _ = point_segment_distance(points, segs)
    k = dist.argmin(axis=1)
    a, b = segs[k, 0], segs[k, 1]
    ab, ap = b - a, points - a
    cross = ab[:, 0] * ap[:, 1] - ab[:, 1] * ap[:, 0]
    return cross > 0


def inside_polygons(
    scene: ScenarioArrays, kind: int, points: np.ndarray, grow: float
) -> np.ndarray:
    """Points inside any polygon feature of ``kind`` grown by ``grow`` metres. Shape: ``[N]``."""
    polys = [
        Polygon(scene.polyline(m)[:, :2]).buffer(grow)
        for m in np.flatnonzero(scene.map_kind == kind)
    ]
    if not polys:
        return np.zeros(len(points), dtype=bool)
    return contains_xy(union_all(polys), points[:, 0], points[:, 1])
