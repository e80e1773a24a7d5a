"""Sim Agents Challenge submissions: rollouts <-> protos, validation, shards and tar.gz packaging.

Writing goes ``ScenarioRolloutArrays`` -> ``ScenarioRollouts`` -> ``SimAgentsChallengeSubmission``
shards (``submission.binproto-00000-of-00003``, each sized by bytes and repeating the full
metadata) -> one ``submission.tar.gz`` holding the shards at the archive root, which is what the
Waymo server takes (../shared/docs/womd-format.md §4.3). Every rollout set is validated against
its scenario first, with the official rules (32 rollouts, 80 steps, every sim agent present, no
foreign object) plus the checks the official validator lacks (scenario id, duplicates, NaN/inf),
so a bad submission fails here, naming scenario and object, rather than on the server.

Reading accepts a single ``.binproto`` shard, a shard pattern or a ``.tar.gz``, and yields
``ScenarioRolloutArrays`` for the metrics.
"""

from __future__ import annotations

import gzip
import logging
import re
import tarfile
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError, Message

from drope_traj.core.errors import ConfigValueError
from drope_traj.core.fileio import AtomicFile
from drope_traj.core.layout import WOMD_NUM_FUTURE
from drope_traj.womd import protos
from drope_traj.womd.arrays import ScenarioArrays
from drope_traj.womd.rollouts import ScenarioRolloutArrays
from drope_traj.womd.validation import check_rollouts

log = logging.getLogger(__name__)

SUBMISSION_TYPE_SIM_AGENTS = 1
SHARD_NAME_RE = re.compile(r".*\.binproto(-\d{5}-of-\d{5})?$")
#: Default shard size: well under protobuf's 2 GiB message limit.
DEFAULT_SHARD_BYTES = 1 << 30
_NUM_MODEL_PARAMETERS_RE = re.compile(r"^\d+(\.\d+)?[KMBT]?$")


@dataclass(frozen=True)
class SubmissionMetadata:
    """Metadata every shard repeats. Fields 9-12 and 14 are required since 2024.

    ``num_model_parameters`` is a count with an optional K/M/B/T suffix, e.g. ``"3M"``.
    """

    account_name: str
    unique_method_name: str
    authors: tuple[str, ...]
    affiliation: str
    uses_lidar_data: bool
    uses_camera_data: bool
    uses_public_model_pretraining: bool
    num_model_parameters: str
    acknowledge_complies_with_closed_loop_requirement: bool
    description: str = ""
    method_link: str = ""
    public_model_names: tuple[str, ...] = field(default_factory=tuple)

    def check(self) -> None:
        """Raise ``ValueError`` naming the first field the server would reject."""
        for name in ("account_name", "unique_method_name", "affiliation"):
            if not getattr(self, name).strip():
                raise ValueError(f"submission metadata: {name} must not be empty")
        if not self.authors:
            raise ValueError("submission metadata: authors must list at least one author")
        if not _NUM_MODEL_PARAMETERS_RE.match(self.num_model_parameters):
            raise ValueError(
                "submission metadata: num_model_parameters must be a number with an optional "
                f"K/M/B/T suffix (e.g. '3M'), got {self.num_model_parameters!r}"
            )
        if not self.acknowledge_complies_with_closed_loop_requirement:
            raise ValueError(
                "submission metadata: acknowledge_complies_with_closed_loop_requirement must be "
                "True (the challenge requires closed-loop simulation at 10 Hz)"
            )
        if self.uses_public_model_pretraining and not self.public_model_names:
            raise ValueError(
                "submission metadata: public_model_names is required when "
                "uses_public_model_pretraining is True"
            )

    def to_proto(self) -> Message:
        """An empty ``SimAgentsChallengeSubmission`` carrying this metadata."""
        msg = protos.SimAgentsChallengeSubmission(
            submission_type=SUBMISSION_TYPE_SIM_AGENTS,
            account_name=self.account_name,
            unique_method_name=self.unique_method_name,
            authors=list(self.authors),
            affiliation=self.affiliation,
            description=self.description,
            method_link=self.method_link,
            uses_lidar_data=self.uses_lidar_data,
            uses_camera_data=self.uses_camera_data,
            uses_public_model_pretraining=self.uses_public_model_pretraining,
            num_model_parameters=self.num_model_parameters,
            acknowledge_complies_with_closed_loop_requirement=(
                self.acknowledge_complies_with_closed_loop_requirement
            ),
        )
        if self.uses_public_model_pretraining:
            msg.public_model_names.extend(self.public_model_names)
        return msg


