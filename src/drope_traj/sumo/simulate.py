"""Running one SUMO simulation and reading its floating-car data and signal switches.

The sumo binary writes FCD as CSV (``time;id;x;y;angle;type;speed``) only after the warm-up
(``--device.fcd.begin``), so the first minutes of filling the network cost no I/O. Signal
switches come from ``SaveTLSSwitchStates`` timed events. Both outputs label a state with the
time *before* the step that produced it, so they agree with each other (sumo-scenes.md §4.2).

The FCD is parsed into flat numpy arrays sorted by step; a window is then a ``searchsorted``
slice (see :mod:`drope_traj.sumo.scenes`).
"""

from __future__ import annotations

import csv
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drope_traj.core.layout import WOMD_DT
from drope_traj.sumo.demand import VTYPES
from drope_traj.sumo.tools import binary, run_tool


@dataclass
class Fcd:
    """Flat object-step records of one simulation, sorted by (step, object).

    Shapes: R records, O distinct objects.
    """

    step: np.ndarray  # [R] int64, round(time / 0.1)
    obj: np.ndarray  # [R] int32, index into names
    x: np.ndarray  # [R] float64, SUMO position (front bumper for vehicles)
    y: np.ndarray  # [R] float64
    angle: np.ndarray  # [R] float64, degrees clockwise from north
    speed: np.ndarray  # [R] float64
    names: list[str]  # [O] SUMO ids, in order of first appearance
    types: list[str]  # [O] concrete vType id of each object

    def step_slice(self, first: int, last: int) -> slice:
        """Records of steps ``first..last`` inclusive."""
        lo, hi = np.searchsorted(self.step, [first, last + 1])
        return slice(int(lo), int(hi))


@dataclass
class SignalSwitches:
    """Per-signal state strings over time: ``state`` holds from ``step`` until the next one."""

    steps: dict[str, np.ndarray]  # tls id -> [K] int64 switch steps, ascending
    states: dict[str, list[str]]  # tls id -> [K] state strings (one character per link)

    def state_at(self, tls: str, step: int) -> str | None:
        """The state string active at ``step`` (None before the first switch)."""
        steps = self.steps.get(tls)
        if steps is None:
            return None
        k = int(np.searchsorted(steps, step, side="right")) - 1
        return self.states[tls][k] if k >= 0 else None


def write_signal_additional(path: Path, net_path: Path, out: Path) -> None:
    """An additional file with one ``SaveTLSSwitchStates`` event per signal of the net."""
    ids = sorted(set(re.findall(r'<tlLogic id="([^"]+)"', net_path.read_text())))
    events = "".join(
        f'    <timedEvent type="SaveTLSSwitchStates" source="{i}" dest="{out.name}"/>\n'
        for i in ids
    )
    path.write_text(f"<additional>\n{events}</additional>\n")


def run_sumo(
    workdir: Path,
    net: Path,
    trips: list[Path],
    vtypes: Path,
    end_s: float,
    fcd_begin_s: float,
    seed: int,
    lanechange_duration_s: float,
) -> tuple[Path, Path]:
    """Simulate ``[0, end_s]`` at 10 Hz; returns the FCD CSV and the signal-switch XML."""
    fcd, tls_out, tls_add = workdir / "fcd.csv", workdir / "tls.xml", workdir / "tls.add.xml"
    write_signal_additional(tls_add, net, tls_out)
    run_tool(
        [
            binary("sumo"),
            "-n",
            str(net),
            "-r",
            ",".join(str(t) for t in trips),
            "-a",
            f"{vtypes},{tls_add}",
            "--begin",
            "0",
            "--end",
            f"{end_s:.1f}",
            "--step-length",
            f"{WOMD_DT}",
            "--seed",
            str(seed),
            "--lanechange.duration",
            f"{lanechange_duration_s:.2f}",
            "--collision.action",
            "warn",
            "--time-to-teleport",
            "120",
            "--fcd-output",
            str(fcd),
            "--fcd-output.attributes",
            "x,y,angle,speed,type",
            "--device.fcd.begin",
            f"{fcd_begin_s:.1f}",
            "--output.column-header",
            "plain",
            "--no-step-log",
            "--no-warnings",
            "--duration-log.disable",
        ],
        cwd=workdir,
    )
    return fcd, tls_out


def read_fcd(path: Path) -> Fcd:
    """Parse the FCD CSV into flat arrays (rows with an empty id are empty steps)."""
    index: dict[str, int] = {}
    names: list[str] = []
    types: list[str] = []
    step, obj, x, y, angle, speed = [], [], [], [], [], []
    with path.open(newline="") as f:
        reader = csv.reader(f, delimiter=";")
        header = next(reader)
        col = {name: i for i, name in enumerate(header)}
        it, iid, ix, iy, ia, ity, isp = (
            col[k] for k in ("time", "id", "x", "y", "angle", "type", "speed")
        )
        for row in reader:
            name = row[iid]
            if not name:
                continue
            k = index.get(name)
            if k is None:
                k = index[name] = len(names)
                names.append(name)
                types.append(row[ity])
            step.append(row[it])
            obj.append(k)
            x.append(row[ix])
            y.append(row[iy])
            angle.append(row[ia])
            speed.append(row[isp])
    steps = np.rint(np.asarray(step, dtype=np.float64) / WOMD_DT).astype(np.int64)
    objs = np.asarray(obj, dtype=np.int32)
    order = np.lexsort((objs, steps))
    unknown = sorted(set(types) - set(VTYPES))
    if unknown:
        raise ValueError(f"{path}: FCD types {unknown} have no box size in demand.VTYPES")
    return Fcd(
        steps[order],
        objs[order],
        np.asarray(x, np.float64)[order],
        np.asarray(y, np.float64)[order],
        np.asarray(angle, np.float64)[order],
        np.asarray(speed, np.float64)[order],
        names,
        types,
    )


def read_signal_switches(path: Path) -> SignalSwitches:
    """Parse ``SaveTLSSwitchStates`` output into per-signal step functions."""
    steps: dict[str, list[int]] = {}
    states: dict[str, list[str]] = {}
    if path.exists():
        for el in ET.parse(path).getroot():
            if el.tag != "tlsState":
                continue
            tls = el.get("id")
            steps.setdefault(tls, []).append(int(round(float(el.get("time")) / WOMD_DT)))
            states.setdefault(tls, []).append(el.get("state"))
    return SignalSwitches({k: np.asarray(v, dtype=np.int64) for k, v in steps.items()}, states)
