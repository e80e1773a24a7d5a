"""Scene shards: webdataset-compatible tar files of ``.npy`` arrays, plus their manifest.

Layout of an output directory::

    <dir>/<input-stem>-<chunk:05d>.tar    one shard: scenes ``{key}.{field}.npy`` (key = 6 digits)
    <dir>/<input-stem>-<chunk:05d>.json   its done-marker: scene count, skips, config hash
    <dir>/manifest.json                   all shards, counts, config, skipped scenes and why

Why this format: a tar of ``.npy`` members streams sequentially from local disk or any URL
(webdataset's ``gopen`` handles http(s), ``pipe:`` and cloud CLIs), every member is loaded with
``np.load(allow_pickle=False)`` so nothing executable is ever read, and the manifest's
per-shard scene counts let the loader split an epoch exactly across ranks and workers without
opening a shard. Shards and markers are written to a temporary name and ``os.replace``d, and the
marker is written last, so a shard counts as finished only once it is complete.
"""

from __future__ import annotations

import io
import json
import os
import secrets
import tarfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from webdataset.gopen import gopen
from webdataset.tariterators import tar_file_iterator

from drope_traj.data.scene import SCENE_FIELDS

MANIFEST = "manifest.json"
FORMAT_VERSION = 1


class ShardError(RuntimeError):
    """A shard or manifest is unreadable or incomplete; the message names the file."""


def temp_name(path: Path) -> Path:
    """A fresh hidden name next to ``path`` (``.<name>.<random>.tmp``) for an atomic write."""
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``.

    The temporary file is created with ``open(..., "xb")`` rather than ``mkstemp`` so that the
    result gets ordinary permissions (0666 minus the umask, e.g. 0644), not mkstemp's 0600.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path)
    fh = open(tmp, "xb")  # noqa: SIM115 - outside the try: a name clash must not unlink the other file
    try:
        with fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: dict) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def _npy_bytes(value: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(value), allow_pickle=False)
    return buf.getvalue()


def write_shard(path: Path, scenes: list[dict[str, np.ndarray]]) -> None:
    """Write ``scenes`` as one tar shard, atomically."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for i, scene in enumerate(scenes):
            missing = set(SCENE_FIELDS) - set(scene)
            if missing:
                raise ValueError(f"scene {i} for {path} lacks fields {sorted(missing)}")
            for name in SCENE_FIELDS:
                data = _npy_bytes(scene[name])
                info = tarfile.TarInfo(f"{i:06d}.{name}.npy")
                info.size = len(data)
                info.mode = 0o644
                tar.addfile(info, io.BytesIO(data))
    atomic_write_bytes(path, buf.getvalue())


def _decode_sample(sample: dict, url: str) -> dict[str, np.ndarray]:
    key = sample.get("__key__")
    scene = {}
    for name in SCENE_FIELDS:
        raw = sample.get(f"{name}.npy")
        if raw is None:
            raise ShardError(f"corrupt shard {url}: scene {key!r} lacks field {name!r}")
        try:
            scene[name] = np.load(io.BytesIO(raw), allow_pickle=False)
        except ValueError as exc:
            raise ShardError(f"corrupt shard {url}: scene {key!r} field {name!r}: {exc}") from exc
    return scene


def read_shard(url: str) -> Iterator[dict[str, np.ndarray]]:
    """Stream the scenes of one shard (local path or any URL ``webdataset.gopen`` opens).

    Raises:
        ShardError: naming ``url`` when the tar is damaged, truncated or a scene is incomplete.
    """
    try:
        stream = gopen(url, "rb")
    except (OSError, ValueError) as exc:
        raise ShardError(f"cannot open shard {url}: {exc}") from exc
    try:
        sample: dict = {}
        for member in tar_file_iterator(stream):
            key, _, suffix = member["fname"].partition(".")
            if sample and key != sample["__key__"]:
                yield _decode_sample(sample, url)
                sample = {}
            sample["__key__"] = key
            sample[suffix] = member["data"]
        if sample:
            yield _decode_sample(sample, url)
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise ShardError(f"corrupt shard {url}: {exc}") from exc
    finally:
        stream.close()


def read_manifest(root: str) -> dict:
    """Load ``<root>/manifest.json`` (a local folder or a URL prefix).

    Raises:
        ShardError: if it is missing, unreadable, or of another format version.
    """
    url = f"{root.rstrip('/')}/{MANIFEST}"
    try:
        with gopen(url, "rb") as fh:
            manifest = json.loads(fh.read().decode())
    except (OSError, ValueError) as exc:
        raise ShardError(f"cannot read manifest {url}: {exc} (run drope-preprocess first)") from exc
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ShardError(f"manifest {url} has format_version {manifest.get('format_version')}, "
                         f"expected {FORMAT_VERSION}")
    return manifest