# --------------------------------------------------------------------------------------------
# Arrays <-> protos
# --------------------------------------------------------------------------------------------


def rollouts_to_proto(rollouts: ScenarioRolloutArrays) -> Message:
    """``ScenarioRolloutArrays`` -> ``ScenarioRollouts`` (float32 values, ids as int32)."""
    msg = protos.ScenarioRollouts(scenario_id=rollouts.scenario_id)
    x, y = np.asarray(rollouts.x, np.float32), np.asarray(rollouts.y, np.float32)
    z, h = np.asarray(rollouts.z, np.float32), np.asarray(rollouts.heading, np.float32)
    ids = [int(i) for i in np.asarray(rollouts.object_id)]
    for r in range(rollouts.num_rollouts):
        scene = msg.joint_scenes.add()
        for a, object_id in enumerate(ids):
            scene.simulated_trajectories.add(
                object_id=object_id,
                center_x=x[r, a],
                center_y=y[r, a],
                center_z=z[r, a],
                heading=h[r, a],
            )
    return msg


def rollouts_from_proto(msg: Message) -> ScenarioRolloutArrays:
    """``ScenarioRollouts`` -> ``ScenarioRolloutArrays``, objects in the first scene's order.

    Raises:
        ValueError: no scenario id, no joint scene, scenes holding different object sets,
            duplicate objects, or trajectories whose step count is not 80 (names the object).
    """
    sid = msg.scenario_id
    if not msg.HasField("scenario_id") or not sid:
        raise ValueError("ScenarioRollouts: missing `scenario_id` field")
    if len(msg.joint_scenes) == 0:
        raise ValueError(f"scenario {sid}: ScenarioRollouts holds no joint scene")
    ids = [t.object_id for t in msg.joint_scenes[0].simulated_trajectories]
    column = {object_id: a for a, object_id in enumerate(ids)}
    r, a = len(msg.joint_scenes), len(ids)
    out = np.zeros((4, r, a, WOMD_NUM_FUTURE), dtype=np.float32)
    for ri, scene in enumerate(msg.joint_scenes):
        trajs = scene.simulated_trajectories
        scene_ids = [t.object_id for t in trajs]
        _check_scene_objects(sid, ri, scene_ids, ids)
        for t in trajs:
            for k, name in enumerate(("center_x", "center_y", "center_z", "heading")):
                values = getattr(t, name)
                if len(values) != WOMD_NUM_FUTURE:
                    raise ValueError(
                        f"scenario {sid}: object {t.object_id} in rollout {ri} has "
                        f"{len(values)} {name} values, expected {WOMD_NUM_FUTURE}"
                    )
                out[k, ri, column[t.object_id]] = values
    return ScenarioRolloutArrays(
        scenario_id=sid,
        object_id=np.asarray(ids, dtype=np.int64),
        x=out[0],
        y=out[1],
        z=out[2],
        heading=out[3],
    )


