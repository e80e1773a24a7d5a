"""Cutting 9.1 s windows out of a simulation and converting them to ``ScenarioArrays``.

Conventions (WOMD, womd-format.md §3; SUMO facts from sumo-scenes.md §4.2):

* 91 steps at 10 Hz, current index 10, timestamps from 0.
* SUMO reports the **front bumper** and an angle in degrees clockwise from north. The heading
  is ``radians(90 - angle)`` and the box centre lies ``length / 2`` behind the front along it
  (exact, because SUMO's angle is the back-to-front chord). Pedestrians are points: their
  position is the centre.
* Velocity is the backward difference of box centres, ``(c[t] - c[t-1]) / 0.1`` (what the real
  WOMD sample matches), falling back to ``speed * (cos h, sin h)`` when the previous step is
  missing. One step before the window is read so that step 0 has a difference too.
* An object is valid exactly where SUMO had it: objects entering or leaving mid-window (and
  teleport gaps) are invalid there. Pedestrian/bicycle jumps on walking areas are smoothed over
  ±0.5 s, or made invalid where no smoothing anchor exists; pedestrian states that SUMO puts
  on the carriageway outside crossings are invalid too (see ``pedestrians_on_carriageway``).
* Parked cars are static objects on the parking strips, valid at every step.
* SDC: a passenger car valid through the window that travels, with enough neighbours; several
  SDCs per window, at least ``sdc_separation_m`` apart. Tracks are the objects that come within
  ``radius_m`` of the SDC; tracks_to_predict are up to 8 moving objects valid through the
  window within 50 m, vulnerable road users first, as in WOMD.
* Windows in which traffic is jammed are dropped.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from drope_traj.core.layout import WOMD_CURRENT_INDEX, WOMD_DT, WOMD_NUM_STEPS
from drope_traj.sumo.config import WindowConfig
from drope_traj.sumo.demand import SDC_TYPES, VTYPES
from drope_traj.sumo.roadmap import SIGNAL_CHARS, RoadMap, crop_map
from drope_traj.sumo.simulate import Fcd, SignalSwitches
from drope_traj.womd.arrays import MapKind, ObjectType, ScenarioArrays

PREDICT_RADIUS_M = 50.0
PREDICT_MIN_TRAVEL_M = 2.0
JUMP_SLACK_M = 0.3
SMOOTH_STEPS = 5
STOPPED_MPS = 0.5
PARKED_SIZES = ("sedan", "suv", "van")
PARK_SLOT_M = 6.5
MAP_MARGIN_M = 30.0
PED_CROSSING_GROW_M = 1.0
PED_KERB_TOLERANCE_M = 0.3


@dataclass
class Objects:
    """Per-object constants of one simulation: SUMO objects first, then parked cars.

    Shapes: O objects.
    """

    object_type: np.ndarray  # [O] int8
    length: np.ndarray  # [O] float32
    width: np.ndarray  # [O] float32
    height: np.ndarray  # [O] float32
    sdc_ok: np.ndarray  # [O] bool, may be the SDC
    names: list[str]  # [O]


@dataclass
class Parked:
    """Static parked cars. Shapes: N cars."""

    x: np.ndarray  # [N]
    y: np.ndarray  # [N]
    heading: np.ndarray  # [N]
    kind: list[str]  # [N] vType id giving the box


@dataclass
class WindowStats:
    """What happened to the windows of one simulation."""

    windows: int = 0
    jammed: int = 0
    no_sdc: int = 0
    mean_speed_sum: float = 0.0

    @property
    def mean_speed(self) -> float:
        """Mean vehicle speed over the windows looked at (m/s)."""
        return self.mean_speed_sum / max(self.windows, 1)


def place_parked_cars(road: RoadMap, occupancy: float, rng: np.random.Generator) -> Parked:
    """Fill a share of the parking-strip slots along each strip's centre line, keeping clear
    of the strip ends (crossings and junction corners)."""
    xs, ys, hs, kinds = [], [], [], []
    for shape, _width in road.parking:
        seg = np.hypot(*np.diff(shape, axis=0).T)  # [n-1]
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        n_slots = int((cum[-1] - 10.0) // PARK_SLOT_M)
        for k in range(max(n_slots, 0)):
            if rng.random() >= occupancy:
                continue
            s = 5.0 + PARK_SLOT_M * (k + 0.5) + rng.uniform(-0.4, 0.4)
            i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
            d = (shape[i + 1] - shape[i]) / max(seg[i], 1e-9)
            p = shape[i] + d * (s - cum[i])
            xs.append(p[0])
            ys.append(p[1])
            hs.append(np.arctan2(d[1], d[0]) + rng.normal(0, 0.02))
            kinds.append(PARKED_SIZES[int(rng.choice(3, p=[0.55, 0.3, 0.15]))])
    return Parked(np.asarray(xs), np.asarray(ys), np.asarray(hs), kinds)


def object_table(fcd: Fcd, parked: Parked) -> Objects:
    """Types and boxes of every object, looked up by FCD type (FCD has no sizes)."""
    types = list(fcd.types) + parked.kind
    vt = [VTYPES[t] for t in types]
    n_sim = len(fcd.types)
    return Objects(
        object_type=np.asarray([v.object_type for v in vt], dtype=np.int8),
        length=np.asarray([v.length for v in vt], dtype=np.float32),
        width=np.asarray([v.width for v in vt], dtype=np.float32),
        height=np.asarray([v.height for v in vt], dtype=np.float32),
        sdc_ok=np.asarray([i < n_sim and t in SDC_TYPES for i, t in enumerate(types)]),
        names=list(fcd.names) + [f"parked{j}" for j in range(len(parked.kind))],
    )


def centres_and_headings(fcd: Fcd, objects: Objects) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Box centres and headings of every FCD record. Shapes: ``[R]`` each."""
    heading = np.deg2rad(90.0 - fcd.angle)
    heading = np.arctan2(np.sin(heading), np.cos(heading))  # [R]
    half = np.where(
        objects.object_type[fcd.obj] == ObjectType.PEDESTRIAN, 0.0, objects.length[fcd.obj] / 2.0
    )  # [R]
    return fcd.x - half * np.cos(heading), fcd.y - half * np.sin(heading), heading


