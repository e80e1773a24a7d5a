"""Scene shards: webdataset-compatible tar files of ``.npy`` arrays, plus their manifest.

Layout of an output directory::

    <dir>/<input-stem>-<chunk:05d>.tar    one shard: scenes ``{key}.{member}.npy``, key 000000, ...
    <dir>/<input-stem>-<chunk:05d>.json   its done-marker: scene count, skips, config hash
    <dir>/manifest.json                   all shards, counts, config, skipped scenes and why

Why this format: a tar of ``.npy`` members streams sequentially from local disk or any URL
(webdataset's ``gopen`` handles http(s), ``pipe:`` and cloud CLIs), every member is loaded with
``np.load(allow_pickle=False)`` so nothing executable is ever read, and the manifest's
per-shard scene counts let the loader split an epoch exactly across ranks and workers without
opening a shard. Shards and markers are written to a temporary name and ``os.replace``d, and the
marker is written last, so a shard counts as finished only once it is complete.

What a scene holds is ``schema.SCHEMA`` (model members plus the ``log_*`` evaluation payload).
``write_shard`` refuses a scene that breaks it and writes, per scene, ``{key}.sums.json``: the
CRC-32 of every other member's bytes. ``read_shard`` verifies those checksums for every member,
decoded or not (a flipped bit in a position array, or in the ``log.npz`` that training never
decodes, fails the read that meets it), checks each ``.npy`` header against the member's size
before anything is allocated, and checks every member it decodes (dtype, rank, the shared sizes,
finite values, index ranges); each raises ``ShardError`` naming shard, scene and member. A
reader decodes only the member groups it asks for (training: ``model``) but always checks that
every member is present and no other. ``read_manifest`` checks the format version, that every
shard name is a plain file name inside the folder, and the counts.
"""

from __future__ import annotations

import io
import json
import tarfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from webdataset.gopen import gopen
from webdataset.tariterators import tar_file_iterator

from drope_traj.core.errors import ReadError
from drope_traj.core.fileio import atomic_write_bytes
from drope_traj.data.schema import (
    FORMAT_VERSION,
    GROUPS,
    PACKED,
    SCHEMA,
    SchemaError,
    check_scene,
    members_of,
)

MANIFEST = "manifest.json"
_REWRITE = (
    "re-run drope-preprocess on the raw input with the same output_dir and overwrite=true to "
    "rewrite it"
)


class ShardError(ReadError, RuntimeError):
    """A shard or manifest is unreadable or incomplete; the message names the file."""


def _npy_bytes(value: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(value), allow_pickle=False)
    return buf.getvalue()


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An ``.npz`` (zip of ``{name}.npy``), deflate level 1: most of level 6's gain, far faster."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, value in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asarray(value), allow_pickle=False)
    return buf.getvalue()


#: Per-scene member holding the CRC-32 of each other member's bytes (written last).
SUMS = "sums.json"
#: Largest ``sums.json`` a reader parses (a scene has a few dozen members).
_MAX_SUMS_BYTES = 1 << 16


def _crc(data: bytes) -> str:
    return f"{zlib.crc32(data) & 0xFFFFFFFF:08x}"


def _tar_members(scene: dict[str, np.ndarray]) -> Iterator[tuple[str, bytes]]:
    """``(suffix, bytes)`` of one scene's tar members, in schema order (packed groups, then the
    checksums last)."""
    sums: dict[str, str] = {}
    for name, member in SCHEMA.items():
        if member.group not in PACKED:
            data = _npy_bytes(scene[name])
            sums[f"{name}.npy"] = _crc(data)
            yield f"{name}.npy", data
    for group, suffix in PACKED.items():
        data = _npz_bytes({name: scene[name] for name in members_of((group,))})
        sums[suffix] = _crc(data)
        yield suffix, data
    yield SUMS, json.dumps(sums, sort_keys=True).encode()


def _tar_suffixes() -> set[str]:
    return (
        {f"{n}.npy" for n, m in SCHEMA.items() if m.group not in PACKED}
        | set(PACKED.values())
        | {SUMS}
    )