def _check_scene_objects(sid: str, ri: int, scene_ids: list[int], ids: list[int]) -> None:
    """Rollout ``ri`` must simulate each object of rollout 0 exactly once (names the object)."""
    counts: dict[int, int] = {}
    for object_id in scene_ids:
        counts[object_id] = counts.get(object_id, 0) + 1
    dup = sorted(i for i, n in counts.items() if n > 1)
    if dup:
        raise ValueError(
            f"scenario {sid}: rollout {ri} simulates object {dup[0]} {counts[dup[0]]} times"
            + (f" (also duplicated: objects {dup[1:]})" if len(dup) > 1 else "")
        )
    if ri == 0:
        return
    extra, missing = sorted(set(scene_ids) - set(ids)), sorted(set(ids) - set(scene_ids))
    if extra:
        raise ValueError(
            f"scenario {sid}: rollout {ri} simulates object {extra[0]}, which rollout 0 does not"
            + (f" (also: objects {extra[1:]})" if len(extra) > 1 else "")
        )
    if missing:
        raise ValueError(
            f"scenario {sid}: rollout {ri} lacks object {missing[0]}, which rollout 0 simulates"
            + (f" (also: objects {missing[1:]})" if len(missing) > 1 else "")
        )


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def validate_rollouts(
    scenario: ScenarioArrays, rollouts: ScenarioRolloutArrays, num_rollouts: int = 32
) -> None:
    """Official validator rules plus scenario id, duplicates and finite values.

    Raises:
        ValueError: naming the scenario, and the object / rollout / step where relevant.
    """
    check_rollouts(scenario, rollouts, num_rollouts)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def write_submission(
    pairs: Iterable[tuple[ScenarioArrays, ScenarioRolloutArrays]],
    out_dir: str | Path,
    metadata: SubmissionMetadata,
    *,
    shard_bytes: int = DEFAULT_SHARD_BYTES,
    num_rollouts: int = 32,
    basename: str = "submission.binproto",
) -> list[Path]:
    """Validate every scenario's rollouts, then write byte-sized shards.

    Shards stream to hidden partial files while scenarios arrive (memory stays at one
    scenario), and are renamed to ``{basename}-{i:05d}-of-{n:05d}`` only once every scenario
    has passed validation: a failure leaves no shard behind. A scenario never spans shards; a
    new shard starts when the next ``ScenarioRollouts`` would push the current one past
    ``shard_bytes``.

    Returns:
        The shard paths, in order.

    Raises:
        ValueError: bad metadata, a scenario given twice, or rollouts that fail validation.
    """
    metadata.check()
    if not SHARD_NAME_RE.match(basename):
        raise ValueError(f"basename {basename!r} must end in '.binproto'")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    header = metadata.to_proto().SerializeToString()
    partial: list[AtomicFile] = []
    sizes: list[int] = []
    counts: list[int] = []
    seen: set[str] = set()
    handle = None
    try:
        for scenario, rollouts in pairs:
            if scenario.scenario_id in seen:
                raise ValueError(f"scenario {scenario.scenario_id} is given twice")
            seen.add(scenario.scenario_id)
            validate_rollouts(scenario, rollouts, num_rollouts)
            payload = rollouts_to_proto(rollouts).SerializeToString()
            # Field 1 (scenario_rollouts), length-delimited: tag, varint length, message.
            record = b"\x0a" + _varint(len(payload)) + payload
            if handle is None or (counts[-1] and sizes[-1] + len(record) > shard_bytes):
                if handle is not None:
                    handle.write(header)
                    partial[-1].finish()
                partial.append(
                    AtomicFile(out_dir / basename)
                )  # renamed once the shard count is known
                handle = partial[-1].file
                sizes.append(len(header))
                counts.append(0)
            handle.write(record)
            sizes[-1] += len(record)
            counts[-1] += 1
        if not seen:
            raise ValueError("no scenario to write")
        handle.write(header)
        partial[-1].finish()
    except BaseException:
        for shard in partial:
            shard.abort()
        raise
    paths = []
    for i, shard in enumerate(partial):
        path = shard.commit(out_dir / f"{basename}-{i:05d}-of-{len(partial):05d}")
        paths.append(path)
        log.info("wrote %s (%d scenarios, %d bytes)", path, counts[i], sizes[i])
    return paths


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def package_submission(shards: Sequence[str | Path], archive: str | Path) -> Path:
    """Put the shards into one gzip tar with every file at the archive root (atomic).

    Raises:
        ValueError: a shard name the server would reject, or two shards with the same name.
    """
    names = [Path(s).name for s in shards]
    for name in names:
        if not SHARD_NAME_RE.match(name):
            raise ValueError(
                f"shard name {name!r} does not match '.*\\.binproto(-NNNNN-of-NNNNN)?'"
            )
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate shard names in {names}")
    archive = Path(archive)
    archive.parent.mkdir(parents=True, exist_ok=True)
    with AtomicFile(archive) as fh, tarfile.open(fileobj=fh, mode="w:gz") as tar:
        for shard in shards:
            tar.add(str(shard), arcname=Path(shard).name, recursive=False)
    return archive


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def _parse_shard(data: bytes, name: str) -> Message:
    try:
        return protos.SimAgentsChallengeSubmission.FromString(data)
    except DecodeError as err:
        raise ValueError(f"{name}: not a SimAgentsChallengeSubmission: {err}") from err