def pedestrians_on_carriageway(
    fcd: Fcd, objects: Objects, cx: np.ndarray, cy: np.ndarray, road: RoadMap
) -> np.ndarray:
    """Pedestrian records on the drivable area away from any crossing. Shape: ``[R]`` bool.

    SUMO's striping model walks pedestrians along straight lines across walking areas, which at
    sharp corners cuts across the carriageway; those states are artefacts, not jaywalking, and
    are made invalid (the WOMD way of saying "not observed").
    """
    ped = objects.object_type[fcd.obj] == ObjectType.PEDESTRIAN  # [R]
    out = np.zeros(len(fcd.obj), dtype=bool)
    if not ped.any():
        return out
    crossings = [
        Polygon(road.points[road.offsets[m] : road.offsets[m + 1]]).buffer(PED_CROSSING_GROW_M)
        for m in np.flatnonzero(road.kind == MapKind.CROSSWALK)
    ]
    forbidden = road.drivable.buffer(-PED_KERB_TOLERANCE_M)
    if crossings:
        forbidden = forbidden.difference(shapely.union_all(crossings))
    shapely.prepare(forbidden)
    idx = np.flatnonzero(ped)
    out[idx] = shapely.contains_xy(forbidden, cx[idx], cy[idx])
    return out


@dataclass
class Window:
    """Dense states of the objects present in one window (T = 92: one step of lead-in).

    Shapes: W objects, T steps.
    """

    obj: np.ndarray  # [W] object index
    x: np.ndarray  # [W, T]
    y: np.ndarray  # [W, T]
    heading: np.ndarray  # [W, T]
    speed: np.ndarray  # [W, T]
    valid: np.ndarray  # [W, T]


