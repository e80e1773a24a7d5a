"""Fixtures for the data tests: small synthetic WOMD-like scenarios and shard folders.

Scenarios are built in memory (no Waymo data): objects drive smooth random controls through the
real kinematic model at 10 Hz, the map is a few straight lanes, road lines, a crosswalk and a
stop sign, and one lane carries a signal. The real WOMD sample lives at
``<repo>/../shared/womd``; tests that need it skip when it is absent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from drope_traj.data.scene import SceneConfig
from drope_traj.data.writing import preprocess
from drope_traj.kinematics import ActionSpace
from drope_traj.womd import arrays_to_scenario, write_records
from drope_traj.womd.arrays import MapKind, ScenarioArrays, SignalState, csr_offsets
from tests.conftest import LOG_10HZ

REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_WOMD = (REPO_ROOT / ".." / "shared" / "womd").resolve()
REAL_SCENARIO = SHARED_WOMD / "motion_data_one_scenario.tfrecord"


def small_space() -> ActionSpace:
    return ActionSpace.from_grid(num_accel=9, num_yaw_rate=9)


def small_config(**overrides) -> SceneConfig:
    return SceneConfig(
        **{"max_agents": 16, "max_map_tokens": 64, "points_per_token": 5, **overrides}
    )


def make_scenario(
    seed: int,
    num_objects: int = 8,
    scenario_id: str | None = None,
    offset: tuple[float, float] = (1000.0, -2000.0),
) -> ScenarioArrays:
    """A synthetic 91-step scenario; object 0 is the sdc, some objects appear late or vanish."""
    rng = np.random.default_rng(seed)
    a, t = num_objects, 91
    types = rng.choice([1, 1, 1, 2, 3], size=a).astype(np.int8)
    types[0] = 1
    state0 = torch.tensor(
        np.stack(
            [
                rng.normal(0, 30, a),
                rng.normal(0, 30, a),
                rng.uniform(-np.pi, np.pi, a),
                np.where(types == 2, rng.uniform(0, 2, a), rng.uniform(0, 15, a)),
            ],
            -1,
        )
    )
    accel = torch.tensor(rng.normal(0, 0.8, (a, 90)))
    yaw = torch.tensor(rng.normal(0, 0.1, (a, 90)))
    traj = torch.cat((state0[:, None], LOG_10HZ.integrate(state0, accel, yaw)), 1).numpy()
    valid = np.ones((a, t), bool)
    valid[a - 1, :30] = False  # appears late (not a sim agent)
    valid[a - 2, 60:] = False  # leaves
    valid[a - 3, 47] = False  # one missing 10 Hz step (on the 2 Hz grid: 45 ok, 50 ok) ...
    valid[a - 3, 55] = False  # ... and one on the 2 Hz grid
    x, y = traj[..., 0] + offset[0], traj[..., 1] + offset[1]
    heading = traj[..., 2].astype(np.float32) + np.float32(2 * np.pi) * (
        rng.random((a, 1)) < 0.3
    )  # unwrapped
    vx = (traj[..., 3] * np.cos(traj[..., 2])).astype(np.float32)
    vy = (traj[..., 3] * np.sin(traj[..., 2])).astype(np.float32)
    size = np.where(
        types[:, None] == 1,
        [4.5, 2.0, 1.6],
        np.where(types[:, None] == 2, [0.6, 0.6, 1.8], [1.8, 0.6, 1.7]),
    )
    ones = np.ones((a, t), np.float32)
    # Map: 4 straight lanes (one 60 m long -> 3 segments), 2 road lines, a crosswalk, a stop sign.
    polylines, kinds, subtypes = [], [], []
    for k in range(4):
        length = 60.0 if k == 0 else 20.0
        s = np.linspace(0, length, 13)
        polylines.append(
            np.stack(
                [s + offset[0] - 30, np.full_like(s, 4.0 * k) + offset[1], np.zeros_like(s)], -1
            )
        )
        kinds.append(MapKind.LANE)
        subtypes.append(2)
    for k in range(2):
        s = np.linspace(0, 30, 7)
        polylines.append(
            np.stack(
                [s + offset[0], np.full_like(s, 2.0 + 4 * k) + offset[1], np.zeros_like(s)], -1
            )
        )
        kinds.append(MapKind.ROAD_LINE)
        subtypes.append(6)
    polylines.append(
        np.array([[0, 0, 0], [4, 0, 0], [4, 8, 0], [0, 8, 0]], float)
        + [offset[0] + 10, offset[1] - 10, 0]
    )
    kinds.append(MapKind.CROSSWALK)
    subtypes.append(0)
    polylines.append(np.array([[offset[0] + 5.0, offset[1] + 5.0, 0.0]]))
    kinds.append(MapKind.STOP_SIGN)
    subtypes.append(0)
    m = len(polylines)
    map_id = np.arange(100, 100 + m, dtype=np.int64)
    signal_state = np.full((t, 1), SignalState.GO, np.int8)
    signal_state[40:] = SignalState.STOP
    return ScenarioArrays(
        scenario_id=scenario_id or f"synthetic{seed:04d}",
        timestamps=np.arange(t) * 0.1,
        current_index=10,
        sdc_index=0,
        object_id=np.arange(a, dtype=np.int64) + 1000,
        object_type=types,
        x=x,
        y=y,
        z=np.zeros((a, t)),
        length=ones * size[:, :1].astype(np.float32),
        width=ones * size[:, 1:2].astype(np.float32),
        height=ones * size[:, 2:3].astype(np.float32),
        heading=heading,
        vx=vx,
        vy=vy,
        valid=valid,
        tracks_to_predict=np.array([1, 2], np.int64),
        predict_difficulty=np.array([1, 1], np.int8),
        objects_of_interest=np.zeros(0, np.int64),
        map_id=map_id,
        map_kind=np.array(kinds, np.int8),
        map_subtype=np.array(subtypes, np.int8),
        map_point_offsets=csr_offsets([len(p) for p in polylines]),
        map_points=np.concatenate(polylines),
        lane_speed_limit_mph=np.where(np.array(kinds) == MapKind.LANE, 25.0, 0.0),
        lane_interpolating=np.zeros(m, bool),
        lane_entry_offsets=np.zeros(m + 1, np.int64),
        lane_entry=np.zeros(0, np.int64),
        lane_exit_offsets=np.zeros(m + 1, np.int64),
        lane_exit=np.zeros(0, np.int64),
        stop_sign_lane_offsets=csr_offsets([1 if k == MapKind.STOP_SIGN else 0 for k in kinds]),
        stop_sign_lane=np.array([100], np.int64),
        signal_lane_id=np.array([100], np.int64),
        signal_present=np.ones((t, 1), bool),
        signal_state=signal_state,
        signal_stop_point=np.zeros((t, 1, 3)),
    )


def write_tfrecord(path: Path, scenarios: list[ScenarioArrays]) -> Path:
    write_records(path, [arrays_to_scenario(s).SerializeToString() for s in scenarios])
    return path


def make_shards(root: Path, num_files: int, per_file: int, scenes_per_shard: int) -> Path:
    """TFRecords of synthetic scenarios preprocessed into ``root / 'shards'``."""
    raw = root / "raw"
    raw.mkdir(parents=True, exist_ok=True)
    for f in range(num_files):
        scen = [
            make_scenario(seed=f * 100 + i, num_objects=4 + (i % 3), scenario_id=f"f{f}s{i}")
            for i in range(per_file)
        ]
        write_tfrecord(raw / f"part-{f:03d}.tfrecord", scen)
    out = root / "shards"
    preprocess(
        str(raw / "*.tfrecord"),
        out,
        small_space(),
        small_config(),
        scenes_per_shard=scenes_per_shard,
    )
    return out


@pytest.fixture(scope="session")
def shard_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """24 scenes in 8 shards of 3 (from 2 files of 12): enough to split over 2 ranks x 2 workers."""
    return make_shards(
        tmp_path_factory.mktemp("shards"), num_files=2, per_file=12, scenes_per_shard=3
    )


@pytest.fixture(scope="session")
def real_scenario_path() -> Path:
    if not REAL_SCENARIO.is_file():
        pytest.skip(f"real WOMD sample not found at {REAL_SCENARIO}")
    return REAL_SCENARIO


def raw_inputs(tmp_path: Path, files: int = 2, per_file: int = 5) -> Path:
    """``files`` TFRecords of ``per_file`` small scenarios each under ``tmp_path / "raw"``."""
    raw = tmp_path / "raw"
    raw.mkdir()
    for f in range(files):
        write_tfrecord(
            raw / f"in-{f}.tfrecord",
            [make_scenario(f * 10 + i, scenario_id=f"s{f}_{i}") for i in range(per_file)],
        )
    return raw