def read_submission_protos(path: str | Path) -> Iterator[tuple[str, Message]]:
    """Yield ``(shard name, SimAgentsChallengeSubmission)`` from a shard, a glob or a tar.gz."""
    path = Path(path)
    if path.name.endswith((".tar.gz", ".tgz", ".tar")):
        try:
            with tarfile.open(path, mode="r:*") as tar:
                members = [m for m in tar.getmembers() if m.isfile()]
                if not members:
                    raise ValueError(f"{path}: archive holds no file")
                for member in members:
                    if "/" in member.name or not SHARD_NAME_RE.match(member.name):
                        raise ValueError(
                            f"{path}: member {member.name!r} is not a shard at the archive root"
                        )
                    fh = tar.extractfile(member)
                    assert fh is not None
                    yield f"{path}:{member.name}", _parse_shard(fh.read(), f"{path}:{member.name}")
                # to the end: gzip checks its CRC and length only there, and tarfile stops at the
                # end-of-archive block, so a cut trailer would otherwise pass unnoticed
                while tar.fileobj.read(1 << 20):
                    pass
        except (tarfile.TarError, EOFError, zlib.error, gzip.BadGzipFile) as err:
            # a truncated or damaged .tar.gz: gzip's and zlib's errors are not TarErrors
            raise ValueError(
                f"{path}: not a readable tar archive (truncated or damaged): "
                f"{err or type(err).__name__}"
            ) from None
        return
    matches = sorted(path.parent.glob(path.name)) if any(c in path.name for c in "*?[") else [path]
    if not matches:
        raise ConfigValueError(f"no submission shard matches {path}")
    for shard in matches:
        try:
            data = shard.read_bytes()
        except OSError as err:
            raise ValueError(f"cannot read submission shard {shard}: {err}") from err
        yield str(shard), _parse_shard(data, str(shard))


def read_submission(path: str | Path) -> Iterator[ScenarioRolloutArrays]:
    """Yield the rollouts of every scenario in a submission (shard, glob or tar.gz).

    Raises:
        ValueError: unreadable input, or a scenario present twice across shards.
    """
    seen: dict[str, str] = {}
    for name, shard in read_submission_protos(path):
        for msg in shard.scenario_rollouts:
            if msg.scenario_id in seen:
                raise ValueError(
                    f"scenario {msg.scenario_id} appears twice ({seen[msg.scenario_id]} and {name})"
                )
            seen[msg.scenario_id] = name
            try:
                yield rollouts_from_proto(msg)
            except ValueError as err:
                raise ValueError(f"{name}: {err}") from err


# --------------------------------------------------------------------------------------------
# Plausibility (what the official metric does not punish)
# --------------------------------------------------------------------------------------------

#: A sim agent farther than this from every map point at a step where its log is within it is
#: "far from the map" (m). WOMD map polylines are sampled every ~0.5 m; the sim agents of the
#: public validation scenario stay within 27 m of a map point throughout their logs.
MAX_MAP_DISTANCE_M = 50.0
#: A speed between two consecutive 10 Hz positions above this is one no road user reaches (m/s,
#: 252 km/h); the jump from the logged current state to the first simulated step counts too.
MAX_SPEED_MPS = 70.0
_OFFICIAL = (
    "the official WOSAC metric (and this one, which reproduces it) does not penalise "
    "this: such rollouts can score a higher meta-metric than plausible ones"
)


