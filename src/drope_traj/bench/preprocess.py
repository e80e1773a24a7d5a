"""``drope-bench preprocess``: preprocessing rate per process and loader throughput.

1. Preprocessing, one process, one torch thread (what each ``drope-preprocess`` worker does):
   parse + convert (``scenario_to_arrays``), agent arrays and action labels, map tokens, for the
   real WOMD scenario (repeated) and for generated scenes; scenes/s and ms per stage.
2. Writing: ``preprocess()`` into a temporary folder (shards + manifest), scenes/s.
3. Loading: ``SceneStream`` + ``EpochLoader`` with ``--loader-workers`` workers streaming those
   shards for ``--loader-seconds``, scenes/s and batches/s at ``--batch-size``, decoding the model
   members only as the training loader does (the ``log`` payload is skipped). Compare with the
   training step rate: the loader keeps up when batches/s exceeds steps/s.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from drope_traj.data.datamodule import EpochLoader
from drope_traj.data.dataset import SceneStream
from drope_traj.data.scene import (
    SceneConfig,
    agent_arrays,
    cap_map,
    map_tokens,
    select_agents,
    two_hz_indices,
)
from drope_traj.data.writing import preprocess
from drope_traj.kinematics import ActionSpace
from drope_traj.womd import expand_paths, iter_records_with_offsets, protos
from drope_traj.womd.convert import scenario_to_arrays


def _stage_times(
    payloads: list[bytes], space: ActionSpace, config: SceneConfig
) -> dict[str, float]:
    """Mean seconds per scene of each stage over ``payloads``."""
    parse = agents = tokens = 0.0
    for payload in payloads:
        t0 = time.perf_counter()
        sc = scenario_to_arrays(protos.Scenario.FromString(payload))
        t1 = time.perf_counter()
        idx = two_hz_indices(sc.num_steps, sc.current_index)
        origin = np.array([sc.x[sc.sdc_index, 10], sc.y[sc.sdc_index, 10]])
        keep, _, _ = select_agents(sc, idx, config.max_agents)
        scene = agent_arrays(sc, keep, idx, origin, space, config)
        t2 = time.perf_counter()
        anchors = scene["agent_log_pos"][:, :3][scene["agent_valid"][:, :3]].astype(np.float64)
        cap_map(map_tokens(sc, idx, origin, config), anchors, config.max_map_tokens)
        t3 = time.perf_counter()
        parse, agents, tokens = parse + t1 - t0, agents + t2 - t1, tokens + t3 - t2
    n = len(payloads)
    total = (parse + agents + tokens) / n
    return {
        "scenes": n,
        "parse_ms": 1e3 * parse / n,
        "agents_labels_ms": 1e3 * agents / n,
        "map_ms": 1e3 * tokens / n,
        "scenes_per_s": 1.0 / total,
    }


def _payloads(pattern: str, limit: int) -> list[bytes]:
    out = []
    for path in expand_paths(pattern):
        for _, _, payload in iter_records_with_offsets(path):
            out.append(payload)
            if len(out) >= limit:
                return out
    return out


def _loader_rate(root: Path, workers: int, batch_size: int, seconds: float) -> dict[str, float]:
    ds = SceneStream(
        str(root), batch_size=batch_size, shuffle=True, seed=0, groups=("model",)
    )  # as training reads
    ds.set_distributed(0, 1, workers)
    loader = EpochLoader(ds, workers)
    scenes = batches = epochs = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for batch in loader:  # includes worker start-up each epoch, as in training
            scenes += batch.batch_size
            batches += 1
        epochs += 1
    elapsed = time.perf_counter() - start
    return {
        "workers": workers,
        "batch_size": batch_size,
        "epochs": epochs,
        "scenes": scenes,
        "scenes_per_s": scenes / elapsed,
        "batches_per_s": batches / elapsed,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--real", default="../shared/womd/motion_data_one_scenario.tfrecord")
    parser.add_argument(
        "--real-repeat", type=int, default=5, help="times the real scenario is processed"
    )
    parser.add_argument("--generated", default="data/generated/train/*.tfrecord*")
    parser.add_argument("--max-generated", type=int, default=32)
    parser.add_argument("--loader-workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--loader-seconds", type=float, default=20.0)
    parser.add_argument("--out", default="results/preprocess")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    space, config = ActionSpace.from_grid(), SceneConfig()
    rows = []
    datasets = []
    if Path(args.real).is_file():
        datasets.append(("womd", _payloads(args.real, 1) * args.real_repeat))
    gen = _payloads(args.generated, args.max_generated)
    if gen:
        datasets.append(("generated", gen))
    for name, payloads in datasets:
        rows.append({"data": name, "stage": "scene", **_stage_times(payloads, space, config)})
    loader_rows = []
    if gen:
        tmp = Path(tempfile.mkdtemp(prefix="bench-preprocess-"))
        try:
            t0 = time.perf_counter()
            manifest = preprocess(
                args.generated, tmp, space, config, scenes_per_shard=8, num_workers=1
            )
            write_s = time.perf_counter() - t0
            rows.append(
                {
                    "data": "generated",
                    "stage": "write_all_files",
                    "scenes": manifest["num_scenes"],
                    "scenes_per_s": manifest["num_scenes"] / write_s,
                }
            )
            size = sum(p.stat().st_size for p in tmp.glob("*.tar"))
            rows[-1]["bytes_per_scene"] = size / max(1, manifest["num_scenes"])
            loader_rows.append(
                _loader_rate(tmp, args.loader_workers, args.batch_size, args.loader_seconds)
            )
        finally:
            shutil.rmtree(tmp)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for r in rows for k in r})
    with open(out.with_suffix(".csv"), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    meta = {
        "preprocess": rows,
        "loader": loader_rows,
        "machine": platform.platform(),
        "cpus": torch.get_num_threads(),
        "torch": torch.__version__,
        "num_actions": space.num_actions,
        "args": vars(args),
    }
    with open(out.with_suffix(".json"), "w") as fh:
        json.dump(meta, fh, indent=1)
    for r in rows:
        print(json.dumps(r))
    for r in loader_rows:
        print(json.dumps(r))
    return 0