def _verify_sums(sample: dict, url: str, label: str) -> None:
    """Every member's CRC-32 against the scene's ``sums.json`` (the members are all present)."""
    raw = sample[SUMS]
    try:
        if len(raw) > _MAX_SUMS_BYTES:
            raise ValueError(f"{len(raw)} bytes")
        sums = json.loads(bytes(raw).decode())
        if not isinstance(sums, dict):
            raise ValueError("not a JSON object")
    except (ValueError, UnicodeDecodeError) as exc:
        raise ShardError(f"corrupt shard {url}: {label} member {SUMS!r}: {exc}") from None
    for suffix in sorted(_tar_suffixes() - {SUMS}):
        want, got = sums.get(suffix), _crc(sample[suffix])
        if want != got:
            raise ShardError(
                f"corrupt shard {url}: {label} member {suffix!r} fails its checksum (crc32 {got}, "
                f"{SUMS} says {want}): its bytes changed after drope-preprocess wrote them; "
                f"{_REWRITE}"
            )


def _load_npy(data: bytes, url: str, label: str, name: str) -> np.ndarray:
    """``np.load`` of one ``.npy`` member, its header checked against its size first: numpy
    allocates the shape a header claims before it reads, so a damaged or hostile header would
    otherwise end in a ``MemoryError`` instead of naming the member."""
    fh = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unsupported .npy version {version}")
        if dtype.hasobject:
            raise ValueError("object arrays are not allowed (no pickle)")
        count = 1
        for dim in shape:
            count *= int(dim)
        need, have = count * dtype.itemsize, len(data) - fh.tell()
        if need != have:
            raise ValueError(
                f"its header claims shape {tuple(shape)} of {dtype} ({need} bytes), the member "
                f"holds {have} bytes"
            )
        fh.seek(0)
        return np.load(fh, allow_pickle=False)
    except ValueError as exc:
        raise ShardError(f"corrupt shard {url}: {label} member {name!r}: {exc}") from None


def write_shard(path: Path, scenes: list[dict[str, np.ndarray]]) -> None:
    """Write ``scenes`` as one tar shard, atomically.

    Raises:
        ValueError: if a scene breaks ``SCHEMA`` (naming shard, scene and member).
    """
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for i, scene in enumerate(scenes):
            extra = set(scene) - set(SCHEMA)
            if extra:
                raise ValueError(
                    f"scene {i} for {path} has members {sorted(extra)} that the schema lacks"
                )
            try:
                check_scene(scene)
            except SchemaError as exc:
                raise ValueError(
                    f"scene {i} ({scene.get('scenario_id', '?')}) for {path}: {exc}"
                ) from exc
            for suffix, data in _tar_members(scene):
                info = tarfile.TarInfo(f"{i:06d}.{suffix}")
                info.size = len(data)
                info.mode = 0o644
                tar.addfile(info, io.BytesIO(data))
    atomic_write_bytes(path, buf.getvalue())


def iter_samples(url: str) -> Iterator[dict]:
    """The raw samples of one shard: ``{"__key__": key, "<member>.npy": bytes, ...}``, undecoded.

    Raises:
        ShardError: naming ``url`` when it cannot be opened, the tar is damaged or truncated, or
            the keys are not ``000000, 000001, ...`` (a scene split or repeated).
    """
    try:
        stream = gopen(url, "rb")
    except (OSError, ValueError) as exc:
        raise ShardError(f"cannot open shard {url}: {exc}") from exc
    try:
        sample: dict = {}
        count = 0
        for member in tar_file_iterator(stream):
            key, _, suffix = member["fname"].partition(".")
            if sample and key != sample["__key__"]:
                yield sample
                sample, count = {}, count + 1
            if not sample and key != f"{count:06d}":
                raise ShardError(
                    f"corrupt shard {url}: scene {count} has key {key!r}, expected {count:06d}"
                )
            sample["__key__"] = key
            if suffix in sample:
                raise ShardError(f"corrupt shard {url}: scene {key!r} holds {suffix!r} twice")
            sample[suffix] = member["data"]
        if sample:
            yield sample
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise ShardError(f"corrupt shard {url}: {exc}") from exc
    finally:
        stream.close()