def dense_window(
    fcd: Fcd,
    cx: np.ndarray,
    cy: np.ndarray,
    heading: np.ndarray,
    usable: np.ndarray,
    first: int,
    parked: Parked,
    n_sim: int,
) -> Window:
    """Scatter the records of steps ``first-1 .. first+90`` into dense arrays; records with
    ``usable`` False (``[R]`` bool) stay invalid."""
    t_len = WOMD_NUM_STEPS + 1
    sl = fcd.step_slice(first - 1, first + WOMD_NUM_STEPS - 1)
    obj = fcd.obj[sl]
    uniq, local = np.unique(obj, return_inverse=True)
    t = fcd.step[sl] - (first - 1)
    n_park = len(parked.kind)
    w = len(uniq) + n_park
    x = np.zeros((w, t_len))
    y = np.zeros((w, t_len))
    h = np.zeros((w, t_len))
    sp = np.zeros((w, t_len))
    valid = np.zeros((w, t_len), dtype=bool)
    x[local, t], y[local, t], h[local, t] = cx[sl], cy[sl], heading[sl]
    sp[local, t] = fcd.speed[sl]
    valid[local, t] = usable[sl]
    if n_park:
        x[len(uniq) :] = parked.x[:, None]
        y[len(uniq) :] = parked.y[:, None]
        h[len(uniq) :] = parked.heading[:, None]
        valid[len(uniq) :] = True
    idx = np.concatenate([uniq.astype(np.int64), n_sim + np.arange(n_park)])
    return Window(idx, x, y, h, sp, valid)


def smooth_jumps(win: Window) -> int:
    """Spread position jumps (walking-area artefacts) over ±0.5 s; returns how many."""
    step = np.hypot(np.diff(win.x, axis=1), np.diff(win.y, axis=1))  # [W, T-1]
    both = win.valid[:, 1:] & win.valid[:, :-1]
    jumps = np.argwhere(both & (step > win.speed[:, 1:] * WOMD_DT + JUMP_SLACK_M))
    t_len = win.x.shape[1]
    for a, k in jumps:
        t = k + 1
        lo, hi = t - SMOOTH_STEPS - 1, t + SMOOTH_STEPS
        if lo >= 0 and hi < t_len and win.valid[a, lo : hi + 1].all():
            frac = np.linspace(0.0, 1.0, hi - lo + 1)
            win.x[a, lo : hi + 1] = win.x[a, lo] + frac * (win.x[a, hi] - win.x[a, lo])
            win.y[a, lo : hi + 1] = win.y[a, lo] + frac * (win.y[a, hi] - win.y[a, lo])
        else:
            win.valid[a, t] = False
    return len(jumps)


def velocities(win: Window) -> tuple[np.ndarray, np.ndarray]:
    """Backward-difference velocities of the 91 window steps. Shapes: ``[W, 91]`` each."""
    vx = np.diff(win.x, axis=1) / WOMD_DT
    vy = np.diff(win.y, axis=1) / WOMD_DT
    prev = win.valid[:, :-1] & win.valid[:, 1:]
    h, sp = win.heading[:, 1:], win.speed[:, 1:]
    return np.where(prev, vx, sp * np.cos(h)), np.where(prev, vy, sp * np.sin(h))


def is_jammed(win: Window, objects: Objects, n_sim: int, cfg: WindowConfig) -> tuple[bool, float]:
    """Jam test on the moving traffic (parked cars excluded); also returns the mean speed."""
    vehicle = (objects.object_type[win.obj] == ObjectType.VEHICLE) & (win.obj < n_sim)
    sp = win.speed[vehicle][win.valid[vehicle]]
    if sp.size == 0:
        return True, 0.0
    mean = float(sp.mean())
    stopped = float((sp < STOPPED_MPS).mean())
    return mean < cfg.jam_mean_speed_mps or stopped > cfg.jam_stopped_share, mean


def choose_sdcs(
    win: Window, objects: Objects, cfg: WindowConfig, rng: np.random.Generator
) -> list[int]:
    """Window rows of the SDCs: valid cars that travel, with neighbours, spread apart."""
    x, y, v = win.x[:, 1:], win.y[:, 1:], win.valid[:, 1:]
    c = WOMD_CURRENT_INDEX
    travel = np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)).sum(axis=1)  # [W]
    cand = np.flatnonzero(objects.sdc_ok[win.obj] & v.all(axis=1) & (travel > cfg.min_sdc_travel_m))
    if not len(cand):
        return []
    now = np.flatnonzero(v[:, c])
    d = np.hypot(x[cand, c, None] - x[None, now, c], y[cand, c, None] - y[None, now, c])
    cand = cand[(d <= cfg.radius_m).sum(axis=1) - 1 >= cfg.min_neighbours]
    chosen: list[int] = []
    for i in rng.permutation(cand):
        if len(chosen) >= cfg.max_sdcs_per_window:
            break
        if all(
            np.hypot(x[i, c] - x[j, c], y[i, c] - y[j, c]) >= cfg.sdc_separation_m for j in chosen
        ):
            chosen.append(int(i))
    return chosen


