"""The scene-shard schema: every ``.npy`` member of a scene, declared once, checked on write/read.

A scene is one sample of a shard: members ``{key}.{name}.npy`` for every name of ``SCHEMA``.
Each member declares its dtype, its shape in symbols, the group it belongs to, and which of its
values must be finite:

* **Symbols** are sizes shared within one scene: ``A`` agents, ``M`` map tokens, ``P`` points per
  token (fixed by the manifest's ``scene.points_per_token``), ``T`` = 19 two-hertz steps (fixed);
  for the log payload ``N`` logged objects, ``L`` logged 10 Hz steps, ``K`` tracks to predict,
  ``F`` map features (``F+1`` their CSR offsets), ``Q`` map points, ``S`` signal-controlled lanes.
  Every symbol must have one value across all members of a scene; integers are literal sizes.
* **Groups**: ``model`` members are what the network trains on (2 Hz, scene frame, padded by
  ``collate``); ``log`` members (prefix ``log_``) are the 10 Hz logged scenario that closed-loop
  scoring reads (WOSAC metrics, submissions) in the scenario frame, so evaluation needs no raw
  TFRecord. A reader asks for the groups it needs; the others are skipped undecoded (training
  reads ``model`` only).
* **Finite**: ``"all"`` (every value) or the name of a bool member of the same leading shape
  (finite where that mask is true, e.g. logged positions where ``log_valid``).
* **Index / offsets**: integer members that index another axis must lie in range
  (``index_of``); CSR offsets must start at 0, never decrease and end at the size they cut
  (``offsets_of``).

The log payload keeps, of a ``ScenarioArrays``, what ``metrics`` and ``womd.submission`` read:
the objects that are simulated (valid at the current step) or scored (sdc + tracks_to_predict),
in track order, with their 10 Hz box states, the map polylines (every feature) and the signal
arrays. Coordinates are float32 (the metrics round every logged value to float32 first, as the
official loader does, so the scores are the same). ``scene.scenario_from_log`` turns it back into
a ``ScenarioArrays`` whose unused fields (velocities, lane connectivity, ...) are empty.

Storage: a model member is the tar member ``{key}.{name}.npy``; the log members of a scene are
stored together as ``{key}.log.npz``, a zip of one ``{name}.npy`` per member
(deflated; ``np.load(allow_pickle=False)`` reads it, so still nothing executable). One tar member
instead of 23 keeps the training reader fast (it walks past ``log.npz`` without decoding it; tar
header parsing, not bytes, dominates its cost) and the deflate halves the payload's size.

Any violation is a ``ShardError`` naming shard, scene and member, expected vs found.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from drope_traj.core.layout import TOKEN_NUM_STEPS

#: Shard layout version; bump on any change to ``SCHEMA`` (a reader refuses other versions).
FORMAT_VERSION = 4

#: Fixed symbol sizes.
FIXED_SIZES = {"T": TOKEN_NUM_STEPS}


@dataclass(frozen=True)
class Member:
    """One ``.npy`` member of a scene.

    Attributes:
        dtype: numpy dtype name, or ``"str"`` for a unicode scalar.
        shape: comma-separated symbols / integers (``""`` = scalar), e.g. ``"A,T,2"``.
        group: ``"model"`` (training input) or ``"log"`` (evaluation payload).
        finite: ``None``, ``"all"`` or a bool member's name (finite where it is true).
        index_of: values must lie in ``[0, size)`` of this symbol.
        offsets_of: CSR offsets over this symbol (0 first, non-decreasing, its size last).
        values: codes must lie in ``[lo, hi)``; ``hi`` may be a symbol (``"V"``, the action
            vocabulary, known from the manifest's action space).
        doc: what it holds.
    """

    dtype: str
    shape: str
    group: str = "model"
    finite: str | None = None
    index_of: str | None = None
    offsets_of: str | None = None
    values: tuple[int, int | str] | None = None
    doc: str = ""

    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(self.shape.split(",")) if self.shape else ()


_M = Member
SCHEMA: dict[str, Member] = {
    # --- model: agents (2 Hz, scene frame) ------------------------------------------------------
    "agent_id": _M("int64", "A", doc="WOMD Track.id"),
    "agent_type": _M("int8", "A", values=(0, 5), doc="ObjectType"),
    "agent_size": _M("float32", "A,3", finite="all", doc="length, width, height"),
    "agent_pos": _M(
        "float32", "A,T,2", finite="all", doc="token: labels' reconstruction, 0 where invalid"
    ),
    "agent_heading": _M("float32", "A,T", finite="all", doc="token: rad, wrapped"),
    "agent_speed": _M("float32", "A,T", finite="all", doc="token: m/s along heading"),
    "agent_vel_local": _M("float32", "A,T,2", finite="all", doc="token: (speed, 0)"),
    "agent_log_pos": _M("float32", "A,T,2", finite="all", doc="logged, relative to origin"),
    "agent_log_heading": _M("float32", "A,T", finite="all", doc="logged, rad, wrapped"),
    "agent_log_speed": _M("float32", "A,T", finite="all", doc="logged, m/s along heading"),
    "agent_valid": _M("bool", "A,T"),
    "action": _M("int16", "A,T", values=(-1, "V"), doc="action label, -1 = masked"),
    "prev_action": _M("int16", "A,T", values=(-1, "V"), doc="previous action, -1 = unknown"),
    "agent_sim_mask": _M("bool", "A", doc="valid at the current step"),
    "agent_eval_mask": _M("bool", "A", doc="sdc + tracks_to_predict"),
    "agent_z": _M("float32", "A", finite="all", doc="centre z at the current step"),
    "sdc_index": _M("int64", "", index_of="A", doc="sdc on the agent axis"),
    # --- model: map tokens ----------------------------------------------------------------------
    "map_points": _M("float32", "M,P,2", finite="all", doc="points in the token's own frame"),
    "map_pos": _M("float32", "M,2", finite="all", doc="token midpoint, scene frame"),
    "map_heading": _M("float32", "M", finite="all"),
    "map_kind": _M("int8", "M", values=(0, 8), doc="MapKind"),
    "map_subtype": _M("int8", "M"),
    "map_light": _M("int8", "M,T", values=(0, 9), doc="SignalState per 2 Hz step"),
    "map_feature": _M("int32", "M", doc="map feature (polyline) the token was cut from"),
    # --- model: provenance and counts -----------------------------------------------------------
    "origin": _M("float64", "2", finite="all", doc="scene-frame origin in scenario coordinates"),
    "scenario_id": _M("str", ""),
    "source": _M("str", "", doc="input file the scenario came from (provenance only)"),
    "record_index": _M("int64", "", doc="record number in that file"),
    "num_agents_dropped": _M("int64", ""),
    "num_sim_over_cap": _M("int64", ""),
    "num_map_dropped": _M("int64", ""),
    # --- log: the 10 Hz logged scenario closed-loop scoring reads (scenario frame) --------------
    "log_timestamps": _M("float64", "L", "log", finite="all", doc="seconds"),
    "log_current_index": _M("int64", "", "log", index_of="L", doc="10 in WOMD"),
    "log_sdc_index": _M("int64", "", "log", index_of="N", doc="sdc on the log object axis"),
    "log_object_id": _M("int64", "N", "log", doc="Track.id of the simulated and scored objects"),
    "log_object_type": _M("int8", "N", "log", values=(0, 5)),
    "log_x": _M("float32", "N,L", "log", finite="log_valid", doc="box centre"),
    "log_y": _M("float32", "N,L", "log", finite="log_valid"),
    "log_z": _M("float32", "N,L", "log", finite="log_valid"),
    "log_heading": _M("float32", "N,L", "log", finite="log_valid", doc="raw (unwrapped)"),
    "log_length": _M("float32", "N,L", "log", finite="log_valid"),
    "log_width": _M("float32", "N,L", "log", finite="log_valid"),
    "log_height": _M("float32", "N,L", "log", finite="log_valid"),
    "log_valid": _M("bool", "N,L", "log"),
    "log_tracks_to_predict": _M(
        "int64", "K", "log", index_of="N", doc="indices on the log object axis"
    ),
    "log_map_id": _M("int64", "F", "log"),
    "log_map_kind": _M("int8", "F", "log", values=(0, 8), doc="MapKind"),
    "log_map_subtype": _M("int8", "F", "log"),
    "log_map_point_offsets": _M("int64", "F+1", "log", offsets_of="Q"),
    "log_map_points": _M("float32", "Q,3", "log", finite="all"),
    "log_signal_lane_id": _M("int64", "S", "log"),
    "log_signal_present": _M("bool", "L,S", "log"),
    "log_signal_state": _M("int8", "L,S", "log", values=(0, 9), doc="SignalState"),
    "log_signal_stop_point": _M("float32", "L,S,3", "log", finite="log_signal_present"),
}
del _M

GROUPS = ("model", "log")
#: Groups stored as one ``.npz`` tar member per scene (group -> member suffix); others: one
#: ``.npy`` each.
PACKED = {"log": "log.npz"}
MODEL_MEMBERS = tuple(n for n, m in SCHEMA.items() if m.group == "model")
LOG_MEMBERS = tuple(n for n, m in SCHEMA.items() if m.group == "log")

_SUM = re.compile(r"^([A-Z])\+(\d+)$")


class SchemaError(ValueError):
    """A scene that breaks ``SCHEMA``; ``member`` names the member (``None``: the whole scene)."""

    def __init__(self, member: str | None, message: str) -> None:
        super().__init__(message)
        self.member = member


def _describe(value: np.ndarray) -> str:
    return f"{value.dtype.name if value.dtype.kind != 'U' else 'str'} {tuple(value.shape)}"


def _expected(member: Member, sizes: dict[str, int]) -> str:
    def one(d: str) -> str:
        if d.isdigit():
            return d
        m = _SUM.match(d)
        if m:
            return f"{d}={sizes[m[1]] + int(m[2])}" if m[1] in sizes else d
        return f"{d}={sizes[d]}" if d in sizes else d

    return f"{member.dtype} ({', '.join(one(d) for d in member.dims)})"


def check_scene(
    scene: dict[str, np.ndarray],
    members: tuple[str, ...] | None = None,
    sizes: dict[str, int] | None = None,
) -> dict[str, int]:
    """Check ``members`` (default: all) of one scene against ``SCHEMA``; return the symbol sizes.

    Args:
        scene: member name -> array (every name in ``members`` must be present).
        members: which members to check (e.g. ``MODEL_MEMBERS``).
        sizes: symbol sizes known beforehand (e.g. ``{"P": 11}`` from the manifest).

    Raises:
        SchemaError: naming the member, expected vs found.
    """
    names = tuple(SCHEMA) if members is None else members
    bound = {**FIXED_SIZES, **(sizes or {})}
    origin = {k: "fixed" for k in FIXED_SIZES} | {
        k: "the manifest" for k in sizes or {}
    }  # who set each symbol
    for name in names:
        member = SCHEMA[name]
        if name not in scene:
            raise SchemaError(name, f"member {name!r} is missing")
        value = scene[name]
        if not isinstance(value, np.ndarray):
            raise SchemaError(
                name, f"member {name!r}: expected a numpy array, found {type(value).__name__}"
            )
        ok_dtype = (
            value.dtype.kind == "U"
            if member.dtype == "str"
            else value.dtype == np.dtype(member.dtype)
        )
        if not ok_dtype or value.ndim != len(member.dims):
            raise SchemaError(
                name,
                f"member {name!r}: expected {_expected(member, bound)}, found {_describe(value)}",
            )
        for axis, (dim, n) in enumerate(zip(member.dims, value.shape, strict=True)):
            sym, extra = dim, 0
            if dim.isdigit():
                want = int(dim)
            else:
                m = _SUM.match(dim)
                if m:
                    sym, extra = m[1], int(m[2])
                if sym not in bound:
                    bound[sym], origin[sym] = n - extra, repr(name)
                    if bound[sym] < 0:
                        raise SchemaError(
                            name, f"member {name!r}: axis {axis} ({dim}) has size {n}"
                        )
                    continue
                want = bound[sym] + extra
            if n != want:
                by = f", {sym} set by {origin[sym]}" if not dim.isdigit() else ""
                raise SchemaError(
                    name,
                    f"member {name!r}: expected {_expected(member, bound)}, found "
                    f"{_describe(value)} (axis {axis} is {dim} = {want}{by})",
                )
    for name in names:
        _check_values(name, SCHEMA[name], scene, bound)
    return bound


def _check_values(
    name: str, member: Member, scene: dict[str, np.ndarray], sizes: dict[str, int]
) -> None:
    value = scene[name]
    if member.finite is not None:
        bad = ~np.isfinite(value)
        if member.finite != "all":
            mask = scene.get(member.finite)
            if mask is None:
                raise SchemaError(
                    member.finite, f"member {member.finite!r} (the mask of {name!r}) is missing"
                )
            bad &= mask.reshape(mask.shape + (1,) * (value.ndim - mask.ndim))
        if bad.any():
            where = tuple(int(i[0]) for i in np.nonzero(bad))
            scope = "" if member.finite == "all" else f" where {member.finite}"
            raise SchemaError(
                name,
                f"member {name!r}: expected finite values{scope}, found "
                f"{int(bad.sum())} non-finite (first {value[where]} at {list(where)})",
            )
    if member.index_of is not None and value.size:
        n = sizes.get(member.index_of)
        lo, hi = int(value.min()), int(value.max())
        if n is not None and (lo < 0 or hi >= n):
            raise SchemaError(
                name,
                f"member {name!r}: expected indices in [0, {n}) ({member.index_of}), "
                f"found values in [{lo}, {hi}]",
            )
    if member.values is not None and value.size:
        lo, hi = member.values
        top = sizes.get(hi) if isinstance(hi, str) else hi
        vmin, vmax = int(value.min()), int(value.max())
        if vmin < lo or (top is not None and vmax >= top):
            span = f"[{lo}, {top})" + (f" ({hi})" if isinstance(hi, str) else "")
            raise SchemaError(
                name, f"member {name!r}: expected codes in {span}, found values in [{vmin}, {vmax}]"
            )
    if member.offsets_of is not None:
        n = sizes.get(member.offsets_of)
        if value[0] != 0 or (np.diff(value) < 0).any() or (n is not None and value[-1] != n):
            raise SchemaError(
                name,
                f"member {name!r}: expected CSR offsets from 0, non-decreasing, ending at "
                f"{member.offsets_of} = {n}; found first {int(value[0])}, last {int(value[-1])}"
                f"{', decreasing' if (np.diff(value) < 0).any() else ''}",
            )


def members_of(groups: tuple[str, ...]) -> tuple[str, ...]:
    """Member names of ``groups`` in schema order; raises ``ValueError`` for an unknown group."""
    unknown = set(groups) - set(GROUPS)
    if unknown:
        raise ValueError(f"unknown shard member groups {sorted(unknown)}; known: {list(GROUPS)}")
    return tuple(n for n, m in SCHEMA.items() if m.group in groups)


__all__ = [
    "FIXED_SIZES",
    "FORMAT_VERSION",
    "GROUPS",
    "PACKED",
    "LOG_MEMBERS",
    "MODEL_MEMBERS",
    "Member",
    "SCHEMA",
    "SchemaError",
    "check_scene",
    "members_of",
]
