"""Tiny WOMD-like scenarios and scene shards for the app tests (train / eval / resume / sweep).

Vehicles drive smooth random controls through the real kinematic model at 10 Hz along a few
straight lanes; the shards are written by the data package's own ``preprocess`` so the tests
exercise the same path users take.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning import Callback, LightningModule, Trainer

from drope_traj.data.scene import SceneConfig
from drope_traj.data.writing import preprocess
from drope_traj.kinematics import ActionSpace
from drope_traj.womd import arrays_to_scenario, write_records
from drope_traj.womd.arrays import MapKind, ScenarioArrays, csr_offsets
from tests.conftest import LOG_10HZ

#: Overrides that shrink ``conf/action_space/default.yaml`` to a 5 x 5 grid for fast tests.
TINY_ACTION_SPACE = ["data.action_space.num_accel=5", "data.action_space.num_yaw_rate=5"]


def make_scenario(seed: int, num_objects: int = 5) -> ScenarioArrays:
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
            arrays_to_scenario(make_scenario(seed0 + i)).SerializeToString()
            for i in range(num_scenes)
        ],
    )
    config = SceneConfig(max_agents=8, max_map_tokens=32, points_per_token=5)
    preprocess(
        str(raw / "*.tfrecord"), root / name, space, config, scenes_per_shard=scenes_per_shard
    )
    return root / name


class RecordScenarios(Callback):
    """Append ``{"step": global_step, "ids": [...]}`` per training batch to a JSON-lines file."""

    def __init__(self, path: str) -> None:
        super().__init__()
        self.path = Path(path)

    def on_train_batch_start(
        self, trainer: Trainer, pl_module: LightningModule, batch: Any, batch_idx: int
    ) -> None:
        with self.path.open("a") as f:
            f.write(
                json.dumps({"step": trainer.global_step, "ids": list(batch.scenario_id)}) + "\n"
            )


def read_record(path: Path) -> dict[int, list[str]]:
    """What :class:`RecordScenarios` wrote, as ``{global_step: scenario ids}``."""
    return {r["step"]: r["ids"] for r in map(json.loads, path.read_text().splitlines())}
