"""SUMO net -> WOMD static map features, built once per network and cropped per scene.

What becomes what (sumo-scenes.md §5):

* **Lanes**: every vehicle or bike lane of a normal edge, plus one lane per junction
  *connection* (the from-lane's end, the internal segments, the to-lane's start), with
  entry/exit links so the last point of a lane is the first point of each exit lane. Speed
  limits are converted to mph. Sidewalks, parking strips, crossings and walking areas are not
  lanes.
* **Road lines**: lane borders inside an edge (broken white between vehicle lanes, solid white
  next to a bike lane or parking strip) and one yellow centre line per two-way road.
* **Road edges**: the rings of one drivable-area polygon (vehicle, bike and parking lanes plus
  the junction areas minus the walking areas), oriented so the road is on the left of every
  ring, which is the winding the WOSAC off-road test expects.
* **Crosswalks**: the rectangle of each crossing lane. **Stop signs**: one per approach with
  stop (``s``) or all-way-stop (``w``) links, at the right kerb level with the stop line.

All polylines are resampled to 0.5 m. Features are stored CSR-style with ids equal to their
index, so a crop is a few vectorised mask operations.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np
import shapely
import sumolib
from shapely.geometry import LineString, Polygon
from shapely.geometry.polygon import orient

from drope_traj.sumo.network import PARKING_CLASS
from drope_traj.womd.arrays import MapKind, SignalState, csr_offsets

MPS_TO_MPH = 2.2369362920544
RESAMPLE_M = 0.5
_VEHICLE = ("passenger", "truck", "bus", "motorcycle", "delivery")
LANE_FREEWAY, LANE_SURFACE, LANE_BIKE = 1, 2, 3
LINE_BROKEN_WHITE, LINE_SOLID_WHITE, LINE_SOLID_DOUBLE_YELLOW = 1, 2, 7
LINE_BROKEN_YELLOW = 4
EDGE_BOUNDARY = 1

#: SUMO signal character -> (round head, own arrow head) WOMD lane state (sumo-scenes.md §6).
SIGNAL_CHARS = {
    "G": (SignalState.GO, SignalState.ARROW_GO),
    "g": (SignalState.GO, SignalState.GO),
    "y": (SignalState.CAUTION, SignalState.ARROW_CAUTION),
    "Y": (SignalState.CAUTION, SignalState.ARROW_CAUTION),
    "r": (SignalState.STOP, SignalState.ARROW_STOP),
    "u": (SignalState.STOP, SignalState.ARROW_STOP),
    "s": (SignalState.FLASHING_STOP, SignalState.FLASHING_STOP),
    "o": (SignalState.FLASHING_CAUTION, SignalState.FLASHING_CAUTION),
    "O": (SignalState.UNKNOWN, SignalState.UNKNOWN),
}
_CLASS_OF = {
    "G": "go",
    "g": "go",
    "y": "caution",
    "Y": "caution",
    "r": "stop",
    "u": "stop",
    "s": "stop",
    "o": "off",
    "O": "off",
}


def resample(points: np.ndarray, step: float = RESAMPLE_M) -> np.ndarray:
    """Uniform resampling of a 2-D polyline to about ``step`` metres, keeping both ends."""
    seg = np.hypot(*np.diff(points, axis=0).T)  # [n-1]
    keep = np.concatenate([[True], seg > 1e-6])
    points, seg = points[keep], seg[seg > 1e-6]
    if len(points) < 2:
        return points
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(np.ceil(cum[-1] / step)), 1)
    s = np.linspace(0.0, cum[-1], n + 1)
    return np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])], axis=1)


def _is_vehicle(lane: sumolib.net.lane.Lane) -> bool:
    return any(lane.allows(c) for c in _VEHICLE)


def _is_bike(lane: sumolib.net.lane.Lane) -> bool:
    return lane.allows("bicycle") and not _is_vehicle(lane)


def _is_parking(lane: sumolib.net.lane.Lane) -> bool:
    return lane.getPermissions() == {PARKING_CLASS}


@dataclass
class SignalLane:
    """A signal-controlled WOMD lane: which SUMO link drives it."""

    feature: int
    tls: str
    link_index: int
    arrow: bool


@dataclass
class RoadMap:
    """All map features of one net, CSR over points; feature ids equal their index."""

    kind: np.ndarray  # [M] int8 MapKind
    subtype: np.ndarray  # [M] int8
    offsets: np.ndarray  # [M + 1] int64
    points: np.ndarray  # [P, 2] float64
    speed_mph: np.ndarray  # [M] float64
    interpolating: np.ndarray  # [M] bool, True for the lanes through junctions
    entry: list[np.ndarray]  # [M] feature ids
    exit: list[np.ndarray]  # [M] feature ids
    stop_lanes: list[np.ndarray]  # [M] controlled lane ids (stop signs)
    signals: list[SignalLane]
    drivable: shapely.Geometry  # drivable area, for tests and diagnostics
    parking: list[tuple[np.ndarray, float]]  # parking strip centre lines and widths

    @property
    def num_features(self) -> int:
        return int(self.kind.shape[0])

    def counts(self) -> dict[str, int]:
        """Feature counts by kind name."""
        kinds, n = np.unique(self.kind, return_counts=True)
        return {MapKind(int(k)).label: int(c) for k, c in zip(kinds, n, strict=True)}


class _Builder:
    """Accumulates features while the net is walked; a feature's id is its index."""

    def __init__(self) -> None:
        self.kind: list[int] = []
        self.subtype: list[int] = []
        self.polys: list[np.ndarray] = []
        self.speed: list[float] = []
        self.interpolating: list[bool] = []
        self.entry: list[list[int]] = []
        self.exit: list[list[int]] = []
        self.stop_lanes: list[list[int]] = []

    def add(self, kind: int, subtype: int, pts: np.ndarray, speed_mph: float = 0.0) -> int:
        self.kind.append(kind)
        self.subtype.append(subtype)
        self.polys.append(np.asarray(pts, dtype=np.float64).reshape(-1, 2))
        self.speed.append(speed_mph)
        self.interpolating.append(False)
        self.entry.append([])
        self.exit.append([])
        self.stop_lanes.append([])
        return len(self.kind) - 1

    def road_map(
        self,
        signals: list[SignalLane],
        drivable: shapely.Geometry,
        parking: list[tuple[np.ndarray, float]],
    ) -> RoadMap:
        """The accumulated features as CSR arrays, links deduplicated and sorted."""
        lengths = np.array([len(p) for p in self.polys], dtype=np.int64)
        return RoadMap(
            kind=np.asarray(self.kind, dtype=np.int8),
            subtype=np.asarray(self.subtype, dtype=np.int8),
            offsets=csr_offsets(lengths),
            points=np.concatenate(self.polys, axis=0),
            speed_mph=np.asarray(self.speed, dtype=np.float64),
            interpolating=np.asarray(self.interpolating, dtype=bool),
            entry=[np.asarray(sorted(set(e)), dtype=np.int64) for e in self.entry],
            exit=[np.asarray(sorted(set(e)), dtype=np.int64) for e in self.exit],
            stop_lanes=[np.asarray(s, dtype=np.int64) for s in self.stop_lanes],
            signals=signals,
            drivable=drivable,
            parking=parking,
        )