def decode_sample(
    sample: dict, url: str, groups: tuple[str, ...] = GROUPS, sizes: dict[str, int] | None = None
) -> dict[str, np.ndarray]:
    """Decode and check the members of ``groups`` of one raw sample (``np.load``, no pickle).

    Every schema member must be present and no other (also those not decoded).

    Args:
        sizes: symbol sizes the scene must have (e.g. ``{"P": points_per_token}``).

    Raises:
        ShardError: naming shard, scene and member, expected vs found.
    """
    key = sample.get("__key__")
    present = set(sample) - {"__key__"}
    expected = _tar_suffixes()
    missing = sorted(expected - present, key=lambda x: (x == SUMS, x in PACKED.values(), x))
    if missing:
        old = set(missing) <= set(PACKED.values()) | {SUMS}
        hint = f" (written by an older drope-preprocess? {_REWRITE})" if old else ""
        raise ShardError(
            f"corrupt shard {url}: scene {key!r} lacks member {missing[0]!r}"
            + (f" and {len(missing) - 1} more" if len(missing) > 1 else "")
            + hint
        )
    extra = sorted(present - expected)
    if extra:
        raise ShardError(f"corrupt shard {url}: scene {key!r} has unknown member {extra[0]!r}")
    _verify_sums(sample, url, f"scene {key!r}")
    wanted = members_of(groups)
    scene: dict[str, np.ndarray] = {}
    for name in wanted:
        if SCHEMA[name].group in PACKED:
            continue
        scene[name] = _load_npy(sample[f"{name}.npy"], url, f"scene {key!r}", name)
    for group, suffix in PACKED.items():
        if group in groups:
            scene.update(_load_packed(sample[suffix], members_of((group,)), url, key, suffix))
    try:
        check_scene(scene, wanted, sizes)
    except SchemaError as exc:
        sid = scene.get("scenario_id")
        label = f"scene {key!r}" + (
            f" ({sid})" if sid is not None and sid.dtype.kind == "U" and sid.ndim == 0 else ""
        )
        raise ShardError(f"bad shard {url}: {label}: {exc}") from exc
    return scene


#: Largest decompressed size of one scene's packed payload (a generated scene holds ~0.4 MB, a
#: dense WOMD one a few MB): a shard from elsewhere cannot make the loader inflate a zip bomb.
MAX_PACKED_BYTES = 256 * 2**20


