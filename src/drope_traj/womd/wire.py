"""Numpy decoding of the fixed-size protobuf wire layouts of WOMD track states and map points.

Attribute access on protobuf messages costs ~0.1-0.2 us per field, which for 7,553 states x 10
fields and ~20k map points x 3 coordinates dominates the conversion. The common wire layouts
are fixed-size, so they are decoded with numpy straight from the serialised bytes (one C call
per track / map feature). This module holds the byte layouts (field tags, lengths, offsets);
:mod:`drope_traj.womd.convert` holds what the values mean.

Every row's tag bytes are verified; a row with another layout (missing fields, unknown fields,
...) is reported as not decoded, and the caller reads it by attribute access, so results never
depend on which path ran (``tests/womd/test_convert.py`` compares both).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from google.protobuf.message import Message

from drope_traj.womd.arrays import MapKind

__all__ = ["decode_points", "decode_states"]

# ObjectState with all ten fields (numbers 2-11): 3 x (tag + f64), 6 x (tag + f32), tag + bool
# = 59 bytes.
_FULL_STATE_BYTES = 59
_FULL_STATE_TAGS = (
    (0, 0x11),
    (9, 0x19),
    (18, 0x21),
    (27, 0x2D),
    (32, 0x35),
    (37, 0x3D),
    (42, 0x45),
    (47, 0x4D),
    (52, 0x55),
    (57, 0x58),
)
_F64_COLS = np.r_[1:9, 10:18, 19:27]
_F32_COLS = np.r_[28:32, 33:37, 38:42, 43:47, 48:52, 53:57]
# WOMD's empty invalid state: center_z and valid only, 2 x tag + f64 + bool = 11 bytes.
_SPARSE_STATE_BYTES = 11
_SPARSE_STATE_TAGS = (0, 0x21), (9, 0x58)
# One repeated MapPoint entry with x, y and z: field tag, length 27, 3 x (tag + f64) = 29 bytes.
_POINT_ENTRY_BYTES = 29
_POINT_TAGS = (1, 27), (2, 0x09), (11, 0x11), (20, 0x19)
_POINT_COLS = np.r_[3:11, 12:20, 21:29]
# Tag byte of the point field per kind (field number << 3 | length-delimited).
_POINT_FIELD_TAG = {
    MapKind.LANE: (8 << 3) | 2,
    MapKind.ROAD_LINE: (2 << 3) | 2,
    MapKind.ROAD_EDGE: (2 << 3) | 2,
    MapKind.CROSSWALK: (1 << 3) | 2,
    MapKind.SPEED_BUMP: (1 << 3) | 2,
    MapKind.DRIVEWAY: (1 << 3) | 2,
}


def _varint_size(value: int) -> int:
    if value < 0:
        return 10  # negative int32/int64 are sign-extended to 64 bits
    size = 1
    while value >= 0x80:
        value >>= 7
        size += 1
    return size


def _rows(buffer: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """Gather ``width`` bytes at each start: ``[N] -> [N, width]`` uint8."""
    return buffer[starts[:, None] + np.arange(width)]


def _tags_ok(rows: np.ndarray, tags) -> np.ndarray:
    ok = np.ones(rows.shape[0], dtype=bool)
    for column, value in tags:
        ok &= rows[:, column] == value
    return ok


def _state_entries(tracks) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Serialised tracks and each state's payload start and length, or None for odd layouts."""
    blobs, starts, lengths, base = [], [], [], 0
    for track in tracks:
        blob = track.SerializeToString()
        pos = (1 + _varint_size(track.id) if track.HasField("id") else 0) + (
            2 if track.HasField("object_type") else 0
        )
        end = len(blob)
        for _ in range(len(track.states)):
            # a state is tag 0x1a, a one-byte length (< 128) and the payload
            if pos + 2 > end or blob[pos] != 0x1A or blob[pos + 1] >= 0x80:
                return None
            starts.append(base + pos + 2)
            lengths.append(blob[pos + 1])
            pos += 2 + blob[pos + 1]
        if pos != end:
            return None
        blobs.append(blob)
        base += end
    buffer = np.frombuffer(b"".join(blobs), dtype=np.uint8)
    return buffer, np.array(starts, dtype=np.int64), np.array(lengths, dtype=np.int64)