def _lane_type(lane: sumolib.net.lane.Lane) -> int:
    if _is_bike(lane):
        return LANE_BIKE
    return LANE_FREEWAY if lane.getSpeed() > 25.0 else LANE_SURFACE


def _connection_shape(net: sumolib.net.Net, conn: sumolib.net.connection.Connection) -> np.ndarray:
    """From-lane end, every internal segment, to-lane start (sumo-scenes.md §5)."""
    pts = [conn.getFromLane().getShape()[-1]]
    via = conn.getViaLaneID()
    while via:
        lane = net.getLane(via)
        pts.extend(lane.getShape())
        out = lane.getOutgoing()
        via = out[0].getViaLaneID() if out else ""
    pts.append(conn.getToLane().getShape()[0])
    return np.asarray(pts, dtype=np.float64)


def _arrow_links(net: sumolib.net.Net) -> set[tuple[str, int]]:
    """Turn links whose signal class differs from every through link of their approach in
    some phase: those have their own (arrow) head."""
    arrows: set[tuple[str, int]] = set()
    for tls in net.getTrafficLights():
        phases = [ph.state for prog in tls.getPrograms().values() for ph in prog.getPhases()]
        by_edge: dict[str, list[tuple[int, str]]] = {}
        for from_lane, _, idx in tls.getConnections():
            for c in from_lane.getOutgoing():
                if c.getTLLinkIndex() == idx and c.getTLSID() == tls.getID():
                    by_edge.setdefault(from_lane.getEdge().getID(), []).append(
                        (idx, c.getDirection())
                    )
        for links in by_edge.values():
            through = [i for i, d in links if d == "s"]
            for i, d in links:
                if d not in ("l", "L", "r", "R", "t") or not through:
                    continue
                for st in phases:
                    if i < len(st) and all(
                        _CLASS_OF[st[i]] != _CLASS_OF[st[j]] for j in through if j < len(st)
                    ):
                        arrows.add((tls.getID(), i))
                        break
    return arrows