def _load_packed(
    data: bytes, names: tuple[str, ...], url: str, key: str, suffix: str
) -> dict[str, np.ndarray]:
    """The arrays of one packed ``.npz`` member; exactly ``names`` must be inside."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            inflated = sum(info.file_size for info in archive.infolist())
            if inflated > MAX_PACKED_BYTES:
                raise ShardError(
                    f"corrupt shard {url}: scene {key!r} {suffix} would inflate to {inflated} "
                    f"bytes (more than {MAX_PACKED_BYTES}); refusing to decompress it"
                )
            files = {
                info.filename.removesuffix(".npy"): info.filename for info in archive.infolist()
            }
            if set(files) != set(names) or len(files) != len(archive.infolist()):
                gone, extra = sorted(set(names) - set(files)), sorted(set(files) - set(names))
                what = (
                    f"lacks member {gone[0]!r}"
                    if gone
                    else f"has unknown member {extra[0]!r}"
                    if extra
                    else "holds a member twice"
                )
                raise ShardError(f"corrupt shard {url}: scene {key!r} {suffix} {what}")
            return {
                name: _load_npy(archive.read(files[name]), url, f"scene {key!r} {suffix}", name)
                for name in names
            }
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError, zlib.error) as exc:
        raise ShardError(f"corrupt shard {url}: scene {key!r} member {suffix!r}: {exc}") from exc


def read_shard(
    url: str, groups: tuple[str, ...] = GROUPS, sizes: dict[str, int] | None = None
) -> Iterator[dict[str, np.ndarray]]:
    """Stream the checked scenes of one shard (local path or any URL ``webdataset.gopen`` opens).

    Args:
        groups: member groups to decode (``("model",)`` skips the evaluation payload).
        sizes: symbol sizes every scene must have (see ``decode_sample``).

    Raises:
        ShardError: naming ``url`` when the tar is damaged, truncated or a scene breaks the schema.
    """
    members_of(groups)  # unknown group -> ValueError before any I/O
    for sample in iter_samples(url):
        yield decode_sample(sample, url, groups, sizes)


def check_first_scene(root: str, manifest: dict, sizes: dict[str, int] | None = None) -> None:
    """Decode the first scene of a split whole, the ``log.npz`` scoring payload included, when
    the split is opened: training decodes only the model members, so a payload written wrong
    would otherwise surface first at evaluation. (Damage after writing is caught on every read
    by the member checksums.)

    Raises:
        ShardError: naming shard, scene and member.
    """
    shards = manifest.get("shards") or []
    if not shards:
        return
    url = f"{str(root).rstrip('/')}/{shards[0]['name']}"
    samples = iter_samples(url)
    try:
        for sample in samples:
            decode_sample(sample, url, GROUPS, sizes)
            break
    finally:
        samples.close()


def _plain_name(name: object) -> bool:
    """A file name without any directory part ('x.tar', not '../x.tar', '/x.tar', 'a/x.tar')."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and "/" not in name
        and "\\" not in name
        and "\x00" not in name
        and name.endswith(".tar")
    )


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
    if not isinstance(manifest, dict):
        raise ShardError(f"manifest {url} is not a JSON object")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise ShardError(
            f"manifest {url} has shard format_version {version}, this drope-traj reads "
            f"{FORMAT_VERSION}: {_REWRITE}"
        )
    shards = manifest.get("shards")
    if not isinstance(shards, list):
        raise ShardError(f"manifest {url} has no list of shards")
    for i, shard in enumerate(shards):
        name = shard.get("name") if isinstance(shard, dict) else None
        if not _plain_name(name):
            raise ShardError(
                f"manifest {url}: shard {i} has name {name!r}, expected a plain file name "
                "inside the folder ('<name>.tar', no directory part)"
            )
        scenes = shard.get("scenes")
        if not isinstance(scenes, int) or isinstance(scenes, bool) or scenes < 1:
            raise ShardError(
                f"manifest {url}: shard {name} has scene count {scenes!r}, expected an integer >= 1"
            )
    names = [s["name"] for s in shards]
    if len(set(names)) != len(names):
        raise ShardError(
            f"manifest {url} lists shard {next(n for n in names if names.count(n) > 1)} twice"
        )
    total = sum(s["scenes"] for s in shards)
    if manifest.get("num_scenes") != total or manifest.get("num_shards") != len(shards):
        raise ShardError(
            f"manifest {url} says {manifest.get('num_scenes')} scenes in "
            f"{manifest.get('num_shards')} "
            f"shards, its shard list holds {total} in {len(shards)}"
        )
    return manifest


def manifest_sizes(manifest: dict) -> dict[str, int]:
    """Symbol sizes a manifest fixes for every scene: ``P`` (the scene config's points per token)
    and ``V`` (the action vocabulary of the action space the labels were made with)."""
    config = manifest.get("config", {})
    sizes = {}
    p = config.get("scene", {}).get("points_per_token")
    if isinstance(p, int):
        sizes["P"] = int(p)
    space = config.get("action_space", {})
    accel, yaw = space.get("accel_bins"), space.get("yaw_rate_bins")
    if isinstance(accel, list) and isinstance(yaw, list):
        sizes["V"] = len(accel) * len(yaw)
    return sizes
