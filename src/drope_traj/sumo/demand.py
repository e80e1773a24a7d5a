"""Traffic demand: vehicle types with driver imperfection, and random trips per class.

One ``randomTrips.py`` call per class (car, truck, bus, motorcycle, bicycle, pedestrian), all
run at once; each writes validated trips and its own route file (sumo-scenes.md §3.1: a shared
default route file would be overwritten by the parallel calls). sumo is fed the trips plus the
vType file and routes at insertion.

Vehicle sizes live here too, because SUMO's FCD output cannot write them: the scene converter
looks each FCD ``type`` up in :data:`VTYPES`.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drope_traj.sumo.config import DemandConfig
from drope_traj.sumo.tools import SumoToolError, python_tool, random_trips_script, tool_env
from drope_traj.womd.arrays import ObjectType


@dataclass(frozen=True)
class VType:
    """A concrete SUMO vehicle type and its WOMD box."""

    vclass: str
    object_type: int
    length: float
    width: float
    height: float
    params: str  # extra vType attributes (dynamics)


#: Concrete vType ids as they appear in the FCD ``type`` column.
VTYPES: dict[str, VType] = {
    "sedan": VType(
        "passenger",
        ObjectType.VEHICLE,
        4.6,
        1.80,
        1.45,
        'accel="2.6" decel="4.5" tau="1.0" speedFactor="normc(1,0.12,0.7,1.4)" '
        'lcSpeedGain="1.5" lcCooperative="0.9" lcKeepRight="0.5"',
    ),
    "suv": VType(
        "passenger",
        ObjectType.VEHICLE,
        4.9,
        1.95,
        1.75,
        'accel="2.3" decel="4.5" tau="1.2" speedFactor="normc(1,0.10,0.7,1.3)"',
    ),
    "van": VType(
        "delivery", ObjectType.VEHICLE, 5.9, 2.05, 2.30, 'accel="1.8" decel="4.0" tau="1.3"'
    ),
    "truck": VType(
        "truck",
        ObjectType.VEHICLE,
        9.5,
        2.50,
        3.40,
        'accel="1.1" decel="4.0" tau="1.5" speedFactor="normc(0.95,0.08,0.7,1.1)"',
    ),
    "bus": VType("bus", ObjectType.VEHICLE, 12.0, 2.55, 3.20, 'accel="1.2" decel="4.0" tau="1.5"'),
    "moto": VType(
        "motorcycle",
        ObjectType.VEHICLE,
        2.2,
        0.80,
        1.40,
        'accel="4.0" decel="7.0" tau="0.8" speedFactor="normc(1.05,0.15,0.7,1.5)"',
    ),
    "bike": VType(
        "bicycle",
        ObjectType.CYCLIST,
        1.75,
        0.65,
        1.70,
        'accel="1.2" decel="3.0" maxSpeed="7" speedFactor="normc(0.8,0.2,0.4,1.3)"',
    ),
    "ped": VType(
        "pedestrian", ObjectType.PEDESTRIAN, 0.30, 0.50, 1.75, 'speedFactor="normc(1,0.15,0.6,1.5)"'
    ),
    # Parked cars are placed by the scene builder, never simulated; listed for their box.
    "parked": VType("passenger", ObjectType.VEHICLE, 4.6, 1.85, 1.50, ""),
}
#: Passenger types: the only SDC candidates (WOMD's SDC is a car).
SDC_TYPES = ("sedan", "suv", "van")
CAR_MIX = {"sedan": 0.55, "suv": 0.30, "van": 0.15}

#: Motor vehicles share every vehicle lane in these nets, so one randomTrips call draws them
#: all from the ``motor`` distribution (fewer tool runs per simulation).
MOTOR_TYPES = ("sedan", "suv", "van", "truck", "bus", "moto")

#: (trip prefix, type or distribution id, key into DemandDraw.ratios, randomTrips options)
CLASSES = (
    ("v", "motor", "motor", ["--vclass", "passenger"]),
    ("y", "bike", "bike", ["--vclass", "bicycle"]),
    (
        "p",
        "ped",
        "ped",
        [
            "--pedestrians",
            "--min-distance",
            "80",
            "--max-distance",
            "600",
            "--random-departpos",
            "--random-arrivalpos",
        ],
    ),
)


@dataclass(frozen=True)
class DemandDraw:
    """The values drawn for one simulation."""

    car_density: float  # departures / h / car-lane-km
    ratios: dict[str, float]  # class -> share of car departures
    parking_occupancy: float
    sigma: float
    lanechange_duration_s: float


def draw_demand(cfg: DemandConfig, family: str, rng: np.random.Generator) -> DemandDraw:
    """Draw one simulation's densities and driving style."""

    def u(r: tuple[float, float]) -> float:
        return float(rng.uniform(r[0], r[1]))

    density = u(cfg.car_density)
    if family == "random":
        density *= cfg.random_family_density_scale
    ratios = {
        "car": 1.0,
        "truck": u(cfg.truck_ratio),
        "bus": u(cfg.bus_ratio),
        "moto": u(cfg.motorcycle_ratio),
        "bike": u(cfg.bicycle_ratio),
        "ped": u(cfg.pedestrian_ratio),
    }
    return DemandDraw(
        density, ratios, u(cfg.parking_occupancy), u(cfg.sigma), u(cfg.lanechange_duration_s)
    )


