"""The synthetic inputs every test builds: scenarios, scene batches, shards, tiny networks.

One module for all of them, no Waymo data needed (fixtures live in the conftests and call these):

- :func:`make_scenario`: objects drive smooth random controls through the real kinematic model at
  10 Hz over a few straight lanes, road lines, a crosswalk and a stop sign, one lane with a signal
  (the data, reliability and benchmark tests); :func:`make_shards` / :func:`raw_inputs` write them
  as TFRecords and shards.
- :func:`road_scenario` / :func:`make_rollouts`: a straight two-lane road with edges and one signal,
  and noisy rollouts of its log (the WOSAC metrics and the submission).
- :func:`tiny_scenario` / :func:`make_split`: vehicles on four 40 m lanes, preprocessed by the data
  package's own ``preprocess`` into the shards of the app runs (``tests/tiny_run.py``).
- :func:`make_arrays`: random but canonical ``ScenarioArrays`` (the WOMD file layer's round trips).
- :func:`synthetic_batch` / :func:`tiny_net`: kinematically consistent ``SceneBatch``es and a small
  network (the model and nn tests).
- :func:`tiny_generate_config`: the tiny SUMO generate config (the sumo and generated-parity tests).

The real WOMD sample lives outside the repository (Waymo's licence forbids committing it), at
``<repo>/../shared/womd``; the fixtures that need it skip when it is absent.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import torch
from filelock import FileLock
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_STEPS
from drope_traj.core.paths import CONF_DIR
from drope_traj.data.batch import SceneBatch
from drope_traj.data.scene import SceneConfig
from drope_traj.data.writing import preprocess
from drope_traj.kinematics import ActionSpace
from drope_traj.nn.attention.head_by_head import HeadByHeadAttention
from drope_traj.nn.network import DRoPETraj
from drope_traj.sumo.config import GenerateConfig, build_config
from drope_traj.sumo.generator import generate_dataset
from drope_traj.womd import arrays_to_scenario, write_records
from drope_traj.womd.arrays import MapKind, ObjectType, ScenarioArrays, SignalState, csr_offsets
from drope_traj.womd.rollouts import ScenarioRolloutArrays
from drope_traj.womd.submission import SubmissionMetadata

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_WOMD = (REPO_ROOT / ".." / "shared" / "womd").resolve()
#: The public one-scenario TFRecord, its submission and the official 2025 metrics of that pair.
SCENARIO_FILE = SHARED_WOMD / "motion_data_one_scenario.tfrecord"
SUBMISSION_FILE = SHARED_WOMD / "test_submission.binproto"
OFFICIAL_FILE = SHARED_WOMD / "test_submission.official_metrics_2025.json"

#: The kinematic model as an unbounded 10 Hz integrator (one 0.1 s sub-step per control), which
#: turns random controls into the synthetic logs of the tests: ``LOG_10HZ.integrate(s0, a, w)``.
LOG_10HZ = ActionSpace(accel_bins=(0.0,), yaw_rate_bins=(0.0,), dt=0.1, substeps=1)


# ------------------------------------------------------------------------------------------------
# Generic random scenarios (random controls, a small full map) and the shards made of them.
# ------------------------------------------------------------------------------------------------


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


# ------------------------------------------------------------------------------------------------
# A straight two-lane road with edges and one signal, and noisy rollouts on it (the metrics).
# ------------------------------------------------------------------------------------------------


def road_scenario(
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


SUBMISSION_META = SubmissionMetadata(
    account_name="me@example.com",
    unique_method_name="drope-traj-test",
    authors=("A. Author",),
    affiliation="Lab",
    uses_lidar_data=False,
    uses_camera_data=False,
    uses_public_model_pretraining=False,
    num_model_parameters="3M",
    acknowledge_complies_with_closed_loop_requirement=True,
    description="test",
)


# ------------------------------------------------------------------------------------------------
# Tiny scenarios on four straight lanes, as shards for the app runs (tests/tiny_run.py).
# ------------------------------------------------------------------------------------------------


def tiny_scenario(seed: int, num_objects: int = 5) -> ScenarioArrays:
    """A 91-step scenario: object 0 is the sdc; four 40 m lanes; one object appears late."""
    rng = np.random.default_rng(seed)
    a, t = num_objects, 91
    state0 = torch.tensor(
        np.stack(
            [
                rng.uniform(-20, 0, a),
                4.0 * rng.integers(0, 4, a),
                rng.normal(0, 0.05, a),
                rng.uniform(3, 12, a),
            ],
            -1,
        )
    )
    accel = torch.tensor(rng.normal(0, 0.5, (a, t - 1)))
    yaw = torch.tensor(rng.normal(0, 0.02, (a, t - 1)))
    traj = torch.cat((state0[:, None], LOG_10HZ.integrate(state0, accel, yaw)), 1).numpy()
    valid = np.ones((a, t), bool)
    valid[-1, :20] = False
    ones = np.ones((a, t), np.float32)
    lanes = [
        np.stack([np.linspace(-30, 60, 10), np.full(10, 4.0 * k), np.zeros(10)], -1)
        for k in range(4)
    ]
    m = len(lanes)
    return ScenarioArrays(
        scenario_id=f"tiny{seed:05d}",
        timestamps=np.arange(t) * 0.1,
        current_index=10,
        sdc_index=0,
        object_id=np.arange(a, dtype=np.int64) + 1,
        object_type=np.ones(a, np.int8),
        x=traj[..., 0] + 500.0,
        y=traj[..., 1] - 300.0,
        z=np.zeros((a, t)),
        length=ones * 4.5,
        width=ones * 2.0,
        height=ones * 1.6,
        heading=traj[..., 2].astype(np.float32),
        vx=(traj[..., 3] * np.cos(traj[..., 2])).astype(np.float32),
        vy=(traj[..., 3] * np.sin(traj[..., 2])).astype(np.float32),
        valid=valid,
        tracks_to_predict=np.array([1, 2], np.int64),
        predict_difficulty=np.array([1, 1], np.int8),
        objects_of_interest=np.zeros(0, np.int64),
        map_id=np.arange(m, dtype=np.int64) + 100,
        map_kind=np.full(m, MapKind.LANE, np.int8),
        map_subtype=np.full(m, 2, np.int8),
        map_point_offsets=csr_offsets([len(p) for p in lanes]),
        map_points=np.concatenate(lanes) + [500.0, -300.0, 0.0],
        lane_speed_limit_mph=np.full(m, 25.0),
        lane_interpolating=np.zeros(m, bool),
        lane_entry_offsets=np.zeros(m + 1, np.int64),
        lane_entry=np.zeros(0, np.int64),
        lane_exit_offsets=np.zeros(m + 1, np.int64),
        lane_exit=np.zeros(0, np.int64),
        stop_sign_lane_offsets=np.zeros(m + 1, np.int64),
        stop_sign_lane=np.zeros(0, np.int64),
        signal_lane_id=np.zeros(0, np.int64),
        signal_present=np.zeros((t, 0), bool),
        signal_state=np.zeros((t, 0), np.int8),
        signal_stop_point=np.zeros((t, 0, 3)),
    )


def make_split(
    root: Path, name: str, num_scenes: int, space: ActionSpace, scenes_per_shard: int = 2
) -> Path:
    """``num_scenes`` tiny scenarios -> TFRecord -> shards in ``root / name``; returns the shard
    folder."""
    raw = root / f"{name}_raw"
    raw.mkdir(parents=True, exist_ok=True)
    seed0 = {"train": 0, "val": 10_000, "test": 20_000}[name]
    write_records(
        raw / f"{name}.tfrecord",
        [
            arrays_to_scenario(tiny_scenario(seed0 + i)).SerializeToString()
            for i in range(num_scenes)
        ],
    )
    config = SceneConfig(max_agents=8, max_map_tokens=32, points_per_token=5)
    preprocess(
        str(raw / "*.tfrecord"), root / name, space, config, scenes_per_shard=scenes_per_shard
    )
    return root / name


# ------------------------------------------------------------------------------------------------
# Canonical random arrays (round trips of the WOMD file layer).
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


# ------------------------------------------------------------------------------------------------
# Scene batches and networks built in memory (the model and nn tests).
# ------------------------------------------------------------------------------------------------


def tiny_action_space() -> ActionSpace:
    """A 5 x 5 action grid: small vocabulary, fast tests."""
    return ActionSpace.from_grid(num_accel=5, max_accel=4.0, num_yaw_rate=5, max_yaw_rate=0.6)


def synthetic_batch(
    space: ActionSpace,
    batch_size: int = 2,
    num_agents: int = 6,
    num_map: int = 10,
    num_points: int = 5,
    seed: int = 0,
    dtype: torch.dtype = torch.float32,
) -> SceneBatch:
    """A random but self-consistent ``SceneBatch`` (last agent of scene 1 is padding)."""
    g = torch.Generator().manual_seed(seed)
    b, a, t, m, p = batch_size, num_agents, TOKEN_NUM_STEPS, num_map, num_points
    agent_type = torch.randint(1, 4, (b, a), generator=g)
    state0 = torch.cat(
        (
            torch.rand(b, a, 2, generator=g) * 60 - 30,
            torch.rand(b, a, 1, generator=g) * 2 * math.pi - math.pi,
            torch.rand(b, a, 1, generator=g) * 10,
        ),
        dim=-1,
    ).to(dtype)  # [B, A, 4]
    action = torch.randint(0, space.num_actions, (b, a, t - 1), generator=g)  # [B, A, T - 1]
    states = torch.cat(
        (state0[:, :, None], space.replay(state0, action, agent_type)), dim=2
    )  # [B, A, T, 4]
    agent_mask = torch.ones(b, a, dtype=torch.bool)
    agent_mask[-1, -1] = False
    valid = agent_mask[:, :, None].expand(b, a, t).clone()
    valid[0, 0, :TOKEN_CURRENT_STEP] = False  # appears at the current step
    labels = torch.cat((action, torch.full((b, a, 1), -1)), dim=2)
    labels = labels.masked_fill(~(valid & torch.roll(valid, -1, dims=2)), -1)
    labels[:, :, -1] = -1
    prev = torch.cat((torch.full((b, a, 1), -1), labels[:, :, :-1]), dim=2)
    speed = states[..., 3]
    map_points = torch.stack(
        (torch.linspace(-5, 5, p).expand(b, m, p), torch.zeros(b, m, p)), dim=-1
    ).to(dtype)
    map_mask = torch.ones(b, m, dtype=torch.bool)
    map_mask[1, -2:] = False
    return SceneBatch(
        agent_mask=agent_mask,
        agent_id=torch.arange(a).expand(b, a) + 100,
        agent_type=agent_type,
        agent_size=torch.tensor([4.5, 2.0, 1.6], dtype=dtype).expand(b, a, 3).clone(),
        agent_pos=states[..., :2].contiguous(),
        agent_heading=states[..., 2].contiguous(),
        agent_speed=speed,
        agent_vel_local=torch.stack((speed, torch.zeros_like(speed)), dim=-1),
        agent_log_pos=states[..., :2].clone(),
        agent_log_heading=states[..., 2].clone(),
        agent_log_speed=speed.clone(),
        agent_valid=valid,
        action=labels,
        prev_action=prev,
        agent_sim_mask=valid[:, :, TOKEN_CURRENT_STEP].clone(),
        agent_eval_mask=valid[:, :, TOKEN_CURRENT_STEP].clone(),
        agent_z=torch.zeros(b, a, dtype=dtype),
        sdc_index=torch.zeros(b, dtype=torch.long),
        map_mask=map_mask,
        map_points=map_points,
        map_pos=(torch.rand(b, m, 2, generator=g) * 60 - 30).to(dtype),
        map_heading=(torch.rand(b, m, generator=g) * 2 * math.pi - math.pi).to(dtype),
        map_kind=torch.randint(1, 4, (b, m), generator=g),
        map_subtype=torch.randint(0, 3, (b, m), generator=g),
        map_light=torch.randint(0, 9, (b, m, t), generator=g),
        map_feature=torch.arange(m).expand(b, m).clone(),
        origin=torch.zeros(b, 2, dtype=torch.float64),
        scenario_id=[f"synthetic-{seed}-{i}" for i in range(b)],
        source=["" for _ in range(b)],
        record_index=torch.arange(b),
    )


#: The paper's network (no attention radii, no map anchor): what the network tests were written
#: for (the code defaults are conf/model/default.yaml's radii and anchor).
PAPER_NET = dict(a2a_radius=None, a2m_radius=None, m2m_radius=None, map_anchor=False)


def tiny_net(space: ActionSpace, **overrides) -> DRoPETraj:
    kwargs = dict(dim=32, num_heads=4, num_layers=2, max_steps=TOKEN_NUM_STEPS - 1, **PAPER_NET)
    kwargs.update(overrides)
    torch.manual_seed(0)
    return DRoPETraj(
        attention=functools.partial(HeadByHeadAttention), num_actions=space.num_actions, **kwargs
    ).eval()


# ------------------------------------------------------------------------------------------------
# SUMO-generated scenes: the tiny generate config.
# ------------------------------------------------------------------------------------------------


#: Small SUMO nets and a short warm-up (generate.yaml overrides; the wheel test uses them too).
TINY_SUMO = [
    "network.families=[grid,spider]",
    "network.family_weights=[0.6,0.4]",
    "network.grid_junctions=[3,4]",
    "network.grid_attach_m=[0,0]",
    "network.spider_arms=[4,5]",
    "network.spider_circles=[2,2]",
    "network.max_car_lane_km=12",
    "scenes.warmup_s=100",
    "scenes.max_sdcs_per_window=3",
]
#: Small nets, short warm-up, few scenes: the whole dataset takes a few seconds per shard.
TINY_GENERATE = ["num_scenes=6", "scenes_per_shard=4", "seed=7", "workers=2", *TINY_SUMO]


def tiny_generate_config(output_dir: Path, overrides: list[str] | None = None) -> GenerateConfig:
    """The tiny test config composed from the real ``conf/generate.yaml``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            "generate", overrides=[*TINY_GENERATE, f"output_dir={output_dir}", *(overrides or [])]
        )
    GlobalHydra.instance().clear()
    return build_config(cfg)


def tiny_sumo_dataset(out: Path) -> Path:
    """The tiny dataset generated into ``out`` unless a complete one is there. Under pytest-xdist
    every worker asks for the same dataset; a file lock next to ``out`` makes the first worker
    build it and the others reuse it."""
    with FileLock(str(out) + ".lock"):
        if not (out / "manifest.json").exists() or not _complete(out):
            generate_dataset(tiny_generate_config(out), progress=False)
    return out


def _complete(out: Path) -> bool:
    return json.loads((out / "manifest.json").read_text()).get("complete", False)
