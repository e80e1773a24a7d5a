"""Scenario TFRecords -> scene shards: parallel over input files, resumable, idempotent.

Each input file is one task. Its records are grouped by record index into chunks of
``scenes_per_shard`` (chunk ``k`` = records ``[k S, (k + 1) S)``), and chunk ``k`` becomes the
shard ``<file name>-<k:05d>.tar`` with its done-marker ``.json``. Because chunk membership
depends only on the record index, a re-run skips every chunk whose marker exists with the same
config hash (without parsing its records) and redoes the rest: an interrupted job resumes where
it stopped and a finished one is a no-op. Scenarios that cannot be used (damaged records,
protos that do not parse, scenes ``build_scene`` rejects) are skipped, with the reason, in the
marker and the manifest.

Cluster fan-out: ``num_jobs``/``job_index`` select every ``num_jobs``-th input file, so a Hydra
multirun over ``job_index`` (e.g. through the submitit SLURM launcher) splits the input files
between jobs with no overlap; every job then rebuilds ``manifest.json`` from all markers present,
and a last ``stage=manifest`` run (or any re-run) makes it complete.
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing as mp
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from google.protobuf.message import DecodeError
from tqdm import tqdm

from drope_traj.data.scene import SceneConfig, SceneError, build_scene
from drope_traj.data.shards import FORMAT_VERSION, MANIFEST, atomic_write_json, write_shard
from drope_traj.kinematics import ActionSpace
from drope_traj.womd import ReadStats, expand_paths, iter_records_with_offsets, protos
from drope_traj.womd.convert import scenario_to_arrays

log = logging.getLogger(__name__)


def config_hash(space: ActionSpace, scene: SceneConfig, scenes_per_shard: int) -> str:
    """Hash of everything that changes shard contents (16 hex chars)."""
    blob = json.dumps({"format_version": FORMAT_VERSION, "action_space": asdict(space),
                       "scene": asdict(scene), "scenes_per_shard": scenes_per_shard},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def space_hash(space: ActionSpace) -> str:
    """Hash of the action space alone (the DataModule checks it against the model's)."""
    return hashlib.sha256(json.dumps(asdict(space), sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class _Task:
    path: str
    output_dir: str
    space: ActionSpace
    scene: SceneConfig
    scenes_per_shard: int
    digest: str


def shard_name(path: str, chunk: int) -> str:
    return f"{Path(path).name}-{chunk:05d}"


def _marker(output_dir: Path, path: str, chunk: int) -> Path:
    return output_dir / f"{shard_name(path, chunk)}.json"


def _finished(task: _Task, chunk: int) -> bool:
    marker = _marker(Path(task.output_dir), task.path, chunk)
    if not marker.exists():
        return False
    digest = json.loads(marker.read_text()).get("config_hash")
    if digest != task.digest:
        raise RuntimeError(f"{marker} was written with config hash {digest}, this run has {task.digest}: "
                           "use a new output_dir or overwrite=true")
    return True


def _records(task: _Task, stats: ReadStats) -> Iterator[tuple[int, bytes]]:
    """``(record_index, payload)``; damaged framing is skipped by the reader and counted."""
    for index, _offset, payload in iter_records_with_offsets(task.path, skip_corrupt=True, stats=stats):
        yield index, payload


def _flush(task: _Task, chunk: int, scenes: list[dict], skipped: list[dict], seconds: float) -> dict:
    out = Path(task.output_dir)
    name = shard_name(task.path, chunk)
    if scenes:
        write_shard(out / f"{name}.tar", scenes)
    marker = {
        "config_hash": task.digest,
        "source": task.path,
        "chunk": chunk,
        "shard": f"{name}.tar" if scenes else None,
        "scenes": len(scenes),
        "scenario_ids": [str(s["scenario_id"]) for s in scenes],
        "skipped": skipped,
        "seconds": seconds,
        "num_agents_dropped": int(sum(int(s["num_agents_dropped"]) for s in scenes)),
        "num_sim_over_cap": int(sum(int(s["num_sim_over_cap"]) for s in scenes)),
        "num_map_dropped": int(sum(int(s["num_map_dropped"]) for s in scenes)),
    }
    atomic_write_json(_marker(out, task.path, chunk), marker)
    return marker


def process_file(task: _Task) -> dict:
    """Write every unfinished shard of one input file; returns counts for the progress bar."""
    torch.set_num_threads(1)  # one process per file: no thread oversubscription
    stats = ReadStats()
    per = task.scenes_per_shard
    done, written, scenes, skipped = set(), 0, [], []
    chunk, start = -1, time.perf_counter()
    for index, payload in _records(task, stats):
        k = index // per
        if k != chunk:
            if chunk >= 0 and chunk not in done:
                _flush(task, chunk, scenes, skipped, time.perf_counter() - start)
                written += len(scenes)
            chunk, scenes, skipped, start = k, [], [], time.perf_counter()
            if _finished(task, k):
                done.add(k)
        if k in done:
            continue
        try:
            arrays = scenario_to_arrays(protos.Scenario.FromString(payload))
            scenes.append(build_scene(arrays, task.space, task.scene, task.path, index))
        except (DecodeError, SceneError, ValueError, IndexError) as exc:
            skipped.append({"source": task.path, "record_index": index, "reason": f"{type(exc).__name__}: {exc}"})
            log.warning("%s record %d skipped: %s", task.path, index, exc)
    if chunk >= 0 and chunk not in done:
        _flush(task, chunk, scenes, skipped, time.perf_counter() - start)
        written += len(scenes)
    if stats.skipped:
        # Damaged framing: recorded in a marker of its own so the manifest reports it.
        atomic_write_json(Path(task.output_dir) / f"{Path(task.path).name}-read-errors.json",
                          {"config_hash": task.digest, "source": task.path, "errors": list(stats.errors)})
    return {"path": task.path, "written": written, "reused_chunks": len(done), "read_errors": stats.skipped}


def build_manifest(output_dir: Path, space: ActionSpace, scene: SceneConfig, scenes_per_shard: int) -> dict:
    """Collect every marker in ``output_dir`` into ``manifest.json`` (atomic) and return it."""
    digest = config_hash(space, scene, scenes_per_shard)
    shards, skipped, seconds = [], [], 0.0
    drops = {"num_agents_dropped": 0, "num_sim_over_cap": 0, "num_map_dropped": 0}
    for marker_path in sorted(output_dir.glob("*.json")):
        if marker_path.name == MANIFEST:
            continue
        marker = json.loads(marker_path.read_text())
        if marker.get("config_hash") != digest:
            raise RuntimeError(f"{marker_path} has config hash {marker.get('config_hash')}, expected {digest}")
        if "errors" in marker:
            skipped += [{"source": marker["source"], "record_index": None, "reason": e} for e in marker["errors"]]
            continue
        skipped += marker["skipped"]
        seconds += marker["seconds"]
        for key in drops:
            drops[key] += marker[key]
        if marker["shard"]:
            shards.append({"name": marker["shard"], "scenes": marker["scenes"], "source": marker["source"]})
    manifest = {
        "format_version": FORMAT_VERSION,
        "config_hash": digest,
        "action_space_hash": space_hash(space),
        "config": {"action_space": asdict(space), "scene": asdict(scene), "scenes_per_shard": scenes_per_shard},
        "num_shards": len(shards),
        "num_scenes": int(sum(s["scenes"] for s in shards)),
        "num_skipped": len(skipped),
        "skipped": skipped,
        "drops": drops,
        "process_seconds": seconds,
        "shards": shards,
    }
    manifest = json.loads(json.dumps(manifest))  # what readers get back (tuples -> lists)
    atomic_write_json(output_dir / MANIFEST, manifest)
    return manifest


def preprocess(
    inputs: str | list[str],
    output_dir: str | Path,
    space: ActionSpace,
    scene: SceneConfig,
    scenes_per_shard: int = 64,
    num_workers: int = 1,
    num_jobs: int = 1,
    job_index: int = 0,
    overwrite: bool = False,
) -> dict:
    """Preprocess every input file (or this job's share of them) and refresh the manifest.

    Args:
        inputs: a TFRecord path, glob, or list of them.
        output_dir: shard folder (one per split).
        space: action space the labels use.
        scene: scene settings.
        scenes_per_shard: records per shard.
        num_workers: processes (each takes whole input files).
        num_jobs: number of cluster jobs splitting the input files.
        job_index: this job (files ``job_index::num_jobs`` of the sorted list).
        overwrite: delete shards and markers written with another config first.

    Returns:
        The manifest.
    """
    if scenes_per_shard < 1 or num_workers < 1 or not 0 <= job_index < num_jobs:
        raise ValueError(f"need scenes_per_shard >= 1, num_workers >= 1, 0 <= job_index < num_jobs; got "
                         f"{scenes_per_shard}, {num_workers}, {job_index}, {num_jobs}")
    files = [str(p.resolve()) for p in expand_paths(inputs)]
    names = [Path(f).name for f in files]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"input files must have distinct names (shards are named after them): {dup}")
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    digest = config_hash(space, scene, scenes_per_shard)
    if overwrite:
        for old in list(out.glob("*.json")) + list(out.glob("*.tar")):
            if old.suffix == ".tar" or old.name == MANIFEST or json.loads(old.read_text()).get("config_hash") != digest:
                old.unlink()
    mine = files[job_index::num_jobs]
    tasks = [_Task(f, str(out), space, scene, scenes_per_shard, digest) for f in mine]
    log.info("preprocessing %d of %d input files into %s with %d processes", len(tasks), len(files), out, num_workers)
    bar = tqdm(total=len(tasks), desc="files", unit="file")
    if num_workers == 1 or len(tasks) <= 1:
        results = []
        for task in tasks:
            results.append(process_file(task))
            bar.update()
    else:
        with mp.get_context("spawn").Pool(min(num_workers, len(tasks))) as pool:
            results = []
            for res in pool.imap_unordered(process_file, tasks):
                results.append(res)
                bar.update()
    bar.close()
    written = sum(r["written"] for r in results)
    manifest = build_manifest(out, space, scene, scenes_per_shard)
    log.info("wrote %d scenes this run; manifest: %d scenes in %d shards, %d skipped", written,
             manifest["num_scenes"], manifest["num_shards"], manifest["num_skipped"])
    return manifest


__all__ = ["build_manifest", "config_hash", "preprocess", "process_file", "space_hash"]