def _drivable_area(net: sumolib.net.Net) -> shapely.Geometry:
    """Union of vehicle/bike/parking lanes and junction areas minus walking areas."""
    pieces = []
    walking = [
        Polygon(e.getLanes()[0].getShape())
        for e in net.getEdges(withInternal=True)
        if e.getFunction() == "walkingarea" and len(e.getLanes()[0].getShape()) >= 3
    ]
    walk_union = shapely.union_all([w.buffer(0) for w in walking]) if walking else None
    for edge in net.getEdges(withInternal=True):
        if edge.getFunction() not in ("", "internal"):
            continue
        for lane in edge.getLanes():
            if not (_is_vehicle(lane) or _is_bike(lane) or _is_parking(lane)):
                continue
            shape = lane.getShape()
            if len(shape) >= 2 and LineString(shape).length > 1e-3:
                pieces.append(LineString(shape).buffer(lane.getWidth() / 2, cap_style="flat"))
    for node in net.getNodes():
        shape = node.getShape()
        if len(shape) < 3:
            continue
        poly = Polygon(shape).buffer(0)
        if walk_union is not None:
            poly = poly.difference(walk_union)
        pieces.append(poly.buffer(-0.4).buffer(0.4))
    union = shapely.union_all([p.buffer(0.05) for p in pieces if not p.is_empty]).buffer(-0.05)
    return union


def _parking_strips(normal: list[sumolib.net.edge.Edge]) -> list[tuple[np.ndarray, float]]:
    """Centre line and width of every parking strip (not a map feature: cars get parked on them)."""
    return [
        (np.asarray(lane.getShape()), lane.getWidth())
        for edge in normal
        for lane in edge.getLanes()
        if not (_is_vehicle(lane) or _is_bike(lane)) and _is_parking(lane)
    ]


def _add_edge_lanes(b: _Builder, normal: list[sumolib.net.edge.Edge]) -> dict[str, int]:
    """One lane per vehicle or bike lane of a normal edge; returns SUMO lane id -> feature."""
    lane_feature: dict[str, int] = {}
    for edge in normal:
        for lane in edge.getLanes():
            if _is_vehicle(lane) or _is_bike(lane):
                lane_feature[lane.getID()] = b.add(
                    MapKind.LANE,
                    _lane_type(lane),
                    resample(np.asarray(lane.getShape())),
                    lane.getSpeed() * MPS_TO_MPH,
                )
    return lane_feature


_Link = tuple[sumolib.net.edge.Edge, int, sumolib.net.connection.Connection, int]