def scene_id(*parts: object) -> str:
    """A stable 16-hex-character scenario id (Python's hash() is salted per process)."""
    return hashlib.blake2b("/".join(map(str, parts)).encode(), digest_size=8).hexdigest()


def predict_difficulty(x: np.ndarray, y: np.ndarray, vx: float, vy: float) -> int:
    """LEVEL_2 when constant velocity from the current step misses the end by over 5 m."""
    horizon = (WOMD_NUM_STEPS - 1 - WOMD_CURRENT_INDEX) * WOMD_DT
    ex, ey = x[WOMD_CURRENT_INDEX] + vx * horizon, y[WOMD_CURRENT_INDEX] + vy * horizon
    return 2 if np.hypot(ex - x[-1], ey - y[-1]) > 5.0 else 1


def map_box(
    x: np.ndarray, y: np.ndarray, valid: np.ndarray, cx: float, cy: float, cfg: WindowConfig
) -> tuple[float, float, float, float]:
    """The map crop: ``±map_half_size_m`` around the SDC, grown to hold every track with a
    margin, so no object ever leaves the mapped area (the off-road sign comes from the nearest
    road edge, which a too-tight crop can flip). Shapes: ``x, y, valid`` are ``[A, T]``."""
    h, m = cfg.map_half_size_m, MAP_MARGIN_M
    xs, ys = x[valid], y[valid]
    return (
        min(cx - h, xs.min() - m),
        min(cy - h, ys.min() - m),
        max(cx + h, xs.max() + m),
        max(cy + h, ys.max() + m),
    )