def decode_states(tracks) -> tuple[np.ndarray, np.ndarray]:
    """The states of ``tracks`` (a repeated ``Track`` field) decoded from their bytes.

    Returns:
        ``table`` ``[A * T, 10]`` float64 (x, y, z, l, w, h, heading, vx, vy, valid), track by
        track, and ``decoded`` ``[A * T]`` bool: the rows with another layout are left zero and
        ``False`` for the caller to read by attribute access.
    """
    num = sum(len(t.states) for t in tracks)
    table = np.zeros((num, 10), dtype=np.float64)
    done = np.zeros(num, dtype=bool)
    entries = _state_entries(tracks) if num else None
    if entries is None:
        return table, done
    buffer, starts, lengths = entries
    full = np.flatnonzero(lengths == _FULL_STATE_BYTES)
    rows = _rows(buffer, starts[full], _FULL_STATE_BYTES)  # [K, 59]
    good = _tags_ok(rows, _FULL_STATE_TAGS) & (rows[:, 58] <= 1)
    full, rows = full[good], rows[good]
    table[full, 0:3] = np.ascontiguousarray(rows[:, _F64_COLS]).view("<f8")
    table[full, 3:9] = np.ascontiguousarray(rows[:, _F32_COLS]).view("<f4")
    table[full, 9] = rows[:, 58]
    done[full] = True
    sparse = np.flatnonzero(lengths == _SPARSE_STATE_BYTES)
    rows = _rows(buffer, starts[sparse], _SPARSE_STATE_BYTES)  # [K, 11]
    good = _tags_ok(rows, _SPARSE_STATE_TAGS) & (rows[:, 10] <= 1)
    sparse, rows = sparse[good], rows[good]
    table[sparse, 2] = np.ascontiguousarray(rows[:, 1:9]).view("<f8")[:, 0]
    table[sparse, 9] = rows[:, 10]
    done[sparse] = True
    done[lengths == 0] = True  # an empty state is all defaults
    return table, done


def _point_prefix(kind: int, data: Message) -> int:
    """Bytes before the first point entry in ``data``'s serialisation (fields < points)."""
    if kind == MapKind.LANE:
        return (
            (9 if data.HasField("speed_limit_mph") else 0)
            + (1 + _varint_size(data.type) if data.HasField("type") else 0)
            + (2 if data.HasField("interpolating") else 0)
        )
    if kind in (MapKind.ROAD_LINE, MapKind.ROAD_EDGE):
        return 1 + _varint_size(data.type) if data.HasField("type") else 0
    return 0


def decode_points(
    owners: Sequence[tuple[int, Message]], counts: np.ndarray, within: np.ndarray
) -> np.ndarray | None:
    """The points of map-feature members decoded from their bytes, or None for other layouts.

    Args:
        owners: ``(MapKind, member message)`` of each feature with points (lane, road line,
            road edge, crosswalk, speed bump, driveway; not stop signs).
        counts: ``[F]`` points of each owner.
        within: ``[Q]`` index of each point inside its owner (``Q = counts.sum()``).

    Returns:
        ``[Q, 3]`` float64 x, y, z in owner order; None when any point entry is not the
        29-byte x-y-z layout, and the caller then reads every point by attribute access.
    """
    blobs = [data.SerializeToString() for _, data in owners]
    sizes = np.fromiter(map(len, blobs), np.int64, len(blobs))
    prefix = np.fromiter((_point_prefix(k, d) for k, d in owners), np.int64, len(owners))
    if np.any(prefix + counts * _POINT_ENTRY_BYTES > sizes):
        return None
    base = np.cumsum(sizes) - sizes
    starts = np.repeat(base + prefix, counts) + within * _POINT_ENTRY_BYTES  # [Q]
    buffer = np.frombuffer(b"".join(blobs), dtype=np.uint8)
    rows = _rows(buffer, starts, _POINT_ENTRY_BYTES)  # [Q, 29]
    tags = np.repeat([_POINT_FIELD_TAG[k] for k, _ in owners], counts)
    if not (np.all(rows[:, 0] == tags) and _tags_ok(rows, _POINT_TAGS).all()):
        return None
    return np.ascontiguousarray(rows[:, _POINT_COLS]).view("<f8")  # [Q, 3]
