"""Scenario TFRecords -> scene shards: parallel over input files, resumable, idempotent.

Each input file is one task. Its records are grouped by record index into chunks of
``scenes_per_shard`` (chunk ``k`` = records ``[k S, (k + 1) S)``), and chunk ``k`` becomes the
shard ``<file name>-<k:05d>.tar`` with its done-marker ``.json``. Because chunk membership
depends only on the record index, a re-run skips every chunk whose marker exists with the same
config hash (without parsing its records) and redoes the rest: an interrupted job resumes where
it stopped and a finished one is a no-op. Scenarios that cannot be used (damaged records,
protos that do not parse, scenes ``build_scene`` rejects or that break ``schema.SCHEMA``, e.g. a
non-finite position at a valid step) are skipped, with the reason, in the
marker and the manifest.

A marker counts only together with its shard: a marker whose shard is missing is redone. Writing
a chunk removes its old marker first, then replaces (``os.replace``) or removes its shard, then
writes the new marker, so at every moment a marker on disk describes the shard next to it.
``overwrite=true`` redoes only chunks made with another config (outputs of this config are kept):
each stale shard is replaced by its finished new version, never deleted up front; stale markers
and shards that the new config no longer produces are removed at the end, and the manifest is
removed while the folder is being converted (a reader then fails with "run drope-preprocess"
instead of reading a mixture). Any stop, re-run with the same arguments, converges to the folder an
uninterrupted run gives.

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

from drope_traj.core.errors import ConfigValueError, DataError, OutputConflictError
from drope_traj.core.fileio import atomic_write_json, temp_glob
from drope_traj.core.progress import Progress
from drope_traj.data.scene import SceneConfig, SceneError, build_scene
from drope_traj.data.schema import check_scene
from drope_traj.data.shards import FORMAT_VERSION, MANIFEST, write_shard
from drope_traj.kinematics import ActionSpace
from drope_traj.womd import ReadStats, expand_paths, iter_records_with_offsets, protos
from drope_traj.womd.convert import scenario_to_arrays

log = logging.getLogger(__name__)


def config_hash(space: ActionSpace, scene: SceneConfig, scenes_per_shard: int) -> str:
    """Hash of everything that changes shard contents (16 hex chars)."""
    blob = json.dumps(
        {
            "format_version": FORMAT_VERSION,
            "action_space": asdict(space),
            "scene": asdict(scene),
            "scenes_per_shard": scenes_per_shard,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def space_hash(space: ActionSpace) -> str:
    """Hash of the action space alone (the DataModule checks it against the model's)."""
    return hashlib.sha256(
        json.dumps(asdict(space), sort_keys=True, default=str).encode()
    ).hexdigest()[:16]


class NoScenesError(DataError, RuntimeError):
    """A non-empty input yielded no scene at all (every record was skipped)."""


@dataclass(frozen=True)
class _Task:
    path: str
    output_dir: str
    space: ActionSpace
    scene: SceneConfig
    scenes_per_shard: int
    digest: str
    overwrite: bool = False


def shard_name(path: str, chunk: int) -> str:
    return f"{Path(path).name}-{chunk:05d}"


def _marker(output_dir: Path, path: str, chunk: int) -> Path:
    return output_dir / f"{shard_name(path, chunk)}.json"


def _finished(task: _Task, chunk: int) -> bool:
    """Whether chunk ``chunk`` is done: its marker has this config and its shard (if any) exists."""
    marker = _marker(Path(task.output_dir), task.path, chunk)
    if not marker.exists():
        return False
    content = json.loads(marker.read_text())
    digest = content.get("config_hash")
    if digest != task.digest:
        if task.overwrite:
            return False  # redone; _flush replaces shard and marker
        raise OutputConflictError(
            f"{marker} was written with config hash {digest}, this run has {task.digest}: "
            "use a new output_dir or overwrite=true"
        )
    if content.get("shard") and not (marker.parent / content["shard"]).is_file():
        log.warning(
            "%s names shard %s, which is missing: redoing the chunk", marker, content["shard"]
        )
        return False
    return True


def _records(task: _Task, stats: ReadStats) -> Iterator[tuple[int, bytes]]:
    """``(record_index, payload)``; damaged framing is skipped by the reader and counted."""
    for index, _offset, payload in iter_records_with_offsets(
        task.path, skip_corrupt=True, stats=stats
    ):
        yield index, payload


def _flush(
    task: _Task, chunk: int, scenes: list[dict], skipped: list[dict], seconds: float
) -> dict:
    out = Path(task.output_dir)
    name = shard_name(task.path, chunk)
    # old marker first: from here until the new marker exists the chunk reads as unfinished
    _marker(out, task.path, chunk).unlink(missing_ok=True)
    if scenes:
        write_shard(
            out / f"{name}.tar", scenes
        )  # atomic: the old shard stays until the new one is complete
    else:
        (out / f"{name}.tar").unlink(missing_ok=True)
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
    done, written, scenes, skipped, records = set(), 0, [], [], 0
    chunk, start = -1, time.perf_counter()
    for index, payload in _records(task, stats):
        records += 1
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
            scene = build_scene(arrays, task.space, task.scene, task.path, index)
            check_scene(
                scene
            )  # e.g. NaN at a valid step of the raw log: skipped here, not a failed shard write
            scenes.append(scene)
        except (DecodeError, SceneError, ValueError, IndexError) as exc:
            skipped.append(
                {
                    "source": task.path,
                    "record_index": index,
                    "reason": f"{type(exc).__name__}: {exc}",
                }
            )
            log.warning("%s record %d skipped: %s", task.path, index, exc)
    if chunk >= 0 and chunk not in done:
        _flush(task, chunk, scenes, skipped, time.perf_counter() - start)
        written += len(scenes)
    errors = Path(task.output_dir) / f"{Path(task.path).name}-read-errors.json"
    if stats.skipped:
        # Damaged framing: recorded in a marker of its own so the manifest reports it.
        atomic_write_json(
            errors, {"config_hash": task.digest, "source": task.path, "errors": list(stats.errors)}
        )
    elif (
        errors.exists()
        and json.loads(errors.read_text()).get("config_hash") != task.digest
        and task.overwrite
    ):
        errors.unlink()
    _remove_leftovers(task, chunk + 1)
    return {
        "path": task.path,
        "written": written,
        "reused_chunks": len(done),
        "read_errors": stats.skipped,
        "records": records + stats.skipped,
    }


def _remove_leftovers(task: _Task, num_chunks: int) -> None:
    """Remove what this input file left that this config does not make: stale chunks, orphans,
    temps.

    Only this file's names are touched (in a cluster fan-out another job owns the other files).
    A stale marker is removed before its shard, so no marker ever names a missing shard.
    """
    out, name = Path(task.output_dir), Path(task.path).name
    for marker in sorted(out.glob(f"{name}-[0-9][0-9][0-9][0-9][0-9].json")):
        chunk = int(marker.stem.rsplit("-", 1)[1])
        if chunk >= num_chunks and json.loads(marker.read_text()).get("config_hash") != task.digest:
            if not task.overwrite:
                continue  # _finished refuses such a folder unless overwrite=true
            marker.unlink()
    for shard in sorted(out.glob(f"{name}-[0-9][0-9][0-9][0-9][0-9].tar")):
        marker = shard.with_suffix(".json")
        if not marker.exists() or json.loads(marker.read_text()).get("shard") != shard.name:
            # an orphan: its marker was removed (stale), never written (a stop) or names none
            shard.unlink()
    for tmp in out.glob(temp_glob(f"{name}-*")):
        tmp.unlink(missing_ok=True)  # a stop during a write


def _check_integers(**values: object) -> None:
    """Each option an integer (a Hydra override ``scenes_per_shard=abc`` arrives as a string).

    Raises:
        ConfigValueError: naming the key and the value.
    """
    for key, value in values.items():
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigValueError(
                f"{key}: expected an integer, got {type(value).__name__} {value!r}"
            )


def build_manifest(
    output_dir: Path,
    space: ActionSpace,
    scene: SceneConfig,
    scenes_per_shard: int,
    ignore_stale: bool = False,
) -> dict:
    """Collect every marker in ``output_dir`` into ``manifest.json`` (atomic) and return it.

    Args:
        ignore_stale: leave out markers of another config (an ``overwrite`` fan-out whose other
            jobs have not converted their files yet) instead of refusing.
    """
    _check_integers(scenes_per_shard=scenes_per_shard)
    digest = config_hash(space, scene, scenes_per_shard)
    shards, skipped, seconds = [], [], 0.0
    drops = {"num_agents_dropped": 0, "num_sim_over_cap": 0, "num_map_dropped": 0}
    stale = 0
    for marker_path in sorted(output_dir.glob("*.json")):
        if marker_path.name == MANIFEST:
            continue
        marker = json.loads(marker_path.read_text())
        if marker.get("config_hash") != digest:
            if ignore_stale:
                stale += 1
                continue
            raise OutputConflictError(
                f"{marker_path} has config hash {marker.get('config_hash')}, expected {digest}: "
                "use a new output_dir or overwrite=true"
            )
        if "errors" in marker:
            skipped += [
                {"source": marker["source"], "record_index": None, "reason": e}
                for e in marker["errors"]
            ]
            continue
        skipped += marker["skipped"]
        seconds += marker["seconds"]
        for key in drops:
            drops[key] += marker[key]
        if marker["shard"]:
            if not (output_dir / marker["shard"]).is_file():
                raise RuntimeError(
                    f"{marker_path} names shard {marker['shard']}, which is missing: "
                    "re-run drope-preprocess to redo it"
                )
            shards.append(
                {"name": marker["shard"], "scenes": marker["scenes"], "source": marker["source"]}
            )
    manifest = {
        "format_version": FORMAT_VERSION,
        "config_hash": digest,
        "action_space_hash": space_hash(space),
        "config": {
            "action_space": asdict(space),
            "scene": asdict(scene),
            "scenes_per_shard": scenes_per_shard,
        },
        "num_shards": len(shards),
        "num_scenes": int(sum(s["scenes"] for s in shards)),
        "num_skipped": len(skipped),
        "skipped": skipped,
        "drops": drops,
        "process_seconds": seconds,
        "shards": shards,
    }
    manifest = json.loads(json.dumps(manifest))  # what readers get back (tuples -> lists)
    if stale:
        log.warning("manifest leaves out %d markers of another config (not converted yet)", stale)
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
        overwrite: redo the chunks made with another config (instead of refusing); each old shard
            is replaced by its finished new version, what the new config does not make is
            removed at the end. Outputs of this config are kept either way.

    Returns:
        The manifest.

    Raises:
        NoScenesError: the input holds records but not one became a scene (reasons counted).
    """
    _check_integers(
        scenes_per_shard=scenes_per_shard,
        num_workers=num_workers,
        num_jobs=num_jobs,
        job_index=job_index,
    )
    if scenes_per_shard < 1 or num_workers < 1 or not 0 <= job_index < num_jobs:
        raise ConfigValueError(
            f"need scenes_per_shard >= 1, num_workers >= 1, 0 <= job_index < num_jobs; got "
            f"{scenes_per_shard}, {num_workers}, {job_index}, {num_jobs}"
        )
    files = [str(p.resolve()) for p in expand_paths(inputs)]
    names = [Path(f).name for f in files]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ConfigValueError(
            f"input files must have distinct names (shards are named after them): {dup}"
        )
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    digest = config_hash(space, scene, scenes_per_shard)
    if overwrite and any(
        json.loads(m.read_text()).get("config_hash") != digest
        for m in out.glob("*.json")
        if m.name != MANIFEST
    ):
        (out / MANIFEST).unlink(
            missing_ok=True
        )  # the folder is being converted: no manifest meanwhile
    mine = files[job_index::num_jobs]
    tasks = [_Task(f, str(out), space, scene, scenes_per_shard, digest, overwrite) for f in mine]
    log.info(
        "preprocessing %d of %d input files into %s with %d processes",
        len(tasks),
        len(files),
        out,
        num_workers,
    )
    bar = Progress(len(tasks), f"preprocess {out.name}", "file", log=log)
    try:  # closed on an error too, so that an error line starts a line of its own
        if num_workers == 1 or len(tasks) <= 1:
            results = []
            for task in tasks:
                results.append(process_file(task))
                bar.update(extra=f"{sum(r['written'] for r in results)} scenes written")
        else:
            with mp.get_context("spawn").Pool(min(num_workers, len(tasks))) as pool:
                results = []
                for res in pool.imap_unordered(process_file, tasks):
                    results.append(res)
                    bar.update(extra=f"{sum(r['written'] for r in results)} scenes written")
    finally:
        bar.close()
    written = sum(r["written"] for r in results)
    if overwrite:
        _remove_stale_of_missing_inputs(out, digest, {Path(f).name for f in files})
    manifest = build_manifest(out, space, scene, scenes_per_shard, ignore_stale=overwrite)
    if manifest["num_scenes"] == 0 and sum(r["records"] for r in results) > 0:
        raise NoScenesError(
            _no_scene_message(sum(r["records"] for r in results), len(tasks), manifest["skipped"])
        )
    log.info(
        "wrote %d scenes this run; manifest: %d scenes in %d shards, %d skipped",
        written,
        manifest["num_scenes"],
        manifest["num_shards"],
        manifest["num_skipped"],
    )
    return manifest


def _remove_stale_of_missing_inputs(out: Path, digest: str, names: set[str]) -> None:
    """``overwrite``: remove stale markers (then shards) of input files no longer given at all."""
    for marker in sorted(out.glob("*.json")):
        if marker.name == MANIFEST:
            continue
        content = json.loads(marker.read_text())
        if (
            content.get("config_hash") == digest
            or Path(str(content.get("source", ""))).name in names
        ):
            continue
        marker.unlink()
        if content.get("shard") and Path(content["shard"]).name == content["shard"]:
            (out / content["shard"]).unlink(missing_ok=True)


def _no_scene_message(records: int, files: int, skipped: list[dict]) -> str:
    """One line: how many records, and the skip reasons counted by kind."""
    counts: dict[str, int] = {}
    for entry in skipped:
        reason = str(entry.get("reason", "?"))
        kind = (
            reason.split(":", 1)[0] if entry.get("record_index") is not None else "damaged framing"
        )
        counts[kind] = counts.get(kind, 0) + 1
    first = next((str(e.get("reason")) for e in skipped), "")
    reasons = (
        ", ".join(f"{n} {k}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]))
        or "none recorded"
    )
    return (
        f"no scene from {records} records in {files} input files: all skipped ({reasons}); "
        f"first: {first[:200]}"
    )


__all__ = [
    "NoScenesError",
    "build_manifest",
    "config_hash",
    "preprocess",
    "process_file",
    "space_hash",
]