def window_scenario(
    win: Window,
    vx: np.ndarray,
    vy: np.ndarray,
    sdc: int,
    objects: Objects,
    road: RoadMap,
    signals: SignalSwitches,
    first: int,
    cfg: WindowConfig,
    scenario_id: str,
) -> ScenarioArrays:
    """One scenario around window row ``sdc``."""
    x, y, h, valid = win.x[:, 1:], win.y[:, 1:], win.heading[:, 1:], win.valid[:, 1:]
    c = WOMD_CURRENT_INDEX
    dist = np.hypot(x - x[sdc], y - y[sdc])  # [W, T]
    min_d = np.where(valid, dist, np.inf).min(axis=1)  # [W]
    near = np.flatnonzero(min_d <= cfg.radius_m)
    near = near[np.argsort(min_d[near], kind="stable")][: cfg.max_tracks]
    rows = near[np.argsort(win.obj[near], kind="stable")]  # tracks in object-id order
    oidx = win.obj[rows]
    otype = objects.object_type[oidx]

    moving = np.hypot(x[rows, -1] - x[rows, 0], y[rows, -1] - y[rows, 0]) > PREDICT_MIN_TRAVEL_M
    cand = np.flatnonzero(
        valid[rows].all(axis=1) & moving & (rows != sdc) & (dist[rows, c] <= PREDICT_RADIUS_M)
    )
    vru = np.isin(otype[cand], (ObjectType.PEDESTRIAN, ObjectType.CYCLIST))
    cand = cand[np.lexsort((dist[rows[cand], c], ~vru))][: cfg.max_tracks_to_predict]
    difficulty = [
        predict_difficulty(x[rows[k]], y[rows[k]], vx[rows[k], c], vy[rows[k], c]) for k in cand
    ]

    crop = crop_map(
        road,
        map_box(x[rows], y[rows], valid[rows], x[sdc, c], y[sdc, c], cfg),
        float(x[sdc, c]),
        float(y[sdc, c]),
        cfg.signal_radius_m,
    )
    s = len(crop.signals)
    state = np.zeros((WOMD_NUM_STEPS, s), dtype=np.int8)
    stop = np.zeros((WOMD_NUM_STEPS, s, 3))
    for j, sig in enumerate(crop.signals):
        p0 = road.points[road.offsets[sig.feature]]
        stop[:, j, :2] = p0
        for t in range(WOMD_NUM_STEPS):
            st = signals.state_at(sig.tls, first + t)
            if st is not None and sig.link_index < len(st):
                state[t, j] = SIGNAL_CHARS[st[sig.link_index]][int(sig.arrow)]

    box = (objects.length[oidx], objects.width[oidx], objects.height[oidx])
    return ScenarioArrays(
        scenario_id=scenario_id,
        timestamps=np.arange(WOMD_NUM_STEPS, dtype=np.float64) * WOMD_DT,
        current_index=c,
        sdc_index=int(np.flatnonzero(rows == sdc)[0]),
        object_id=(oidx + 1).astype(np.int64),
        object_type=otype.astype(np.int8),
        x=np.where(valid[rows], x[rows], 0.0),
        y=np.where(valid[rows], y[rows], 0.0),
        z=np.where(valid[rows], np.repeat(box[2][:, None] / 2.0, WOMD_NUM_STEPS, axis=1), 0.0),
        length=np.where(valid[rows], np.repeat(box[0][:, None], WOMD_NUM_STEPS, axis=1), 0).astype(
            np.float32
        ),
        width=np.where(valid[rows], np.repeat(box[1][:, None], WOMD_NUM_STEPS, axis=1), 0).astype(
            np.float32
        ),
        height=np.where(valid[rows], np.repeat(box[2][:, None], WOMD_NUM_STEPS, axis=1), 0).astype(
            np.float32
        ),
        heading=np.where(valid[rows], h[rows], 0.0).astype(np.float32),
        vx=np.where(valid[rows], vx[rows], 0.0).astype(np.float32),
        vy=np.where(valid[rows], vy[rows], 0.0).astype(np.float32),
        valid=valid[rows].copy(),
        tracks_to_predict=cand.astype(np.int64),
        predict_difficulty=np.asarray(difficulty, dtype=np.int8),
        objects_of_interest=np.zeros(0, dtype=np.int64),
        signal_lane_id=np.asarray([sig.feature for sig in crop.signals], dtype=np.int64),
        signal_present=np.ones((WOMD_NUM_STEPS, s), dtype=bool),
        signal_state=state,
        signal_stop_point=stop,
        **crop.fields,
    )


def iter_scenes(
    fcd: Fcd,
    signals: SignalSwitches,
    road: RoadMap,
    parked: Parked,
    cfg: WindowConfig,
    rng: np.random.Generator,
    sim_key: str,
    stats: WindowStats,
) -> Iterator[ScenarioArrays]:
    """Scenes of one simulation in time order (windows every ``window_stride_s``)."""
    objects = object_table(fcd, parked)
    n_sim = len(fcd.names)
    cx, cy, heading = centres_and_headings(fcd, objects)
    usable = ~pedestrians_on_carriageway(fcd, objects, cx, cy, road)
    stride = int(round(cfg.window_stride_s / WOMD_DT))
    first = max(int(round(cfg.warmup_s / WOMD_DT)), int(fcd.step[0]) + 1) if len(fcd.step) else 0
    last = int(fcd.step[-1]) if len(fcd.step) else -1
    while first + WOMD_NUM_STEPS - 1 <= last:
        win = dense_window(fcd, cx, cy, heading, usable, first, parked, n_sim)
        stats.windows += 1
        jammed, mean_speed = is_jammed(win, objects, n_sim, cfg)
        stats.mean_speed_sum += mean_speed
        if jammed:
            stats.jammed += 1
        else:
            smooth_jumps(win)
            vx, vy = velocities(win)
            sdcs = choose_sdcs(win, objects, cfg, rng)
            stats.no_sdc += not sdcs
            for sdc in sdcs:
                sid = scene_id(sim_key, first, objects.names[win.obj[sdc]])
                yield window_scenario(win, vx, vy, sdc, objects, road, signals, first, cfg, sid)
        first += stride
