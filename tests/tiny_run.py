"""Tiny train / eval runs of the apps: the tiny action space, its shards, and the overrides.

The shards are :func:`tests.factories.make_split`'s (vehicles on four straight lanes, written by the
data package's own ``preprocess``); the runs compose the real ``conf/`` with overrides that shrink
the model and the loaders, so a run takes seconds on a CPU. The ``data_root`` fixture
(``tests/conftest.py``) and ``tiny_root`` (``tests/reliability/conftest.py``) build their folders
with :func:`make_tiny_data`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import hydra
import lightning as L
from lightning import Callback, LightningModule, Trainer
from omegaconf import OmegaConf

from drope_traj.core.paths import CONF_DIR
from drope_traj.kinematics import ActionSpace
from tests.factories import make_split

#: Overrides that shrink ``conf/action_space/default.yaml`` to a 5 x 5 grid for fast tests.
TINY_ACTION_SPACE = ["data.action_space.num_accel=5", "data.action_space.num_yaw_rate=5"]


def tiny_space() -> ActionSpace:
    """The action space of ``conf/action_space/default.yaml`` with :data:`TINY_ACTION_SPACE`."""
    node = OmegaConf.merge(
        OmegaConf.load(CONF_DIR / "action_space" / "default.yaml"),
        OmegaConf.from_dotlist([o.removeprefix("data.action_space.") for o in TINY_ACTION_SPACE]),
    )
    return hydra.utils.instantiate(node)


def make_tiny_data(root: Path, space: ActionSpace, train: int, val: int, test: int) -> Path:
    """``root/{train,val,test}`` shards of that many tiny scenes, labelled with ``space``."""
    for split, n in (("train", train), ("val", val), ("test", test)):
        make_split(root, split, n, space)
    return root


def data_dirs(root: Path) -> list[str]:
    """The three shard folders of :func:`make_tiny_data` as overrides."""
    return [
        f"data.train_dir={root / 'train'}",
        f"data.val_dir={root / 'val'}",
        f"data.test_dir={root / 'test'}",
    ]


def tiny(root: Path) -> list[str]:
    """Overrides of a tiny train / eval run on ``root``: 2-scene batches, a 32-wide one-layer
    network, 2 rollouts, csv logger, CPU."""
    return [
        *data_dirs(root),
        "data.num_workers=0",
        "data.batch_size=2",
        "data.eval_batch_size=2",
        *TINY_ACTION_SPACE,
        "model.net.dim=32",
        "model.net.num_layers=1",
        "model.num_eval_rollouts=2",
        "model.val_rollout_batches=1",
        "logger=csv",
        "trainer=cpu",
        "extras.print_config=false",
        "trainer.log_every_n_steps=1",
    ]


def two_steps_with_last_checkpoint(root: Path, ckpt_dir: Path) -> list[str]:
    """Overrides of a 2-step tiny run that leaves ``ckpt_dir/last.ckpt`` (and no validation)."""
    return [
        *tiny(root),
        "trainer.max_steps=2",
        "trainer.limit_val_batches=0",
        "callbacks=none",
        "+callbacks.ckpt._target_=lightning.pytorch.callbacks.ModelCheckpoint",
        f"+callbacks.ckpt.dirpath={ckpt_dir}",
        "+callbacks.ckpt.save_last=true",
    ]


def tiny_train(root: Path) -> list[str]:
    """Overrides for a few-second training on ``root`` (no validation, no pictures), a 16-wide
    network, one rollout; the run is cut by the test's own ``trainer.max_steps``."""
    return [
        *data_dirs(root),
        "data.num_workers=0",
        "data.batch_size=2",
        "data.eval_batch_size=2",
        *TINY_ACTION_SPACE,
        "model.net.dim=16",
        "model.net.num_layers=1",
        "model.net.ff_mult=1",
        "model.num_eval_rollouts=1",
        "logger=csv",
        "trainer=cpu",
        "extras.print_config=false",
        "trainer.log_every_n_steps=1",
        "trainer.max_epochs=-1",
        "trainer.limit_val_batches=0",
        "callbacks=none",
        "+callbacks.ckpt._target_=lightning.pytorch.callbacks.ModelCheckpoint",
        "+callbacks.ckpt.save_last=true",
    ]


def with_callback(callback: Callback):
    """A ``Trainer.__init__`` that appends ``callback`` to the configured ones."""
    init = L.Trainer.__init__

    def patched(self, *args, callbacks=None, **kwargs):
        init(self, *args, callbacks=[*(callbacks or []), callback], **kwargs)

    return patched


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
