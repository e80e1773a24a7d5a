"""Quiet by default: the third-party noise is filtered, precisely; the user's own warnings stay."""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from drope_traj.core.quiet import ADVERT_LOGGERS, WARNINGS, quiet_third_party
from tests.tiny_run import TINY_ACTION_SPACE, data_dirs, make_tiny_data, tiny_space

#: Each filtered warning as its library raises it: (text, category, module it is attributed to).
RAISED = [
    (
        "'set_vital' is deprecated, please do not call",
        UserWarning,
        "torchdata.stateful_dataloader.stateful_dataloader",
    ),
    (
        "`isinstance(treespec, LeafSpec)` is deprecated, use `isinstance(treespec, TreeSpec) "
        "and treespec.is_leaf()` instead.",
        FutureWarning,
        "lightning.pytorch.utilities._pytree",
    ),
    (
        "Your `IterableDataset` has `__len__` defined. In combination with multi-process data "
        "loading (when num_workers > 1), `__len__` could be inaccurate",
        UserWarning,
        "lightning.pytorch.utilities.data",
    ),
]


def _shown(text: str, category: type[Warning], module: str) -> bool:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        quiet_third_party()
        warnings.warn_explicit(text, category, f"{module.replace('.', '/')}.py", 1, module=module)
    return bool(caught)


def test_each_filter_names_message_category_and_module() -> None:
    assert len(WARNINGS) == len(RAISED)
    for text, category, module in RAISED:
        assert not _shown(text, category, module), text
        assert _shown(text, category, "drope_traj.data.dataset"), "the same text elsewhere shows"
        assert _shown("'set_vital' is the user's own", category, module), "another message shows"
    assert _shown(RAISED[0][0], DeprecationWarning, RAISED[0][2]), "another category shows"


def test_lightnings_logger_advert_is_dropped_and_its_other_lines_kept(caplog) -> None:
    quiet_third_party()
    quiet_third_party()  # idempotent
    log = logging.getLogger(ADVERT_LOGGERS[0])
    assert len(log.filters) == 1
    with caplog.at_level(logging.INFO, logger=ADVERT_LOGGERS[0]):
        for tip in (
            "💡 Tip: For seamless cloud logging and experiment tracking, try installing "
            "[litlogger](https://pypi.org/project/litlogger/) to enable LitLogger, ...",
            "💡 Tip: For seamless cloud uploads and versioning, try installing "
            "[litmodels](https://pypi.org/project/litmodels/) to enable LitModelCheckpoint, ...",
        ):
            log.info(tip)
        log.info("GPU available: False, used: False")
        log.info("💡 Tip: a tip that is not an advert")
    assert [r.getMessage() for r in caplog.records] == [
        "GPU available: False, used: False",
        "💡 Tip: a tip that is not an advert",
    ]


@pytest.mark.slow
def test_a_quickstart_sized_run_prints_progress_but_none_of_the_filtered_noise(
    tmp_path: Path,
) -> None:
    """``drope-train`` then ``drope-eval``, ``experiment=quickstart`` cut to tiny, output to a
    pipe as in ``make quickstart > log 2>&1``: progress lines with an ETA, no filtered warning or
    advert, and Lightning's warning about the user's own settings (fewer batches than the
    logging interval) still there."""
    make_tiny_data(tmp_path, tiny_space(), 12, 4, 4)
    tiny = [
        "experiment=quickstart",
        f"paths.data_dir={tmp_path}",
        *data_dirs(tmp_path),
        "data.eval_batch_size=2",
        *TINY_ACTION_SPACE,
        "model.net.dim=32",
        "model.net.num_layers=1",
        "model.num_eval_rollouts=2",
        "extras.print_config=false",
    ]
    env = {**os.environ, "PROJECT_ROOT": str(tmp_path), "OMP_NUM_THREADS": "1"}

    def run(app: str, *overrides: str) -> str:
        cmd = [sys.executable, "-m", app, *tiny, *overrides]
        proc = subprocess.run(
            cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
        )
        out = proc.stdout + proc.stderr
        assert proc.returncode == 0, out[-3000:]
        for message, _, _ in WARNINGS:
            assert not re.search(message, out), message
        assert "💡 Tip" not in out and "litlogger" not in out and "litmodels" not in out
        return out

    out = run(
        "drope_traj.apps.train",
        "trainer.max_steps=4",
        "trainer.val_check_interval=4",
        "callbacks.progress_log.first_after=1",
        f"hydra.run.dir={tmp_path / 'train'}",
    )
    assert "smaller than the logging interval" in out  # the user's concern (log_every_n_steps)
    assert re.search(r"train: 2/4 steps \(50 %\), loss [\d.]+, .*ETA \d\d:\d\d", out), out[-3000:]
    assert re.search(r"train: 4/4 steps \(100 %\)", out)
    out = run(
        "drope_traj.apps.eval",
        f"ckpt_path={tmp_path / 'train' / 'checkpoints' / 'last.ckpt'}",
        "num_pictures=0",
        "gif=false",
        f"hydra.run.dir={tmp_path / 'eval'}",
    )
    assert re.search(r"test: 2/4 scenes \(50 %\), .*ETA \d\d:\d\d", out), out[-3000:]
    assert re.search(r"test: 4/4 scenes \(100 %\)", out)