#: Rollout positions must lie within this distance (m) of the box around the scenario's valid
#: logged positions and map points (and z within it of their z range): no road user leaves a
#: scene by 100 km in 8 s, and the metric's cost grows with absurd coordinates (a submission with
#: every y at 1e30 took minutes and 6.5 GB to score). ``drope-wosac`` refuses such rollouts
#: before scoring (:func:`check_rollout_extent`).
MAX_EXTENT_M = 100_000.0
#: Most cells of the map-distance grid; a wider map (a stray point far away) is left to the tree.
_MAX_CELLS = 1 << 22


def _scene_box(scenario: ScenarioArrays) -> tuple[np.ndarray, np.ndarray] | None:
    """``(lo, hi)``, each ``[3]``, of the finite valid logged positions and map points."""
    valid = np.asarray(scenario.valid, bool)
    parts = [
        np.stack([np.asarray(getattr(scenario, k), np.float64)[valid] for k in "xyz"], axis=1),
        np.asarray(scenario.map_points, np.float64).reshape(-1, 3),
    ]
    xyz = np.concatenate(parts)
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if not len(xyz):
        return None
    return xyz.min(axis=0), xyz.max(axis=0)


def check_rollout_extent(
    scenario: ScenarioArrays, rollouts: ScenarioRolloutArrays, max_extent_m: float = MAX_EXTENT_M
) -> None:
    """Refuse rollouts with a position more than ``max_extent_m`` outside the scenario's box
    (:data:`MAX_EXTENT_M`), before anything costly runs. Non-finite values are left to the
    validation (``check_rollouts``), which refuses them.

    Raises:
        ValueError: naming scenario, rollout, object, simulated step and the coordinate.
    """
    box = _scene_box(scenario)
    if box is None:
        return
    lo, hi = box[0] - max_extent_m, box[1] + max_extent_m
    for k, name in enumerate("xyz"):
        values = np.asarray(getattr(rollouts, name))
        with np.errstate(invalid="ignore"):
            out = (values < lo[k]) | (values > hi[k])
        if out.any():
            r, a, t = (int(i) for i in np.argwhere(out)[0])
            raise ValueError(
                f"scenario {rollouts.scenario_id}: rollout {r}, object "
                f"{int(np.asarray(rollouts.object_id)[a])}, simulated step {t}: {name} = "
                f"{float(values[r, a, t]):.6g} lies more than {max_extent_m:g} m outside the "
                f"scenario's logged positions and map ({name} in [{box[0][k]:.6g}, "
                f"{box[1][k]:.6g}]); {int(out.sum())} such values; refusing to score them "
                f"(drope_traj.womd.submission.MAX_EXTENT_M)"
            )