def motor_mix(draw: DemandDraw) -> dict[str, float]:
    """Probabilities of the concrete motor-vehicle types in the ``motor`` distribution."""
    weights = {k: p for k, p in CAR_MIX.items()}
    weights.update(truck=draw.ratios["truck"], bus=draw.ratios["bus"], moto=draw.ratios["moto"])
    total = sum(weights.values())
    return {k: w / total for k, w in weights.items()}


def write_vtypes(path: Path, draw: DemandDraw) -> None:
    """The vType file: the motor-vehicle distribution, bicycles and pedestrians."""
    sigma = draw.sigma

    def line(vid: str, vt: VType, extra: str = "") -> str:
        sig = "" if vt.vclass == "pedestrian" else f' sigma="{sigma:.3f}"'
        return (
            f'        <vType id="{vid}" vClass="{vt.vclass}" length="{vt.length}" '
            f'width="{vt.width}" height="{vt.height}"{sig} {vt.params}{extra}/>\n'
        )

    motors = "".join(
        line(k, VTYPES[k], f' probability="{p:.6f}"') for k, p in motor_mix(draw).items()
    )
    others = "".join(line(k, VTYPES[k]).replace("        ", "    ", 1) for k in ("bike", "ped"))
    path.write_text(
        f'<additional>\n    <vTypeDistribution id="motor">\n{motors}'
        f"    </vTypeDistribution>\n{others}</additional>\n"
    )


def write_trips(
    workdir: Path,
    net: Path,
    vtypes: Path,
    draw: DemandDraw,
    car_lane_km: float,
    end_s: float,
    seed: int,
) -> list[Path]:
    """Run the randomTrips calls in parallel; returns the trip files sumo should load."""
    car_period = 3600.0 / max(draw.car_density * car_lane_km, 1e-6)
    motor = sum(draw.ratios[k] for k in ("car", "truck", "bus", "moto"))
    ratios = {"motor": motor, "bike": draw.ratios["bike"], "ped": draw.ratios["ped"]}
    procs, outputs = [], []
    for k, (prefix, vtype, key, opts) in enumerate(CLASSES):
        ratio = ratios[key]
        if ratio <= 0:
            continue
        out = workdir / f"trips.{prefix}.xml"
        attrs = (
            f'type="{vtype}"'
            if vtype == "ped"
            else f'type="{vtype}" departLane="best" departSpeed="max" departPos="base"'
        )
        args = python_tool(
            random_trips_script(),
            "-n",
            str(net),
            "-o",
            str(out),
            "-r",
            str(workdir / f"routes.{prefix}.xml"),
            "--seed",
            str(seed * 10 + k),
            "-b",
            "0",
            "-e",
            f"{end_s:.1f}",
            "-p",
            f"{car_period / ratio:.4f}",
            "--binomial",
            "4",
            "--prefix",
            prefix,
            "--trip-attributes",
            attrs,
            "--fringe-factor",
            "5",
            "--validate",
            "--remove-loops",
            "--additional-files",
            str(vtypes),
            *([] if vtype == "ped" else ["--min-distance", "200"]),
            *opts,
        )
        procs.append(
            (
                args,
                subprocess.Popen(
                    args,
                    cwd=workdir,
                    env=tool_env(),
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    text=True,
                ),
            )
        )
        outputs.append(out)
    for args, proc in procs:
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise SumoToolError(f"{' '.join(args)} failed ({proc.returncode}):\n{err[-3000:]}")
    return [o for o in outputs if o.exists()]
