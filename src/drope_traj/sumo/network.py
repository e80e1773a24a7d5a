"""Random road networks: netgenerate, per-road and per-junction randomisation, netconvert.

``netgenerate`` draws the topology (grid, spider or random). Its plain XML is then edited in
Python, because netgenerate's own ``--random-type`` draws each *direction* of a road separately
(sumo-scenes.md §2.2): every undirected road gets one road class (lanes, speed, sidewalk, bike
lane, parking strip) and every junction one control type. ``netconvert`` builds the final net
with crossings and walking areas, and each signal plan gets a random offset so the lights do not
all switch in sync.

Lane layout of every edge, kerb first (SUMO lane index 0 is always the kerb lane):
``[sidewalk] [parking strip] [bike lane] vehicle lanes...``.
"""

from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drope_traj.sumo.config import NetworkConfig, RoadClass
from drope_traj.sumo.tools import binary, run_tool

log = logging.getLogger(__name__)

#: vClass that only the parking strips allow; no simulated vehicle has it.
PARKING_CLASS = "custom1"
VEHICLE_CLASSES = "passenger delivery truck bus motorcycle"


@dataclass(frozen=True)
class NetworkInfo:
    """What later stages need to know about a generated net."""

    path: Path
    family: str
    car_lane_km: float
    num_junctions: int
    num_signals: int


def _draw_int(rng: np.random.Generator, lo_hi: tuple[int, int]) -> int:
    return int(rng.integers(lo_hi[0], lo_hi[1] + 1))


