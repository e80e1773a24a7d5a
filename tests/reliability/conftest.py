"""Tiny shards for the reliability tests (the same generator as ``tests/test_train.py``)."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import pytest
from omegaconf import OmegaConf

from drope_traj.core.paths import CONF_DIR
from tests.model.scenarios import TINY_ACTION_SPACE, make_split


@pytest.fixture(autouse=True)
def _no_stale_log_handlers():
    """Drop root log handlers bound to a closed stream: an app run in-process earlier (Hydra's
    job logging) leaves one on the captured stderr of its test, and a later log record would
    print a "Logging error" traceback into another test's stderr."""
    root = logging.getLogger()
    root.handlers = [
        h for h in root.handlers if not getattr(getattr(h, "stream", None), "closed", False)
    ]
    yield


@pytest.fixture(scope="session")
def tiny_space():
    node = OmegaConf.merge(
        OmegaConf.load(CONF_DIR / "action_space" / "default.yaml"),
        OmegaConf.from_dotlist([o.removeprefix("data.action_space.") for o in TINY_ACTION_SPACE]),
    )
    return hydra.utils.instantiate(node)


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory: pytest.TempPathFactory, tiny_space) -> Path:
    """8 train, 2 val scenes labelled with the tiny action space."""
    root = tmp_path_factory.mktemp("reliability_data")
    for split, n in (("train", 8), ("val", 2), ("test", 2)):
        make_split(root, split, n, tiny_space)
    return root


def tiny_train(root: Path) -> list[str]:
    """Overrides for a few-second training on ``root`` (no validation, no pictures)."""
    return [
        f"data.train_dir={root / 'train'}",
        f"data.val_dir={root / 'val'}",
        f"data.test_dir={root / 'test'}",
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