def _links(normal: list[sumolib.net.edge.Edge], lane_feature: dict[str, int]) -> Iterator[_Link]:
    """``(edge, from feature, connection, to feature)`` of every connection between lanes that
    are features, in a fixed order (edges, their lanes, connections by to-lane id)."""
    for edge in normal:
        for lane in edge.getLanes():
            src = lane_feature.get(lane.getID())
            if src is None:
                continue
            for conn in sorted(lane.getOutgoing(), key=lambda c: c.getToLane().getID()):
                dst = lane_feature.get(conn.getToLane().getID())
                if dst is not None:
                    yield edge, src, conn, dst


def _add_junction_lanes(
    b: _Builder,
    net: sumolib.net.Net,
    normal: list[sumolib.net.edge.Edge],
    lane_feature: dict[str, int],
) -> list[SignalLane]:
    """Entry/exit links between edge lanes, and one lane per connection through a junction;
    returns the signal-controlled ones."""
    arrows = _arrow_links(net)
    signals: list[SignalLane] = []
    for _, src, conn, dst in _links(normal, lane_feature):
        if not conn.getViaLaneID():
            b.exit[src].append(dst)
            b.entry[dst].append(src)
            continue
        via_lane = net.getLane(conn.getViaLaneID())
        m = b.add(
            MapKind.LANE,
            b.subtype[src],
            resample(_connection_shape(net, conn)),
            via_lane.getSpeed() * MPS_TO_MPH,
        )
        b.interpolating[m] = True
        b.entry[m].append(src)
        b.exit[m].append(dst)
        b.exit[src].append(m)
        b.entry[dst].append(m)
        if conn.getTLSID():
            signals.append(
                SignalLane(
                    m,
                    conn.getTLSID(),
                    conn.getTLLinkIndex(),
                    (conn.getTLSID(), conn.getTLLinkIndex()) in arrows,
                )
            )
    return signals


def _add_border(b: _Builder, lane: sumolib.net.lane.Lane, kind: int) -> None:
    """A road line along the left border of ``lane`` (skipped where the offset is degenerate)."""
    border = LineString(lane.getShape()).offset_curve(lane.getWidth() / 2)
    if not border.is_empty and border.geom_type == "LineString":
        b.add(MapKind.ROAD_LINE, kind, resample(np.asarray(border.coords)))


def _add_road_lines(b: _Builder, normal: list[sumolib.net.edge.Edge]) -> None:
    """Lane borders inside each edge, and one yellow centre line per two-way road."""
    for edge in normal:
        lanes = edge.getLanes()
        for lo, hi in pairwise(lanes):
            road = [_is_vehicle(x) or _is_bike(x) for x in (lo, hi)]
            if not road[1] or not (road[0] or _is_parking(lo)):
                continue
            _add_border(
                b,
                lo,
                LINE_BROKEN_WHITE if _is_vehicle(lo) and _is_vehicle(hi) else LINE_SOLID_WHITE,
            )
        opposite = [
            e for e in edge.getToNode().getOutgoing() if e.getToNode() == edge.getFromNode()
        ]
        if opposite and edge.getID() < opposite[0].getID() and lanes and _is_vehicle(lanes[-1]):
            n_vehicle = sum(_is_vehicle(x) for x in lanes)
            _add_border(
                b, lanes[-1], LINE_SOLID_DOUBLE_YELLOW if n_vehicle >= 2 else LINE_BROKEN_YELLOW
            )


def _add_road_edges(b: _Builder, area: shapely.Geometry) -> None:
    """The rings of the drivable area, road on the left (counter-clockwise outside, clockwise
    holes), small slivers dropped."""
    polys = list(getattr(area, "geoms", [area]))
    for poly in polys:
        if poly.is_empty or poly.area < 2.0:
            continue
        poly = orient(poly, 1.0)
        rings = [poly.exterior] + [r for r in poly.interiors if Polygon(r).area >= 2.0]
        for ring in rings:
            b.add(MapKind.ROAD_EDGE, EDGE_BOUNDARY, resample(np.asarray(ring.coords)))


