"""Streaming, exactly resumable dataset over scene shards; yields collated ``SceneBatch``es.

Splitting an epoch: the shard order is a permutation drawn from ``(seed, epoch)`` (identity when
not shuffling); the concatenated scene sequence of length N is cut into ``S = world_size *
num_workers`` contiguous slices, one per (rank, worker) slot, so slots are disjoint and their
union is the epoch. A slice touches whole shards plus at most two partial ones, so every slot
reads about N / S scenes. With ``equalize`` (training under DDP) every slot takes exactly
``N // S`` scenes, the fewer than S left over rotate with the shuffle, and every rank then
yields the same number of batches, so no rank waits at a collective.

Shuffling: within a slot, ``shuffle_window`` consecutive pieces are loaded and permuted by a
generator seeded with ``(seed, epoch, slot, window)``: a deterministic shuffle buffer. With
``size_batches`` the permuted window is then cut into batches of scenes with similar agent counts
(:func:`batches_by_size`), whose order is permuted again: a batch pads its agents to its largest
scene, and on the generated data random batches are 31 % padding (2 % grouped by size).

Batching happens here (``batch_size`` scenes per ``SceneBatch``, in the worker), which makes the
number of batches exact, so ``len()`` is right for Lightning and the resume state is simple:
``(epoch, window, position)`` per slot. torchdata's ``StatefulDataLoader`` stores that state for
every worker; restoring re-reads only the current window.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from torch.utils.data import IterableDataset, get_worker_info

from drope_traj.data.batch import SceneBatch
from drope_traj.data.collate import collate_scenes
from drope_traj.data.schema import GROUPS, members_of
from drope_traj.data.shards import (
    ShardError,
    decode_sample,
    iter_samples,
    manifest_sizes,
    read_manifest,
)
from drope_traj.womd.arrays import csr_offsets

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Piece:
    """Scenes ``[start, stop)`` of shard ``shard`` (an index into the manifest's list)."""

    shard: int
    start: int
    stop: int


def split_epoch(
    counts: list[int],
    order: np.ndarray,
    num_slots: int,
    equalize: bool,
    max_scenes: int | None = None,
) -> list[list[Piece]]:
    """Cut the scenes of shards ``order`` (counts per shard) into ``num_slots`` contiguous slices.

    Args:
        counts: scenes per shard, manifest order.
        order: the shard order of this epoch.
        num_slots: world size times workers.
        equalize: give every slot exactly ``N // num_slots`` scenes.
        max_scenes: use only the first ``max_scenes`` scenes of the sequence.

    Returns:
        For each slot, its pieces in reading order.
    """
    total = sum(counts[i] for i in order)
    if max_scenes is not None:
        total = min(total, max_scenes)
    if equalize:
        per = total // num_slots
        bounds = [(s * per, (s + 1) * per) for s in range(num_slots)]
    else:
        bounds = [(s * total // num_slots, (s + 1) * total // num_slots) for s in range(num_slots)]
    starts = csr_offsets([counts[i] for i in order])  # global offset of each shard
    slots: list[list[Piece]] = []
    for lo, hi in bounds:
        pieces = []
        for j, shard in enumerate(order):
            a, b = max(lo, starts[j]), min(hi, starts[j + 1])
            if a < b:
                pieces.append(Piece(int(shard), int(a - starts[j]), int(b - starts[j])))
        slots.append(pieces)
    return slots


class SceneStream(IterableDataset):
    """Batches of scenes from one shard folder (local path or URL prefix with a manifest).

    Args:
        root: folder (or URL prefix) holding ``manifest.json`` and the shards.
        batch_size: scenes per yielded ``SceneBatch``.
        shuffle: permute shards and scenes per epoch (training).
        seed: base seed of the permutations.
        shuffle_window: pieces loaded together and permuted (memory ~ window x shard size).
        equalize: equal scenes per slot (DDP training; drops fewer than ``S`` scenes per epoch).
        drop_last: drop each slot's last partial batch.
        max_scenes: only the first ``max_scenes`` scenes in manifest order (``val_subset``).
        groups: shard member groups to decode (``schema.GROUPS``); training takes ``("model",)``
            and skips the evaluation payload, evaluation also ``"log"`` (``SceneBatch.scenarios``).
        size_batches: with ``shuffle``, batch scenes of similar agent counts together
            (:func:`batches_by_size`); less padding, the same scenes per epoch.
    """

    def __init__(
        self,
        root: str,
        batch_size: int,
        shuffle: bool = False,
        seed: int = 0,
        shuffle_window: int = 4,
        equalize: bool = False,
        drop_last: bool = False,
        max_scenes: int | None = None,
        groups: tuple[str, ...] = GROUPS,
        size_batches: bool = False,
    ) -> None:
        super().__init__()
        self.groups = tuple(groups)
        members_of(self.groups)  # unknown group -> ValueError
        if batch_size < 1 or shuffle_window < 1:
            raise ValueError(
                f"batch_size and shuffle_window must be >= 1, got {batch_size}, {shuffle_window}"
            )
        self.root = str(root).rstrip("/")
        self.manifest = read_manifest(self.root)
        self.urls = [f"{self.root}/{s['name']}" for s in self.manifest["shards"]]
        self.counts = [int(s["scenes"]) for s in self.manifest["shards"]]
        self.sizes = manifest_sizes(self.manifest)
        self.batch_size, self.shuffle, self.seed = batch_size, shuffle, seed
        self.shuffle_window, self.equalize, self.drop_last = shuffle_window, equalize, drop_last
        self.max_scenes, self.size_batches = max_scenes, size_batches
        self.rank, self.world_size, self.num_workers, self.epoch = 0, 1, 0, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def set_distributed(self, rank: int, world_size: int, num_workers: int) -> None:
        """Where this copy runs: DDP rank, world size and the loader's worker count (0 = main)."""
        if not 0 <= rank < world_size or num_workers < 0:
            raise ValueError(
                f"need 0 <= rank < world_size and num_workers >= 0, got {rank}, {world_size}, "
                f"{num_workers}"
            )
        self.rank, self.world_size, self.num_workers = rank, world_size, num_workers

    def shard_order(self, epoch: int) -> np.ndarray:
        if not self.shuffle:
            return np.arange(len(self.counts))
        return np.random.default_rng([self.seed, epoch]).permutation(len(self.counts))

    def slot_pieces(self, epoch: int, slot: int, num_slots: int) -> list[Piece]:
        return split_epoch(
            self.counts, self.shard_order(epoch), num_slots, self.equalize, self.max_scenes
        )[slot]

    def _batches_in(self, pieces: list[Piece]) -> int:
        n = sum(p.stop - p.start for p in pieces)
        return n // self.batch_size if self.drop_last else -(-n // self.batch_size)

    def num_batches(self) -> int:
        """Batches this rank yields in the current epoch (exact: batching happens per slot)."""
        workers = max(1, self.num_workers)
        slots = split_epoch(
            self.counts,
            self.shard_order(self.epoch),
            self.world_size * workers,
            self.equalize,
            self.max_scenes,
        )
        return sum(self._batches_in(slots[self.rank * workers + w]) for w in range(workers))

    def __len__(self) -> int:
        return self.num_batches()

    def __iter__(self) -> SceneIterator:
        info = get_worker_info()
        worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
        if workers != max(1, self.num_workers):
            raise RuntimeError(
                f"SceneStream configured for {self.num_workers} workers runs in {workers}: "
                "call set_distributed(rank, world_size, num_workers) with the loader's count"
            )
        return SceneIterator(
            self, self.epoch, self.rank * workers + worker, self.world_size * workers
        )


class SceneIterator:
    """One slot's pass over its pieces; ``state_dict``/``load_state_dict`` make it resumable."""

    def __init__(self, dataset: SceneStream, epoch: int, slot: int, num_slots: int) -> None:
        self.ds, self.slot, self.num_slots = dataset, slot, num_slots
        self._start(epoch)

    def _start(self, epoch: int) -> None:
        self.epoch = epoch
        pieces = self.ds.slot_pieces(epoch, self.slot, self.num_slots)
        w = self.ds.shuffle_window
        self.windows = [pieces[i : i + w] for i in range(0, len(pieces), w)]
        self.window, self.pos = 0, 0  # window index, scenes already yielded from it
        self.batches_left = self.ds._batches_in(pieces)
        self._buffer: list[dict] | None = None

    def _load_window(self) -> list[dict]:
        scenes = []
        for piece in self.windows[self.window]:
            url, seen = self.ds.urls[piece.shard], 0
            # Every sample is walked (the rest undecoded), so the count must match the manifest
            # exactly.
            for i, sample in enumerate(iter_samples(url)):
                seen = i + 1
                if piece.start <= i < piece.stop:
                    scenes.append(decode_sample(sample, url, self.ds.groups, self.ds.sizes))
            if seen != self.ds.counts[piece.shard]:
                raise ShardError(
                    f"corrupt shard {url}: manifest lists {self.ds.counts[piece.shard]} scenes, "
                    f"the file holds {seen}"
                )
            warn_if_absurd(url, scenes[len(scenes) - (piece.stop - piece.start) :])
        if self.ds.shuffle:
            rng = np.random.default_rng([self.ds.seed, self.epoch, self.slot, self.window])
            scenes = [scenes[j] for j in rng.permutation(len(scenes))]
            if self.ds.size_batches:
                scenes = batches_by_size(scenes, self.ds.batch_size, rng)
        return scenes

    def __iter__(self) -> SceneIterator:
        return self

    def __next__(self) -> SceneBatch:
        if self.batches_left <= 0:
            raise StopIteration
        batch: list[dict] = []
        while len(batch) < self.ds.batch_size and self.window < len(self.windows):
            if self._buffer is None:
                self._buffer = self._load_window()
            take = self._buffer[self.pos : self.pos + self.ds.batch_size - len(batch)]
            batch += take
            self.pos += len(take)
            if self.pos >= len(self._buffer):
                self.window, self.pos, self._buffer = self.window + 1, 0, None
        if not batch:
            raise StopIteration
        self.batches_left -= 1
        return collate_scenes(batch)

    def state_dict(self) -> dict[str, Any]:
        return {
            "epoch": self.epoch,
            "slot": self.slot,
            "num_slots": self.num_slots,
            "window": self.window,
            "pos": self.pos,
            "batches_left": self.batches_left,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if (state["slot"], state["num_slots"]) != (self.slot, self.num_slots):
            raise ValueError(
                f"loader state is for slot {state['slot']} of {state['num_slots']}, this is slot "
                f"{self.slot} of {self.num_slots}: resume with the same world size and num_workers"
            )
        self._start(int(state["epoch"]))
        self.window, self.pos, self.batches_left = (
            int(state["window"]),
            int(state["pos"]),
            int(state["batches_left"]),
        )


#: A scene whose every valid agent position lies farther than this outside the box of its map
#: tokens is absurd (m): agents drive on the map, a few km off means a broken frame or values.
ABSURD_OFFSET_M = 1_000.0
_WARNED: set[str] = set()


def absurd_reason(scenes: list[dict]) -> str | None:
    """Why ``scenes`` (of one shard) could train nothing sensible, or None: no scene has a
    valid agent, or in every scene every valid agent position lies more than
    :data:`ABSURD_OFFSET_M` outside its map tokens. Such a shard trains with a finite loss."""
    if not scenes or any("agent_valid" not in s for s in scenes):
        return None
    if not any(bool(np.any(s["agent_valid"])) for s in scenes):
        return f"none of its {len(scenes)} scenes read here has a valid agent (agent_valid)"
    offsets = []
    for s in scenes:
        valid, pos, maps = s["agent_valid"], s.get("agent_pos"), s.get("map_pos")
        if pos is None or maps is None or not len(maps) or not np.any(valid):
            return None
        lo, hi = maps.min(axis=0), maps.max(axis=0)
        p = pos[valid].astype(np.float64)
        gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        offsets.append(float(np.hypot(gap[:, 0], gap[:, 1]).min()))
    if min(offsets) > ABSURD_OFFSET_M:
        return (
            f"in each of its {len(scenes)} scenes read here every valid agent position lies more "
            f"than {ABSURD_OFFSET_M:g} m outside the scene's map tokens (nearest: "
            f"{min(offsets):.4g} m)"
        )
    return None


def warn_if_absurd(url: str, scenes: list[dict]) -> None:
    """Log :func:`absurd_reason` once per shard and process (training goes on)."""
    if url in _WARNED:
        return
    reason = absurd_reason(scenes)
    if reason is not None:
        _WARNED.add(url)
        log.warning("shard %s: %s; it trains with a finite loss and teaches nothing", url, reason)


def batches_by_size(scenes: list[dict], batch_size: int, rng: np.random.Generator) -> list[dict]:
    """``scenes`` reordered so that each run of ``batch_size`` holds similar agent counts.

    A stable sort by agent count (ties keep the shuffled order), cut into runs of
    ``batch_size``, the runs permuted by ``rng``. The scenes are the same; only the company each
    one keeps in its batch and the order change. Deterministic for a given ``rng`` state.
    """
    order = sorted(range(len(scenes)), key=lambda i: len(scenes[i]["agent_id"]))
    runs = [order[i : i + batch_size] for i in range(0, len(order), batch_size)]
    return [scenes[i] for r in rng.permutation(len(runs)) for i in runs[r]]


def as_is(batch: SceneBatch) -> SceneBatch:
    """``collate_fn`` for ``batch_size=None`` loaders: the dataset already collated."""
    return batch


__all__ = ["Piece", "SceneIterator", "SceneStream", "as_is", "split_epoch"]
