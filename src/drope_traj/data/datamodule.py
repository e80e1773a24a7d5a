"""``SceneDataModule``: train / val / test scene shards streamed into Lightning.

* Loaders are torchdata ``StatefulDataLoader``s over ``SceneStream`` (batches are built in the
  workers, ``batch_size=None`` here). Lightning's fit loop saves a stateful train loader's
  ``state_dict`` into the checkpoint (``loops.fit_loop.state_dict.combined_loader``) and restores
  it on ``ckpt_path=...``, so a resumed run sees exactly the scenes it had not seen yet. This
  module's own ``state_dict`` adds what must match for that state to mean anything (seed, the
  train manifest's config hash and shard list, world size, workers) and ``load_state_dict``
  refuses a mismatch with a message instead of silently replaying the wrong scenes.
* The epoch of the shuffle is the trainer's ``current_epoch`` (or a counter without a trainer),
  taken each time the train loader starts an epoch.
* Rank and world size come from the attached trainer; shards are split across ranks and
  workers by ``SceneStream`` (disjoint, complete; equalised for training so DDP never waits).
* Val / test: no shuffle, nothing dropped, deterministic order; ``val_subset`` keeps only the
  first scenes for fast closed-loop validation.
* ``action_space`` is the one the labels were made with: ``setup`` checks it against every
  manifest, so a model can never train on labels from another vocabulary.
* Workers start from a ``forkserver`` by default, not by ``fork``: a worker forked while the
  trainer holds its activations keeps those pages after the trainer frees them, and Lightning
  keeps a val loader that stopped at ``limit_val_batches`` (and so its worker) alive until the
  next validation. Measured: a forked worker held 3.1 GB a parent had freed, a forkserver one
  0.14 GB; an RPE job's idle val worker held 4.1 GB.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Callable, Iterator
from typing import Any

import lightning as L
from torchdata.stateful_dataloader import StatefulDataLoader

from drope_traj.core.errors import ConfigValueError
from drope_traj.data.batch import SceneBatch
from drope_traj.data.dataset import SceneStream, as_is
from drope_traj.data.schema import GROUPS
from drope_traj.data.shards import check_first_scene, manifest_sizes, read_manifest
from drope_traj.data.writing import space_hash
from drope_traj.kinematics import ActionSpace

log = logging.getLogger(__name__)


class EpochLoader(StatefulDataLoader):
    """``StatefulDataLoader`` that tells its ``SceneStream`` the epoch before each pass.

    ``epoch_fn`` gives the epoch (the trainer's); without it the loader counts its passes.
    Persistent workers are not supported: they would keep the previous epoch's dataset copy.
    """

    def __init__(
        self,
        dataset: SceneStream,
        num_workers: int,
        epoch_fn: Callable[[], int] | None = None,
        pin_memory: bool = False,
        prefetch_factor: int | None = None,
        multiprocessing_context: str | None = None,
    ) -> None:
        super().__init__(
            dataset,
            batch_size=None,
            num_workers=num_workers,
            collate_fn=as_is,
            pin_memory=pin_memory,
            prefetch_factor=prefetch_factor if num_workers > 0 else None,
            persistent_workers=False,
            multiprocessing_context=multiprocessing_context if num_workers > 0 else None,
        )
        self._epoch_fn = epoch_fn
        self._passes = 0

    def __iter__(self) -> Iterator[SceneBatch]:
        epoch = self._epoch_fn() if self._epoch_fn is not None else self._passes
        self.dataset.set_epoch(epoch)
        self._passes += 1
        return super().__iter__()


class SceneDataModule(L.LightningDataModule):
    """Scene shards for training and closed-loop evaluation.

    Args:
        train_dir: shard folder (or URL prefix) of the training split; None to skip.
        val_dir: validation split; None to skip.
        test_dir: test split; None to skip.
        action_space: the action space the model uses; must match the shards' manifests.
        batch_size: training scenes per batch (per rank).
        eval_batch_size: validation / test scenes per batch (default ``batch_size``).
        num_workers: loader worker processes (0 = main process).
        seed: base seed of the per-epoch shuffle.
        shuffle_window: shard pieces shuffled together (the shuffle buffer).
        drop_last: drop each worker's last partial training batch.
        size_batches: training batches of scenes with similar agent counts (``SceneStream``):
            31 % of a random batch's agent slots are padding on the generated data (2 % grouped).
        val_subset: use only the first ``val_subset`` validation scenes (None = all).
        pin_memory: pin batches for faster host-to-GPU copies.
        prefetch_factor: batches prefetched per worker.
        multiprocessing_context: how workers start: ``forkserver`` (default: a small clean
            process, see the module docstring), ``spawn``, ``fork``, or None for the platform's
            default.
    """

    def __init__(
        self,
        train_dir: str | None,
        val_dir: str | None,
        test_dir: str | None,
        action_space: ActionSpace,
        batch_size: int = 8,
        eval_batch_size: int | None = None,
        num_workers: int = 2,
        seed: int = 0,
        shuffle_window: int = 4,
        drop_last: bool = True,
        size_batches: bool = False,
        val_subset: int | None = None,
        pin_memory: bool = False,
        prefetch_factor: int = 2,
        multiprocessing_context: str | None = "forkserver",
    ) -> None:
        super().__init__()
        if batch_size < 1 or num_workers < 0 or (val_subset is not None and val_subset < 1):
            raise ConfigValueError(
                f"need batch_size >= 1, num_workers >= 0, val_subset None or >= 1; got "
                f"{batch_size}, {num_workers}, {val_subset}"
            )
        methods = multiprocessing.get_all_start_methods()
        if multiprocessing_context is not None and multiprocessing_context not in methods:
            raise ConfigValueError(
                f"data.multiprocessing_context={multiprocessing_context!r} is not a start method "
                f"of this platform; choose one of {methods} or null"
            )
        self.multiprocessing_context = multiprocessing_context
        self.dirs = {"train": train_dir, "val": val_dir, "test": test_dir}
        self.action_space = action_space
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers, self.seed, self.shuffle_window = num_workers, seed, shuffle_window
        self.drop_last, self.val_subset = drop_last, val_subset
        self.size_batches = size_batches
        self.pin_memory, self.prefetch_factor = pin_memory, prefetch_factor
        self._manifests: dict[str, dict] = {}

    # --- set-up -------------------------------------------------------------------------------
    def manifest(self, split: str) -> dict:
        """The manifest of ``split``, checked against ``action_space`` (cached)."""
        if split not in self._manifests:
            root = self.dirs[split]
            if root is None:
                raise ConfigValueError(f"SceneDataModule has no {split}_dir configured")
            manifest = read_manifest(root)
            expected = space_hash(self.action_space)
            if manifest["action_space_hash"] != expected:
                raise ConfigValueError(
                    f"{root}: shards were labelled with action space "
                    f"{manifest['config']['action_space']} "
                    f"(hash {manifest['action_space_hash']}), the model uses hash {expected}; "
                    "re-run drope-preprocess with the same action_space"
                )
            check_first_scene(root, manifest, manifest_sizes(manifest))  # the payload too
            self._manifests[split] = manifest
        return self._manifests[split]

    def setup(self, stage: str | None = None) -> None:
        """Read and check the manifests the stage needs (fails early, naming the folder)."""
        needed = {
            "fit": ("train", "val"),
            "validate": ("val",),
            "test": ("test",),
            "predict": ("test",),
        }
        for split in needed.get(stage or "", ("train", "val", "test")):
            if self.dirs[split] is not None:
                self.manifest(split)

    def _placement(self) -> tuple[int, int]:
        trainer = self.trainer
        if trainer is None:
            return 0, 1
        return int(trainer.global_rank), int(trainer.world_size)

    def _epoch(self) -> int:
        return int(self.trainer.current_epoch)

    def _loader(
        self, split: str, shuffle: bool, batch_size: int, max_scenes: int | None
    ) -> EpochLoader:
        self.manifest(split)
        # Training decodes the model members only; evaluation also the log payload (closed-loop
        # scoring).
        groups = ("model",) if split == "train" else GROUPS
        dataset = SceneStream(
            self.dirs[split],
            batch_size=batch_size,
            shuffle=shuffle,
            seed=self.seed,
            shuffle_window=self.shuffle_window,
            equalize=shuffle and self._placement()[1] > 1,
            drop_last=shuffle and self.drop_last,
            max_scenes=max_scenes,
            groups=groups,
            size_batches=shuffle and self.size_batches,
        )
        rank, world = self._placement()
        dataset.set_distributed(rank, world, self.num_workers)
        epoch_fn = self._epoch if (shuffle and self.trainer is not None) else None
        return EpochLoader(
            dataset,
            self.num_workers,
            epoch_fn=epoch_fn,
            pin_memory=self.pin_memory,
            prefetch_factor=self.prefetch_factor,
            multiprocessing_context=self.multiprocessing_context,
        )

    def train_dataloader(self) -> EpochLoader:
        return self._loader("train", True, self.batch_size, None)

    def val_dataloader(self) -> EpochLoader:
        return self._loader("val", False, self.eval_batch_size, self.val_subset)

    def test_dataloader(self) -> EpochLoader:
        return self._loader("test", False, self.eval_batch_size, None)

    # --- checkpoint ---------------------------------------------------------------------------
    def _fingerprint(self) -> dict[str, Any]:
        train = self.manifest("train") if self.dirs["train"] is not None else None
        rank, world = self._placement()
        return {
            "seed": self.seed,
            "world_size": world,
            "num_workers": self.num_workers,
            "batch_size": self.batch_size,
            "size_batches": self.size_batches,
            "train_config_hash": train["config_hash"] if train else None,
            "train_shards": [s["name"] for s in train["shards"]] if train else None,
        }

    def state_dict(self) -> dict[str, Any]:
        """What the saved loader position depends on (the position itself: Lightning's fit loop)."""
        return self._fingerprint()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Refuse to resume mid-epoch on other data or another layout of ranks and workers."""
        now = self._fingerprint()
        diff = sorted(k for k in state_dict if state_dict[k] != now.get(k))
        if diff:
            raise ConfigValueError(
                "checkpoint's data state does not match this SceneDataModule: "
                + ", ".join(f"{k}: saved {state_dict[k]!r}, now {now.get(k)!r}" for k in diff)
            )