def _add_crosswalks(b: _Builder, net: sumolib.net.Net) -> None:
    """The rectangle of each crossing lane, by crossing id."""
    crossings = [e for e in net.getEdges(withInternal=True) if e.getFunction() == "crossing"]
    for edge in sorted(crossings, key=lambda e: e.getID()):
        for lane in edge.getLanes():
            shape = np.asarray(lane.getShape())
            p0, p1 = shape[0], shape[-1]
            d = (p1 - p0) / max(np.linalg.norm(p1 - p0), 1e-9)
            n = np.array([-d[1], d[0]]) * lane.getWidth() / 2
            b.add(MapKind.CROSSWALK, 0, np.stack([p0 - n, p1 - n, p1 + n, p0 + n]))


def _add_stop_signs(
    b: _Builder,
    net: sumolib.net.Net,
    normal: list[sumolib.net.edge.Edge],
    lane_feature: dict[str, int],
) -> None:
    """One stop sign per approach with stop (``s``) or all-way-stop (``w``) links, at the right
    kerb level with the stop line, controlling the approach's lanes."""
    stop_edges: dict[str, set[int]] = {}
    for edge, src, conn, _ in _links(normal, lane_feature):
        if conn.getState() in ("s", "w"):
            stop_edges.setdefault(edge.getID(), set()).add(src)
    for edge_id in sorted(stop_edges):
        edge = net.getEdge(edge_id)
        kerb = next(x for x in edge.getLanes() if _is_vehicle(x) or _is_bike(x))
        shape = np.asarray(kerb.getShape())
        d = shape[-1] - shape[-2]
        d /= max(np.linalg.norm(d), 1e-9)
        right = np.array([d[1], -d[0]])
        m = b.add(MapKind.STOP_SIGN, 0, shape[-1] + right * (kerb.getWidth() / 2 + 0.5))
        b.stop_lanes[m] = sorted(stop_edges[edge_id])


def build_road_map(net_path: Path) -> RoadMap:
    """Extract every map feature of a net (see the module docstring), kind by kind.

    The order of the builders fixes the feature ids: edge lanes, junction lanes, road lines,
    road edges, crosswalks, stop signs.
    """
    if not Path(net_path).exists():
        raise FileNotFoundError(f"net file {net_path} does not exist")
    net = sumolib.net.readNet(
        str(net_path), withInternal=True, withPedestrianConnections=True, withPrograms=True
    )
    normal = sorted((e for e in net.getEdges() if e.getFunction() == ""), key=lambda e: e.getID())
    b = _Builder()
    lane_feature = _add_edge_lanes(b, normal)
    signals = _add_junction_lanes(b, net, normal, lane_feature)
    _add_road_lines(b, normal)
    drivable = _drivable_area(net)
    _add_road_edges(b, drivable)
    _add_crosswalks(b, net)
    _add_stop_signs(b, net, normal, lane_feature)
    return b.road_map(signals, drivable, _parking_strips(normal))


@dataclass
class MapCrop:
    """The ``ScenarioArrays`` map fields of one scene, plus its signal lanes."""

    fields: dict[str, np.ndarray]
    signals: list[SignalLane]