def _draw(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _family_args(family: str, options: dict[str, object]) -> list[str]:
    """``--<family>`` then ``--<family>.<name> <value>`` for every option, in order."""
    pairs = ((f"--{family}.{name}", str(value)) for name, value in options.items())
    return [f"--{family}", *(arg for pair in pairs for arg in pair)]


def topology_args(cfg: NetworkConfig, family: str, rng: np.random.Generator) -> list[str]:
    """netgenerate options for one draw of a family's size and spacing."""
    if family == "grid":
        attach = _draw(rng, cfg.grid_attach_m)
        grid = {
            "x-number": _draw_int(rng, cfg.grid_junctions),
            "y-number": _draw_int(rng, cfg.grid_junctions),
            "x-length": f"{_draw(rng, cfg.grid_block_m):.1f}",
            "y-length": f"{_draw(rng, cfg.grid_block_m):.1f}",
            "attach-length": f"{attach if attach >= 30 else 0:.1f}",
        }
        return _family_args("grid", grid)
    if family == "spider":
        spider = {
            "arm-number": _draw_int(rng, cfg.spider_arms),
            "circle-number": _draw_int(rng, cfg.spider_circles),
            "space-radius": f"{_draw(rng, cfg.spider_radius_m):.1f}",
        }
        omit = ["--spider.omit-center"] if rng.random() < 0.3 else []
        return _family_args("spider", spider) + omit
    rand = {
        "iterations": _draw_int(rng, cfg.random_iterations),
        "min-distance": f"{cfg.random_min_distance_m:.1f}",
        "max-distance": f"{cfg.random_max_distance_m:.1f}",
        "min-angle": "50",
    }
    return _family_args("rand", rand)


def _lanes_xml(edge: ET.Element, road: RoadClass) -> None:
    """Replace an edge's lane settings by the explicit kerb-first layout of ``road``."""
    for key in ("numLanes", "speed", "priority", "type", "width"):
        edge.attrib.pop(key, None)
    lanes: list[dict[str, str]] = []
    if road.sidewalk_width > 0:
        lanes.append({"allow": "pedestrian", "width": f"{road.sidewalk_width:.2f}"})
    if road.parking_width > 0:
        lanes.append({"allow": PARKING_CLASS, "width": f"{road.parking_width:.2f}"})
    vehicle_allow = VEHICLE_CLASSES
    if road.bike_lane_width > 0:
        lanes.append({"allow": "bicycle", "width": f"{road.bike_lane_width:.2f}"})
    else:
        vehicle_allow += " bicycle"
    lanes += [{"allow": vehicle_allow, "width": f"{road.lane_width:.2f}"}] * road.lanes
    edge.set("numLanes", str(len(lanes)))
    edge.set("speed", f"{road.speed:.2f}")
    edge.set("priority", str(road.priority))
    for child in list(edge):
        if child.tag == "lane":
            edge.remove(child)
    for i, attrs in enumerate(lanes):
        ET.SubElement(edge, "lane", {"index": str(i), **attrs})


def randomise_plain(prefix: Path, cfg: NetworkConfig, rng: np.random.Generator) -> float:
    """Edit netgenerate's plain nodes/edges in place; returns the car-lane-km of the result."""
    nodes_tree = ET.parse(f"{prefix}.nod.xml")
    edges_tree = ET.parse(f"{prefix}.edg.xml")
    edges = [e for e in edges_tree.getroot() if e.tag == "edge"]
    neighbours: dict[str, set[str]] = {}
    for e in edges:
        neighbours.setdefault(e.get("from"), set()).add(e.get("to"))
        neighbours.setdefault(e.get("to"), set()).add(e.get("from"))

    classes = cfg.road_classes
    weights = np.array([c.weight for c in classes], dtype=float)
    road_of: dict[tuple[str, str], RoadClass] = {}
    car_lane_km = 0.0
    coords = {
        n.get("id"): (float(n.get("x")), float(n.get("y")))
        for n in nodes_tree.getroot()
        if n.tag == "node"
    }
    for e in sorted(edges, key=lambda el: el.get("id")):
        pair = tuple(sorted((e.get("from"), e.get("to"))))
        if pair not in road_of:
            road_of[pair] = classes[int(rng.choice(len(classes), p=weights / weights.sum()))]
        road = road_of[pair]
        _lanes_xml(e, road)
        (x0, y0), (x1, y1) = coords[e.get("from")], coords[e.get("to")]
        car_lane_km += road.lanes * float(np.hypot(x1 - x0, y1 - y0)) / 1000.0

    kinds = sorted(cfg.junction_weights)
    kind_p = np.array([cfg.junction_weights[k] for k in kinds], dtype=float)
    for n in sorted(
        (n for n in nodes_tree.getroot() if n.tag == "node"), key=lambda el: el.get("id")
    ):
        n.attrib.pop("tl", None)
        degree = len(neighbours.get(n.get("id"), ()))
        n.set(
            "type",
            kinds[int(rng.choice(len(kinds), p=kind_p / kind_p.sum()))]
            if degree > 2
            else "priority",
        )
    nodes_tree.write(f"{prefix}.nod.xml")
    edges_tree.write(f"{prefix}.edg.xml")
    return car_lane_km


def randomise_signal_offsets(net_path: Path, cycle_s: float, rng: np.random.Generator) -> int:
    """Give every ``<tlLogic>`` a random offset in ``[0, cycle)``; returns the signal count."""
    text = net_path.read_text()
    count = 0

    def offset(match: re.Match) -> str:
        nonlocal count
        count += 1
        return f'{match.group(1)}offset="{rng.uniform(0, cycle_s):.1f}"'

    text = re.sub(r'(<tlLogic [^>]*?)offset="[^"]*"', offset, text)
    net_path.write_text(text)
    return count


def build_road_network(
    workdir: Path, cfg: NetworkConfig, rng: np.random.Generator, seed: int
) -> NetworkInfo:
    """Draw and build one net under ``workdir``; redraws while it exceeds the size cap.

    Args:
        workdir: scratch folder of this simulation.
        cfg: network settings.
        rng: the simulation's generator; all draws come from it, so the net is reproducible.
        seed: seed passed to netgenerate / netconvert.
    """
    families = list(cfg.families)
    p = np.array(cfg.family_weights) / sum(cfg.family_weights)
    family = families[int(rng.choice(len(families), p=p))]
    prefix = workdir / "plain"
    for attempt in range(20):
        run_tool(
            [
                binary("netgenerate"),
                *topology_args(cfg, family, rng),
                "--seed",
                str(seed),
                "-p",
                str(prefix),
                "-o",
                str(workdir / "raw.net.xml"),
                "--no-turnarounds.except-deadend",
            ],
            cwd=workdir,
        )
        car_lane_km = randomise_plain(prefix, cfg, rng)
        if car_lane_km <= cfg.max_car_lane_km:
            break
        log.debug("net attempt %d too large (%.1f car-lane-km), redrawing", attempt, car_lane_km)
    net_path = workdir / "net.net.xml"
    run_tool(
        [
            binary("netconvert"),
            "-n",
            f"{prefix}.nod.xml",
            "-e",
            f"{prefix}.edg.xml",
            "-o",
            str(net_path),
            "--crossings.guess",
            "--walkingareas",
            "--no-turnarounds.except-deadend",
            "--tls.default-type",
            "actuated",
            "--tls.cycle.time",
            f"{cfg.signal_cycle_s:.0f}",
            "--seed",
            str(seed),
            "--junctions.corner-detail",
            "5",
            "--no-warnings",
        ],
        cwd=workdir,
    )
    num_signals = randomise_signal_offsets(net_path, cfg.signal_cycle_s, rng)
    num_junctions = sum(1 for n in ET.parse(f"{prefix}.nod.xml").getroot() if n.tag == "node")
    return NetworkInfo(net_path, family, car_lane_km, num_junctions, num_signals)
