"""Fixtures for the WOSAC metric tests: the public WOMD pair (skipped when absent), a tiny
synthetic scenario built in code (a straight two-lane road with edges and one signal), and the
tiny SUMO dataset of ``tests/sumo`` (generated once per session, shared with those tests)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from drope_traj.womd.arrays import MapKind, ObjectType, ScenarioArrays, SignalState, csr_offsets
from drope_traj.womd.rollouts import ScenarioRolloutArrays
from tests.sumo.conftest import shared_root, tiny_dataset  # noqa: F401  (re-exported fixtures)

REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_WOMD = (REPO_ROOT / ".." / "shared" / "womd").resolve()
SCENARIO_FILE = SHARED_WOMD / "motion_data_one_scenario.tfrecord"
SUBMISSION_FILE = SHARED_WOMD / "test_submission.binproto"
OFFICIAL_FILE = SHARED_WOMD / "test_submission.official_metrics_2025.json"


@pytest.fixture(scope="session")
def womd_pair() -> tuple[Path, Path, dict]:
    """``(scenario tfrecord, submission binproto, official 2025 metrics)``; skips if absent."""
    if not (SCENARIO_FILE.is_file() and SUBMISSION_FILE.is_file() and OFFICIAL_FILE.is_file()):
        pytest.skip(f"public WOMD pair not found under {SHARED_WOMD}")
    return SCENARIO_FILE, SUBMISSION_FILE, json.loads(OFFICIAL_FILE.read_text())


@pytest.fixture(scope="session")
def womd_arrays(womd_pair):
    """The public scenario and its submission as arrays."""
    from drope_traj.womd.convert import load_scenarios
    from drope_traj.womd.submission import read_submission

    scenario_file, submission_file, _ = womd_pair
    return next(load_scenarios(scenario_file)), next(read_submission(submission_file))


def make_scenario(
    num_objects: int = 5,
    scenario_id: str = "synthetic0001",
    speed: float = 10.0,
    seed: int = 0,
) -> ScenarioArrays:
    """A straight east-bound road at y in [-4, 4] with vehicles queued along it.

    Road edges: y = -4 running east and y = +4 running west (road on their left). One lane per
    direction... only the east-bound lane (y = -2) is a surface street with a signal whose stop
    point is at x = 60 and that is red from step 40 on. Object 0 is the SDC; objects 1 and 2 are
    tracks to predict; the last object is invalid at the current step (not a sim agent).
    """
    rng = np.random.default_rng(seed)
    t = 91
    a = num_objects
    steps = np.arange(t) * 0.1
    x0 = -30.0 * np.arange(a)[:, None] + rng.uniform(-1, 1, (a, 1))
    x = x0 + speed * steps[None, :]
    y = np.full((a, t), -2.0) + rng.normal(0, 0.05, (a, t))
    z = np.zeros((a, t))
    heading = np.zeros((a, t), np.float32) + rng.normal(0, 0.01, (a, t)).astype(np.float32)
    valid = np.ones((a, t), bool)
    valid[-1, 5:15] = False  # the last object is not valid at step 10
    valid[1, 50:53] = False  # a gap in a scored object's future
    x[~valid] = 0.0
    y[~valid] = 0.0
    edge_x = np.linspace(-200, 200, 81)
    lane_x = np.linspace(60, 200, 29)  # signal-controlled lane starts at its stop line
    other_lane_x = np.linspace(-200, 60, 53)
    polylines = [
        np.stack([edge_x, np.full_like(edge_x, -4.0), np.zeros_like(edge_x)], 1),
        np.stack([edge_x[::-1], np.full_like(edge_x, 4.0), np.zeros_like(edge_x)], 1),
        np.stack([other_lane_x, np.full_like(other_lane_x, -2.0), np.zeros_like(other_lane_x)], 1),
        np.stack([lane_x, np.full_like(lane_x, -2.0), np.zeros_like(lane_x)], 1),
    ]
    kinds = [MapKind.ROAD_EDGE, MapKind.ROAD_EDGE, MapKind.LANE, MapKind.LANE]
    subtypes = [1, 1, 2, 2]
    m = len(polylines)
    offsets = csr_offsets([len(p) for p in polylines])
    zeros_m1 = np.zeros(m + 1, np.int64)
    signal_state = np.where(np.arange(t) >= 40, SignalState.STOP, SignalState.GO).astype(np.int8)
    return ScenarioArrays(
        scenario_id=scenario_id,
        timestamps=steps,
        current_index=10,
        sdc_index=0,
        object_id=np.arange(100, 100 + a, dtype=np.int64),
        object_type=np.full(a, ObjectType.VEHICLE, np.int8),
        x=x,
        y=y,
        z=z,
        length=np.full((a, t), 4.5, np.float32),
        width=np.full((a, t), 2.0, np.float32),
        height=np.full((a, t), 1.6, np.float32),
        heading=heading,
        vx=np.full((a, t), speed, np.float32),
        vy=np.zeros((a, t), np.float32),
        valid=valid,
        tracks_to_predict=np.array([1, 2], np.int64),
        predict_difficulty=np.array([1, 1], np.int8),
        objects_of_interest=np.zeros(0, np.int64),
        map_id=np.array([1, 2, 3, 4], np.int64),
        map_kind=np.array(kinds, np.int8),
        map_subtype=np.array(subtypes, np.int8),
        map_point_offsets=offsets,
        map_points=np.concatenate(polylines),
        lane_speed_limit_mph=np.zeros(m),
        lane_interpolating=np.zeros(m, bool),
        lane_entry_offsets=zeros_m1,
        lane_entry=np.zeros(0, np.int64),
        lane_exit_offsets=zeros_m1,
        lane_exit=np.zeros(0, np.int64),
        stop_sign_lane_offsets=zeros_m1,
        stop_sign_lane=np.zeros(0, np.int64),
        signal_lane_id=np.array([4], np.int64),
        signal_present=np.ones((t, 1), bool),
        signal_state=signal_state[:, None],
        signal_stop_point=np.tile(np.array([60.0, -2.0, 0.0]), (t, 1, 1)),
    )


def make_rollouts(
    scenario: ScenarioArrays, num_rollouts: int = 4, noise: float = 0.3, seed: int = 1
) -> ScenarioRolloutArrays:
    """Noisy copies of the logged future (constant-velocity where the log is invalid)."""
    rng = np.random.default_rng(seed)
    sim = np.nonzero(scenario.valid[:, 10])[0]
    steps = np.arange(1, 81) * 0.1
    v = np.asarray(scenario.vx)[sim, 10:11]
    base_x = scenario.x[sim, 10:11] + v * steps
    base_y = np.repeat(scenario.y[sim, 10:11], 80, axis=1)
    shape = (num_rollouts, len(sim), 80)
    return ScenarioRolloutArrays(
        scenario_id=scenario.scenario_id,
        object_id=scenario.object_id[sim].copy(),
        x=(base_x + rng.normal(0, noise, shape)).astype(np.float32),
        y=(base_y + rng.normal(0, noise, shape)).astype(np.float32),
        z=np.zeros(shape, np.float32),
        heading=np.repeat(scenario.heading[sim, 10:11], 80, axis=1)[None].repeat(num_rollouts, 0),
    )


@pytest.fixture
def synthetic() -> tuple[ScenarioArrays, ScenarioRolloutArrays]:
    scenario = make_scenario()
    return scenario, make_rollouts(scenario)