def _csr(name: str, lists: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Ragged int lists as the ``ScenarioArrays`` pair ``<name>_offsets [F + 1]``, ``<name>``."""
    lengths = np.array([len(v) for v in lists], dtype=np.int64)
    values = np.concatenate(lists).astype(np.int64) if lists else np.zeros(0, np.int64)
    return {f"{name}_offsets": csr_offsets(lengths), name: values}


def crop_map(
    road: RoadMap,
    box: tuple[float, float, float, float],
    cx: float,
    cy: float,
    signal_radius: float,
) -> MapCrop:
    """Features inside ``box = (x0, y0, x1, y1)``.

    Lanes, crosswalks and stop signs with any point inside are kept whole; road lines and road
    edges are cut into the runs of consecutive points inside the box (keeping their direction),
    and every run after the first of a feature gets a fresh id above the net's ids. Lane links
    to features outside the crop are dropped so every reference resolves. Signal states are
    reported for the kept lanes whose stop line lies within ``signal_radius`` of the centre,
    like the signals an AV observes (the real WOMD sample lists 12).
    """
    pts = road.points  # [P, 2]
    inside = (
        (pts[:, 0] >= box[0])
        & (pts[:, 0] <= box[2])
        & (pts[:, 1] >= box[1])
        & (pts[:, 1] <= box[3])
    )  # [P]
    feat = np.repeat(np.arange(road.num_features), np.diff(road.offsets))  # [P]
    whole_kind = np.isin(road.kind, (MapKind.LANE, MapKind.CROSSWALK, MapKind.STOP_SIGN))
    whole = np.unique(feat[inside & whole_kind[feat]])
    keep = np.zeros(road.num_features, dtype=bool)
    keep[whole] = True

    ids: list[int] = []
    sources: list[int] = []  # the net feature each output feature comes from
    polys: list[np.ndarray] = []
    for m in whole:
        ids.append(int(m))
        sources.append(int(m))
        polys.append(pts[road.offsets[m] : road.offsets[m + 1]])

    cut_mask = inside & ~whole_kind[feat]
    idx = np.flatnonzero(cut_mask)
    runs: list[tuple[int, np.ndarray]] = []
    if len(idx):
        breaks = np.flatnonzero((np.diff(idx) != 1) | (np.diff(feat[idx]) != 0)) + 1
        for run in np.split(idx, breaks):
            if len(run) >= 2:
                runs.append((int(feat[run[0]]), pts[run]))
    next_id = road.num_features
    seen: set[int] = set()
    for m, p in runs:
        if m in seen:
            ids.append(next_id)
            next_id += 1
        else:
            ids.append(m)
            seen.add(m)
        sources.append(m)
        polys.append(p)

    src = np.asarray(sources, dtype=np.int64)  # [M']
    order = np.lexsort((np.asarray(ids), road.kind[src]))
    src, polys = src[order], [polys[i] for i in order]
    out_ids = np.asarray(ids, dtype=np.int64)[order]
    is_lane = road.kind[src] == MapKind.LANE

    def kept(v: np.ndarray) -> np.ndarray:
        return v[keep[v]] if len(v) else v

    entry = [
        kept(road.entry[m]) if lane else np.zeros(0, np.int64)
        for m, lane in zip(src, is_lane, strict=True)
    ]
    exit_ = [
        kept(road.exit[m]) if lane else np.zeros(0, np.int64)
        for m, lane in zip(src, is_lane, strict=True)
    ]
    stops = [kept(road.stop_lanes[m]) for m in src]
    lengths = np.array([len(p) for p in polys], dtype=np.int64)
    points = np.zeros((int(lengths.sum()), 3), dtype=np.float64)
    if len(polys):
        points[:, :2] = np.concatenate(polys, axis=0)
    fields = dict(
        map_id=out_ids,
        map_kind=road.kind[src].astype(np.int8),
        map_subtype=road.subtype[src].astype(np.int8),
        map_point_offsets=csr_offsets(lengths),
        map_points=points,
        lane_speed_limit_mph=np.where(is_lane, road.speed_mph[src], 0.0),
        lane_interpolating=road.interpolating[src] & is_lane,
        **_csr("lane_entry", entry),
        **_csr("lane_exit", exit_),
        **_csr("stop_sign_lane", stops),
    )

    def near(sig: SignalLane) -> bool:
        p0 = pts[road.offsets[sig.feature]]
        return bool(np.hypot(p0[0] - cx, p0[1] - cy) <= signal_radius)

    signals = sorted(
        (s for s in road.signals if keep[s.feature] and near(s)), key=lambda s: s.feature
    )
    return MapCrop(fields, signals)
