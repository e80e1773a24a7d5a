"""Fixtures for the WOMD file-layer tests.

The real WOMD sample lives outside the repository (Waymo's licence forbids committing it), at
``<repo>/../shared/womd``; tests that need it skip when it is absent.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from drope_traj.womd.arrays import MapKind, ScenarioArrays, csr_offsets

REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_WOMD = (REPO_ROOT / ".." / "shared" / "womd").resolve()
SCENARIO_FILE = SHARED_WOMD / "motion_data_one_scenario.tfrecord"
SUBMISSION_FILE = SHARED_WOMD / "test_submission.binproto"


@pytest.fixture(scope="session")
def scenario_path() -> Path:
    """Path of the real one-scenario TFRecord (skips the test when it is not available)."""
    if not SCENARIO_FILE.is_file():
        pytest.skip(f"real WOMD sample not found at {SCENARIO_FILE}")
    return SCENARIO_FILE


@pytest.fixture(scope="session")
def scenario_record(scenario_path: Path) -> bytes:
    """The raw payload bytes of the real scenario's single record."""
    data = scenario_path.read_bytes()
    return data[12:-4]


@pytest.fixture(scope="session")
def submission_path() -> Path:
    if not SUBMISSION_FILE.is_file():
        pytest.skip(f"real submission sample not found at {SUBMISSION_FILE}")
    return SUBMISSION_FILE


# ------------------------------------------------------------------------------------------------
# Synthetic scenarios (no Waymo data needed): used by round-trip, CLI and property tests.
# ------------------------------------------------------------------------------------------------

_SUBTYPE_MAX = {MapKind.LANE: 3, MapKind.ROAD_LINE: 8, MapKind.ROAD_EDGE: 2}


def make_arrays(
    seed: int,
    num_objects: int = 6,
    num_steps: int = 11,
    num_features: int = 9,
    num_signal_lanes: int = 3,
    scenario_id: str = "synthetic",
) -> ScenarioArrays:
    """A random but *canonical* ScenarioArrays: exactly what ``scenario_to_arrays`` would return
    for the proto it describes (so arrays -> proto -> arrays must be the identity)."""
    rng = np.random.default_rng(seed)
    a, t, m = num_objects, num_steps, num_features
    valid = rng.random((a, t)) < 0.7
    x, y, z = rng.normal(0, 50, (3, a, t))
    length, width, height, heading, vx, vy = rng.normal(0, 3, (6, a, t)).astype(np.float32)
    empty = ~valid & (rng.random((a, t)) < 0.5)  # WOMD-like invalid states: only center_z
    for arr in (x, y, length, width, height, heading, vx, vy):
        arr[empty] = 0
    kind = rng.integers(0, 8, m).astype(np.int8)
    subtype = np.array([rng.integers(0, _SUBTYPE_MAX.get(k, 0) + 1) for k in kind], np.int8)
    n_points = np.where(kind == MapKind.STOP_SIGN, rng.integers(0, 2, m), rng.integers(0, 6, m))
    n_points[kind == MapKind.UNSET] = 0
    lane = kind == MapKind.LANE
    n_entry = np.where(lane, rng.integers(0, 3, m), 0)
    n_exit = np.where(lane, rng.integers(0, 3, m), 0)
    n_stop = np.where(kind == MapKind.STOP_SIGN, rng.integers(0, 3, m), 0)
    # Signals: drop never-present lanes and order columns by first appearance (canonical form).
    present = rng.random((t, num_signal_lanes)) < 0.6
    present = present[:, present.any(0)]
    present = present[:, np.argsort(present.argmax(0), kind="stable")]
    s = present.shape[1]
    state = np.where(present, rng.integers(0, 9, (t, s)), 0).astype(np.int8)
    stop = np.where(present[..., None], rng.normal(0, 20, (t, s, 3)), 0.0)
    return ScenarioArrays(
        scenario_id=scenario_id,
        timestamps=np.round(np.arange(t) * 0.1 + rng.normal(0, 1e-5, t), 6),
        current_index=min(10, t - 1),
        sdc_index=int(rng.integers(0, a)) if a else -1,
        object_id=rng.choice(10_000, a, replace=False).astype(np.int64),
        object_type=rng.integers(0, 5, a).astype(np.int8),
        x=x,
        y=y,
        z=z,
        length=length,
        width=width,
        height=height,
        heading=heading,
        vx=vx,
        vy=vy,
        valid=valid,
        tracks_to_predict=rng.choice(max(a, 1), min(a, 2), replace=False).astype(np.int64),
        predict_difficulty=rng.integers(0, 3, min(a, 2)).astype(np.int8),
        objects_of_interest=rng.integers(0, 10_000, 1).astype(np.int64),
        map_id=rng.choice(2**40, m, replace=False).astype(np.int64),
        map_kind=kind,
        map_subtype=subtype,
        map_point_offsets=csr_offsets(n_points),
        map_points=rng.normal(0, 100, (int(n_points.sum()), 3)),
        lane_speed_limit_mph=np.where(lane, rng.choice([0.0, 15.0, 45.0], m), 0.0),
        lane_interpolating=lane & (rng.random(m) < 0.3),
        lane_entry_offsets=csr_offsets(n_entry),
        lane_entry=rng.integers(0, 2**40, int(n_entry.sum())).astype(np.int64),
        lane_exit_offsets=csr_offsets(n_exit),
        lane_exit=rng.integers(0, 2**40, int(n_exit.sum())).astype(np.int64),
        stop_sign_lane_offsets=csr_offsets(n_stop),
        stop_sign_lane=rng.integers(0, 2**40, int(n_stop.sum())).astype(np.int64),
        signal_lane_id=rng.choice(2**40, s, replace=False).astype(np.int64),
        signal_present=present,
        signal_state=state,
        signal_stop_point=stop,
        extras={
            "lane_topology_bytes": np.zeros(0, np.uint8),
            "lane_topology_offsets": np.zeros(m + 1, np.int64),
        },
    )


def assert_arrays_equal(a: ScenarioArrays, b: ScenarioArrays) -> None:
    """Every field equal, with the same dtype and shape (NaN equals NaN)."""
    for f in dataclasses.fields(ScenarioArrays):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if f.name == "extras":
            assert va.keys() == vb.keys(), f.name
            for key in va:
                _assert_array_equal(va[key], vb[key], f"extras[{key}]")
        elif isinstance(va, np.ndarray):
            _assert_array_equal(va, vb, f.name)
        else:
            assert va == vb, f.name


def _assert_array_equal(va: np.ndarray, vb: np.ndarray, name: str) -> None:
    assert va.dtype == vb.dtype, f"{name}: {va.dtype} != {vb.dtype}"
    assert va.shape == vb.shape, f"{name}: {va.shape} != {vb.shape}"
    assert np.array_equal(va, vb, equal_nan=va.dtype.kind == "f"), name


@pytest.fixture()
def synthetic_file(tmp_path: Path) -> Path:
    """A TFRecord file with three synthetic scenarios written by our own writer."""
    from drope_traj.womd import TFRecordWriter, arrays_to_scenario

    path = tmp_path / "synthetic.tfrecord"
    with TFRecordWriter(path) as writer:
        for seed in range(3):
            arrays = make_arrays(seed, num_objects=5, num_steps=91, scenario_id=f"syn{seed}")
            writer.write(arrays_to_scenario(arrays).SerializeToString())
    return path
