"""Dataset generation: one simulation per shard, shards in parallel processes, resumable.

Layout of a dataset::

    OUTPUT_DIR/manifest.json                      counts, config, per-shard status
    OUTPUT_DIR/{train,val,test}/{split}-{shard:05d}.tfrecord

Each shard is made by one worker from its own seed: a fresh network, demand and SUMO run, whose
windows become that shard's scenes. So splits never share a seed or a network, a shard's bytes
depend only on the config and its seed (not on scheduling), and memory stays that of one
simulation however many scenes are requested. A shard file is written through
:class:`~drope_traj.womd.tfrecord.TFRecordWriter` (temporary file + rename), so an interrupted
run leaves no partial shard under a final name; the manifest, rewritten atomically after every
shard, lets the next run skip the finished ones.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing
import tempfile
import time
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path

import numpy as np

from drope_traj.core.fileio import atomic_write_json, temp_glob
from drope_traj.core.layout import WOMD_DT, WOMD_NUM_STEPS
from drope_traj.core.progress import Progress
from drope_traj.sumo.config import GenerateConfig
from drope_traj.sumo.demand import DemandDraw, draw_demand, write_trips, write_vtypes
from drope_traj.sumo.network import NetworkInfo, build_road_network
from drope_traj.sumo.roadmap import RoadMap, build_road_map
from drope_traj.sumo.scenes import Parked, WindowStats, iter_scenes, place_parked_cars
from drope_traj.sumo.simulate import Fcd, SignalSwitches, read_fcd, read_signal_switches, run_sumo
from drope_traj.sumo.tools import check_sumo
from drope_traj.womd.arrays import MapKind, ObjectType
from drope_traj.womd.convert import arrays_to_scenario
from drope_traj.womd.tfrecord import TFRecordWriter

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1
#: Scenes per simulated minute per car-lane-km, kept below what was measured (sumo-scenes.md §7.2:
#: 5-7.5 with 120 m SDC separation; ~4 here with 150 m); sets how long a shard's run lasts.
YIELD_PER_LANE_KM_MIN = 3.0
MAX_ATTEMPTS = 3


@dataclass(frozen=True)
class ShardSpec:
    """One shard to make."""

    split: str
    index: int
    num_scenes: int
    entropy: int  # the dataset seed
    split_index: int

    @property
    def relpath(self) -> str:
        return f"{self.split}/{self.split}-{self.index:05d}.tfrecord"

    def seed_sequence(self, attempt: int) -> np.random.SeedSequence:
        return np.random.SeedSequence(
            self.entropy, spawn_key=(self.split_index, self.index, attempt)
        )


@dataclass
class ShardResult:
    """What a worker reports back (all deterministic except ``seconds``)."""

    spec: ShardSpec
    num_scenes: int
    sumo_seed: int
    attempts: int
    network: dict
    mean_speed_mps: float
    windows: int
    jammed_windows: int
    objects_by_type: dict[str, int]
    map_features_by_kind: dict[str, int]
    seconds: float = field(default=0.0, compare=False)

    def manifest_entry(self) -> dict:
        return {
            "file": self.spec.relpath,
            "status": "done",
            "num_scenes": self.num_scenes,
            "sumo_seed": self.sumo_seed,
            "attempts": self.attempts,
            "network": self.network,
            "mean_speed_mps": round(self.mean_speed_mps, 3),
            "windows": self.windows,
            "jammed_windows": self.jammed_windows,
            "objects_by_type": self.objects_by_type,
            "map_features_by_kind": self.map_features_by_kind,
        }


def plan_shards(cfg: GenerateConfig) -> list[ShardSpec]:
    """Every shard of every split, in a fixed order."""
    shards = []
    for split_index, (name, count) in enumerate(cfg.split_counts().items()):
        for index, start in enumerate(range(0, count, cfg.scenes_per_shard)):
            shards.append(
                ShardSpec(
                    name, index, min(cfg.scenes_per_shard, count - start), cfg.seed, split_index
                )
            )
    return shards


def content_config(cfg: GenerateConfig) -> dict:
    """The settings that determine the bytes of the dataset (not where or how fast)."""
    out = dataclasses.asdict(cfg)
    for key in ("output_dir", "workers"):
        out.pop(key)
    out["split_counts"] = cfg.split_counts()
    return json.loads(json.dumps(out))


@dataclass
class Simulation:
    """The outputs of one simulated network that scenes are cut from."""

    sumo_seed: int
    network: NetworkInfo
    demand: DemandDraw
    fcd: Fcd
    signals: SignalSwitches
    road: RoadMap
    parked: Parked
    rng: np.random.Generator


def record_seconds(num_scenes: int, car_lane_km: float, attempt: int) -> float:
    """Simulated time after the warm-up expected to yield ``num_scenes`` (longer on retries)."""
    minutes = num_scenes / max(YIELD_PER_LANE_KM_MIN * car_lane_km, 1e-6)
    return min(max(60.0 * minutes, 60.0), 3600.0) * 2.5**attempt + WOMD_NUM_STEPS * WOMD_DT


def simulate(spec: ShardSpec, cfg: GenerateConfig, attempt: int, workdir: Path) -> Simulation:
    """Network, demand and SUMO run of one attempt, with the outputs parsed."""
    ss = spec.seed_sequence(attempt)
    sumo_seed = int(ss.generate_state(1)[0] % (2**31 - 1))
    rng = np.random.default_rng(ss)
    net = build_road_network(workdir, cfg.network, rng, sumo_seed)
    demand = draw_demand(cfg.demand, net.family, rng)
    vtypes = workdir / "vtypes.add.xml"
    write_vtypes(vtypes, demand)
    end_s = cfg.scenes.warmup_s + record_seconds(spec.num_scenes, net.car_lane_km, attempt)
    trips = write_trips(workdir, net.path, vtypes, demand, net.car_lane_km, end_s, sumo_seed)
    fcd_path, tls_path = run_sumo(
        workdir,
        net.path,
        trips,
        vtypes,
        end_s,
        max(cfg.scenes.warmup_s - 2 * WOMD_DT, 0.0),
        sumo_seed,
        demand.lanechange_duration_s,
    )
    road = build_road_map(net.path)
    parked = place_parked_cars(road, demand.parking_occupancy, rng)
    return Simulation(
        sumo_seed,
        net,
        demand,
        read_fcd(fcd_path),
        read_signal_switches(tls_path),
        road,
        parked,
        rng,
    )


def make_shard(spec: ShardSpec, cfg: GenerateConfig, out_path: Path) -> ShardResult:
    """Simulate until ``spec.num_scenes`` scenes exist and write them as one TFRecord shard.

    The simulated time is sized from the drawn network's expected yield. An attempt that falls
    short (e.g. its traffic jammed and the windows were dropped) is replaced by a new attempt
    with a new network and demand and a longer run; after the last attempt the shard keeps what
    it has, and the manifest records the count.
    """
    t0 = time.perf_counter()
    for attempt in range(MAX_ATTEMPTS):
        with tempfile.TemporaryDirectory(prefix="drope-sumo-") as tmp:
            sim = simulate(spec, cfg, attempt, Path(tmp))
        stats = WindowStats()
        key = f"{spec.entropy}/{spec.split}/{spec.index}/{attempt}"
        scenes = list(
            islice(
                iter_scenes(
                    sim.fcd, sim.signals, sim.road, sim.parked, cfg.scenes, sim.rng, key, stats
                ),
                spec.num_scenes,
            )
        )
        if len(scenes) == spec.num_scenes:
            break
        log.warning(
            "%s attempt %d gave %d of %d scenes (%d of %d windows jammed)",
            spec.relpath,
            attempt,
            len(scenes),
            spec.num_scenes,
            stats.jammed,
            stats.windows,
        )
    objects: Counter = Counter()
    features: Counter = Counter()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with TFRecordWriter(out_path) as writer:
        for scene in scenes:
            writer.write(arrays_to_scenario(scene).SerializeToString(deterministic=True))
            objects.update(ObjectType(int(t)).label for t in scene.object_type)
            features.update(MapKind(int(k)).label for k in scene.map_kind)
    net, demand = sim.network, sim.demand
    network = {
        "family": net.family,
        "car_lane_km": round(net.car_lane_km, 3),
        "junctions": net.num_junctions,
        "signals": net.num_signals,
        "sigma": round(demand.sigma, 3),
        "car_density": round(demand.car_density, 1),
        "parked_cars": len(sim.parked.kind),
    }
    return ShardResult(
        spec,
        len(scenes),
        sim.sumo_seed,
        attempt + 1,
        network,
        stats.mean_speed,
        stats.windows,
        stats.jammed,
        dict(sorted(objects.items())),
        dict(sorted(features.items())),
        time.perf_counter() - t0,
    )


# ------------------------------------------------------------------------------------------------
# Manifest and driver
# ------------------------------------------------------------------------------------------------


def _load_manifest(path: Path, config: dict) -> dict:
    """The existing manifest, or a fresh one; refuses a dataset made with other settings."""
    if not path.exists():
        return {}
    manifest = json.loads(path.read_text())
    if manifest.get("config") != config:
        raise ValueError(
            f"{path}: this output_dir holds a dataset generated with a different "
            "config; pick another output_dir or delete it to regenerate"
        )
    return {s["file"]: s for split in manifest["splits"].values() for s in split["shards"]}


def _manifest(config: dict, shards: list[ShardSpec], done: dict[str, dict]) -> dict:
    splits: dict[str, dict] = {}
    for spec in shards:
        entry = done.get(spec.relpath, {"file": spec.relpath, "status": "pending", "num_scenes": 0})
        split = splits.setdefault(spec.split, {"num_scenes": 0, "shards": []})
        split["shards"].append(entry)
        split["num_scenes"] += entry["num_scenes"] if entry["status"] == "done" else 0
    return {
        "version": MANIFEST_VERSION,
        "format": "waymo.open_dataset.Scenario TFRecord",
        "num_scenes": sum(s["num_scenes"] for s in splits.values()),
        "complete": all(spec.relpath in done for spec in shards),
        "config": config,
        "splits": splits,
    }


def _log_shard(res: ShardResult) -> None:
    log.info(
        "%s: %d scenes, %s net %.1f car-lane-km, mean speed %.2f m/s, %d/%d windows jammed, %.1f s",
        res.spec.relpath,
        res.num_scenes,
        res.network["family"],
        res.network["car_lane_km"],
        res.mean_speed_mps,
        res.jammed_windows,
        res.windows,
        res.seconds,
    )


@dataclass
class GenerateSummary:
    """End-of-run figures (``seconds_per_scene`` counts only the shards made in this run)."""

    num_scenes: int
    made_scenes: int
    skipped_shards: int
    objects_by_type: dict[str, int]
    map_features_by_kind: dict[str, int]
    seconds: float
    mean_speed_per_simulation: list[float]
    jammed_windows: int
    windows: int

    @property
    def seconds_per_scene(self) -> float:
        return self.seconds / max(self.made_scenes, 1)


def generate_dataset(cfg: GenerateConfig, progress: bool = True) -> GenerateSummary:
    """Make (or finish) the dataset described by ``cfg`` under ``cfg.output_dir``."""
    check_sumo()
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = content_config(cfg)
    shards = plan_shards(cfg)
    manifest_path = out / MANIFEST
    done = {
        k: v
        for k, v in _load_manifest(manifest_path, config).items()
        if v.get("status") == "done" and (out / k).exists()
    }
    todo = [s for s in shards if s.relpath not in done]
    skipped = len(shards) - len(todo)
    if skipped:
        log.info("resuming: %d of %d shards already done", skipped, len(shards))
    for stale in (*out.glob("*/" + temp_glob("*.tfrecord")), *out.glob(temp_glob(MANIFEST))):
        stale.unlink()  # left by a killed writer
    atomic_write_json(manifest_path, _manifest(config, shards, done), indent=2, sort_keys=False)

    t0 = time.perf_counter()
    made = 0
    results: list[ShardResult] = []
    bar = Progress(
        sum(s.num_scenes for s in todo), "generate", "scene", log=log, disable=not progress
    )
    # Fresh interpreters (spawn): workers inherit no threads or state from the caller.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=min(cfg.workers, max(len(todo), 1)), mp_context=ctx
    ) as pool:
        pending = {pool.submit(make_shard, s, cfg, out / s.relpath) for s in todo}
        try:
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    res = fut.result()
                    results.append(res)
                    done[res.spec.relpath] = res.manifest_entry()
                    atomic_write_json(
                        manifest_path, _manifest(config, shards, done), indent=2, sort_keys=False
                    )
                    made += res.num_scenes
                    _log_shard(res)
                    bar.update(res.spec.num_scenes)
        except BaseException:
            # A failed shard (or Ctrl-C) stops the run: queued shards are not started; the
            # finished ones are in the manifest and are skipped by the next run.
            for fut in pending:
                fut.cancel()
            raise
    bar.close()
    seconds = time.perf_counter() - t0
    objects: Counter = Counter()
    features: Counter = Counter()
    for entry in done.values():
        objects.update(entry["objects_by_type"])
        features.update(entry["map_features_by_kind"])
    return GenerateSummary(
        num_scenes=sum(e["num_scenes"] for e in done.values()),
        made_scenes=made,
        skipped_shards=skipped,
        objects_by_type=dict(sorted(objects.items())),
        map_features_by_kind=dict(sorted(features.items())),
        seconds=seconds,
        mean_speed_per_simulation=[round(r.mean_speed_mps, 2) for r in results],
        jammed_windows=sum(e["jammed_windows"] for e in done.values()),
        windows=sum(e["windows"] for e in done.values()),
    )