class _MapDistance:
    """Which query points lie farther than ``limit`` from every map point, and how far.

    A grid of ``limit / 8`` cells over the map points (6.25 m for 50 m) decides most points in
    one look-up: a point with an occupied cell within ``NEAR`` cells (Chebyshev) is within
    ``(NEAR + 1) * cell * sqrt(2) <= limit`` of a map point, so near; one with no occupied cell
    within ``floor(limit / cell) + 1`` cells (or outside the grid) is farther than ``limit``.
    Only the band between gets an exact KD-tree query, as do the far points whose distance a
    message reports: exactly the KD tree's answer, at a fraction of its cost. A map wider than
    :data:`_MAX_CELLS` cells is left to the tree alone.
    """

    NEAR = 4  # (4 + 1) * 6.25 * sqrt(2) = 44.2 m <= 50 m
    SPLIT = 8  # cells per limit

    def __init__(self, points: np.ndarray, limit: float) -> None:
        self.points, self.limit = points, float(limit)
        self.cell = self.limit / self.SPLIT
        self._tree = None
        self.grid = self.limit > 0 and bool(
            np.prod(np.ptp(points, axis=0) / max(self.cell, 1e-9) + 2 * self.SPLIT + 6)
            <= _MAX_CELLS
        )
        if not self.grid:
            return
        reach = int(np.floor(self.limit / self.cell)) + 1  # cells beyond: > limit away
        pad = reach + 1
        self.origin = points.min(axis=0) - pad * self.cell
        ij = np.floor((points - self.origin) / self.cell).astype(np.int64)
        self.shape = tuple(int(v) for v in ij.max(axis=0) + pad + 1)
        occupied = np.zeros(self.shape, bool)
        occupied[ij[:, 0], ij[:, 1]] = True
        # occupied cells within k cells, by a box filter of 2-D cumulative sums
        c = np.zeros((self.shape[0] + 1, self.shape[1] + 1), np.int64)
        c[1:, 1:] = occupied.cumsum(0).cumsum(1)
        i, j = np.arange(self.shape[0]), np.arange(self.shape[1])

        def within(k: int) -> np.ndarray:
            i0, i1 = np.clip(i - k, 0, None), np.clip(i + k + 1, None, self.shape[0])
            j0, j1 = np.clip(j - k, 0, None), np.clip(j + k + 1, None, self.shape[1])
            return (c[i1][:, j1] - c[i0][:, j1] - c[i1][:, j0] + c[i0][:, j0]) > 0

        # 0 far for sure, 1 ask the tree, 2 near for sure
        self.state = within(reach).astype(np.int8) + within(self.NEAR)

    def _query(self, xy: np.ndarray) -> np.ndarray:
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.points)
        return self._tree.query(xy, k=1)[0]

    def far(self, xy: np.ndarray) -> np.ndarray:
        """``[N]`` bool: farther than ``limit`` from every map point (False where non-finite)."""
        finite = np.isfinite(xy).all(axis=1)
        if not self.grid:
            far = np.zeros(len(xy), bool)
            if finite.any():
                far[finite] = self._query(xy[finite]) > self.limit
            return far
        with np.errstate(invalid="ignore"):
            f = (xy - self.origin) / self.cell
            inside = (
                finite
                & (f >= 0).all(axis=1)
                & (f[:, 0] < self.shape[0])
                & (f[:, 1] < self.shape[1])
            )
        far = finite & ~inside
        idx = np.flatnonzero(inside)
        ij = f[idx].astype(np.int64)
        state = self.state[ij[:, 0], ij[:, 1]]
        far[idx[state == 0]] = True
        check = idx[state == 1]
        if len(check):
            far[check] = self._query(xy[check]) > self.limit
        return far

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Exact distances to the nearest map point."""
        return self._query(xy)


def implausible_rollouts(
    scenario: ScenarioArrays,
    rollouts: ScenarioRolloutArrays,
    max_map_distance_m: float = MAX_MAP_DISTANCE_M,
    max_speed_mps: float = MAX_SPEED_MPS,
) -> list[str]:
    """Warnings (one line each, at most one per kind) for rollouts that are implausible in ways
    the realism meta-metric rewards or ignores: an agent farther than ``max_map_distance_m``
    from every map point at some step, or faster than ``max_speed_mps`` between two steps.

    Pure: reads both inputs, changes neither. The map distance is checked only at steps where
    the log has the agent within ``max_map_distance_m`` of the map: an agent whose log ends (it
    left the area the map covers) may drive on beyond the map, as may one logged off the map.
    Objects of ``rollouts`` missing from ``scenario`` are left to the validation; non-finite
    positions are left to it too (ignored here). A scenario without map points gets no
    map-distance check. Vectorised (:class:`_MapDistance`): it costs a few per cent of scoring.
    """
    sid = rollouts.scenario_id
    x = np.asarray(rollouts.x, np.float64)
    y = np.asarray(rollouts.y, np.float64)
    num_r, num_a, num_t = x.shape
    out: list[str] = []
    scenario_ids = np.asarray(scenario.object_id)
    object_id = np.asarray(rollouts.object_id)
    order = np.argsort(scenario_ids, kind="stable")
    pos = np.clip(np.searchsorted(scenario_ids[order], object_id), 0, max(len(order) - 1, 0))
    rows = np.full(len(object_id), -1, np.int64)
    if len(order):
        hit = scenario_ids[order][pos] == object_id
        rows[hit] = order[pos[hit]]

    def where(flat: int) -> tuple[int, int, int]:
        r, a, t = np.unravel_index(flat, (num_r, num_a, num_t))
        return int(r), int(a), int(t)

    cur = int(scenario.current_index)
    sx = np.asarray(scenario.x, np.float64)
    sy = np.asarray(scenario.y, np.float64)
    points = np.asarray(scenario.map_points, np.float64).reshape(-1, 3)[:, :2]
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) and x.size:
        grid = _MapDistance(points, max_map_distance_m)
        # Only where the log has the agent, near the map itself: an agent whose log ends (it left
        # the covered area) may drive on off the map, one logged off the map (a parking lot the
        # map lacks) may stay there.
        known = rows >= 0
        n = max(min(num_t, sx.shape[1] - cur - 1), 0)
        log_xy = np.full((num_a, num_t, 2), np.nan)
        valid = np.asarray(scenario.valid)[rows[known], cur + 1 : cur + 1 + n]
        log_xy[known, :n, 0] = np.where(valid, sx[rows[known], cur + 1 : cur + 1 + n], np.nan)
        log_xy[known, :n, 1] = np.where(valid, sy[rows[known], cur + 1 : cur + 1 + n], np.nan)
        log_flat = log_xy.reshape(-1, 2)
        log_near = np.isfinite(log_flat).all(axis=1) & ~grid.far(log_flat)
        checked = np.flatnonzero(np.broadcast_to(log_near, (num_r, num_a * num_t)).ravel())
        xy = np.stack([x.ravel()[checked], y.ravel()[checked]], axis=1)
        far_idx = checked[grid.far(xy)]
        if len(far_idx):
            dist = grid.distance(np.stack([x.ravel()[far_idx], y.ravel()[far_idx]], axis=1))
            k = int(np.argmax(dist))
            r, a, t = where(int(far_idx[k]))
            out.append(
                f"scenario {sid}: {len(far_idx)} of {x.size} agent-steps are more than "
                f"{max_map_distance_m:g} m from every map point (worst: rollout {r}, object "
                f"{int(object_id[a])}, simulated step {t}, {dist[k]:.5g} m); {_OFFICIAL}"
            )
    if x.size:
        safe = np.clip(rows, 0, None)
        start_x = np.where(rows >= 0, sx[safe, cur] if sx.size else np.nan, np.nan)
        start_y = np.where(rows >= 0, sy[safe, cur] if sy.size else np.nan, np.nan)
        with np.errstate(invalid="ignore", over="ignore"):
            dx = np.empty_like(x)
            dy = np.empty_like(y)
            dx[:, :, 0], dy[:, :, 0] = x[:, :, 0] - start_x, y[:, :, 0] - start_y
            dx[:, :, 1:], dy[:, :, 1:] = np.diff(x, axis=2), np.diff(y, axis=2)
            speed = np.hypot(dx, dy) / 0.1  # [R, A, T], step t ends at t
        fast = np.nan_to_num(speed, nan=-1.0, posinf=-1.0) > max_speed_mps
        if fast.any():
            worst = int(np.argmax(np.where(fast, speed, -1.0)))
            r, a, t = where(worst)
            out.append(
                f"scenario {sid}: {int(fast.sum())} of {fast.size} agent-steps move faster than "
                f"{max_speed_mps:g} m/s (worst: rollout {r}, object {int(object_id[a])}, "
                f"simulated step {t}, {speed.ravel()[worst]:.5g} m/s); {_OFFICIAL}"
            )
    return out
