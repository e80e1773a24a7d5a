"""Progress lines without a terminal: the shared format, the generic helper, training's callback."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import pytest

from drope_traj.core import progress
from drope_traj.core.progress import Progress, progress_line
from drope_traj.model.callbacks import ProgressLog


def test_a_line_says_done_of_total_rate_elapsed_and_eta() -> None:
    line = progress_line("generate", 128, 512, 60.0, "scene")
    assert line == ("generate: 128/512 scenes (25 %), 2.13 scenes/s, elapsed 01:00, ETA 03:00")
    slow = progress_line("train", 10, 1400, 12.0, "step", rate_of=(9, 9.0), extra="loss 2.5")
    assert slow == ("train: 10/1400 steps (1 %), loss 2.5, 1 steps/s, elapsed 00:12, ETA 23:10"), (
        "rate over the steps after the first one, the loss beside the count"
    )
    assert "ETA" not in progress_line("test", 32, 32, 90.0, "scene")  # done
    assert progress_line("val", 4, None, 2.0, "scene") == "val: 4 scenes, 2 scenes/s, elapsed 00:02"


def test_plain_lines_at_the_first_update_then_at_most_every_every_s_and_at_the_end(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    now = [0.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    log = logging.getLogger("test.progress")
    with caplog.at_level(logging.INFO, logger="test.progress"):
        with Progress(10, "preprocess train", "file", log=log, every_s=30, tty=False) as bar:
            for _ in range(9):
                now[0] += 10.0
                bar.update()
        assert [r.getMessage().split(",")[0] for r in caplog.records] == [
            "preprocess train: 1/10 files (10 %)",  # the first update: an early ETA
            "preprocess train: 4/10 files (40 %)",  # 30 s later
            "preprocess train: 7/10 files (70 %)",
            "preprocess train: 9/10 files (90 %)",  # close(): the state at the end
        ]
        caplog.clear()
        with Progress(2, "preprocess val", "file", log=log, tty=False) as bar:
            bar.update(extra="128 scenes written")
        assert (
            caplog.records[0]
            .getMessage()
            .startswith("preprocess val: 1/2 files (50 %), 128 scenes written, ")
        )
        caplog.clear()
        with Progress(3, "quiet", "file", log=log, tty=False, disable=True) as bar:
            bar.update(3)
        assert not caplog.records


def _trainer(step: int, total: int = 100) -> SimpleNamespace:
    return SimpleNamespace(
        global_step=step, is_global_zero=True, sanity_checking=False,
        estimated_stepping_batches=total,
    )  # fmt: skip


def test_training_lines_give_step_loss_rate_and_eta_without_the_first_step(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    now = [0.0]
    monkeypatch.setattr("drope_traj.model.callbacks.time.perf_counter", lambda: now[0])
    monkeypatch.setattr("drope_traj.model.callbacks.is_tty", lambda stream: False)
    cb = ProgressLog(every_n_steps=5, every_s=None, first_after=2)
    cb.on_train_start(_trainer(0), None)
    with caplog.at_level(logging.INFO, logger="drope_traj.model.callbacks"):
        for step in range(1, 13):
            now[0] += 20.0 if step == 1 else 2.0  # a slow first step (data start-up)
            cb.on_train_batch_end(_trainer(step), None, {"loss": float(step)}, None, step - 1)
        cb.on_train_end(_trainer(12), None)
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [
        "train: 2/100 steps (2 %), loss 1.5, 2 s/step, elapsed 00:22, ETA 03:16",
        "train: 7/100 steps (7 %), loss 5, 2 s/step, elapsed 00:32, ETA 03:06",
        "train: 12/100 steps (12 %), loss 10, 2 s/step, elapsed 00:42, ETA 02:56",
    ]


def test_on_a_terminal_only_the_first_training_line_and_no_evaluation_lines(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr("drope_traj.model.callbacks.is_tty", lambda stream: True)
    cb = ProgressLog(every_n_steps=1, every_s=None, first_after=1)
    cb.on_train_start(_trainer(0), None)
    with caplog.at_level(logging.INFO, logger="drope_traj.model.callbacks"):
        for step in range(1, 6):
            cb.on_train_batch_end(_trainer(step), None, {"loss": 1.0}, None, step - 1)
        trainer = SimpleNamespace(**vars(_trainer(5)), num_test_batches=[2], test_dataloaders=[])
        cb.on_test_epoch_start(trainer, None)
        cb.on_test_batch_end(trainer, None, None, SimpleNamespace(batch_size=8), 0)
    assert [r.getMessage().split(":")[0] for r in caplog.records] == ["train"]
    with pytest.raises(ValueError, match="on_tty"):
        ProgressLog(on_tty="yes")


def test_evaluation_lines_count_scenes_and_end_with_the_true_total(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr("drope_traj.model.callbacks.is_tty", lambda stream: False)
    cb = ProgressLog(every_s=1e9)
    loader = SimpleNamespace(batch_size=None, dataset=SimpleNamespace(batch_size=8))
    trainer = SimpleNamespace(**vars(_trainer(0)), num_test_batches=[3], test_dataloaders=loader)
    with caplog.at_level(logging.INFO, logger="drope_traj.model.callbacks"):
        cb.on_test_epoch_start(trainer, None)
        for size in (8, 8, 5):  # a short last batch
            cb.on_test_batch_end(trainer, None, None, SimpleNamespace(batch_size=size), 0)
        cb.on_test_epoch_end(trainer, None)
    counts = [r.getMessage().split(" (")[0] for r in caplog.records]
    assert counts == ["test: 8/24 scenes", "test: 21/21 scenes"]
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="drope_traj.model.callbacks"):
        cb.on_test_epoch_start(trainer, None)  # one short batch: its first line is its last
        cb.on_test_batch_end(trainer, None, None, SimpleNamespace(batch_size=4), 0)
        cb.on_test_epoch_end(trainer, None)
    counts = [r.getMessage().split(" (")[0] for r in caplog.records]
    assert counts == ["test: 4/24 scenes", "test: 4/4 scenes"]
