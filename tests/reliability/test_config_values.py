"""Issue 34 item 5: a value of the right kind of key but unusable (``scenes_per_shard=abc``, a
negative learning rate) is one line naming the key, exit 64, not a traceback from the code that
uses it."""

from __future__ import annotations

from pathlib import Path

from drope_traj.apps import preprocess as preprocess_app
from drope_traj.apps import train as train_app
from drope_traj.core.errors import EXIT_USAGE
from tests.reliability.test_one_line_errors import _run
from tests.tiny_run import tiny_train


def test_preprocess_scenes_per_shard_abc(tiny_root: Path, tmp_path, monkeypatch, capsys) -> None:
    out = tmp_path / "o"
    code, err = _run(
        preprocess_app,
        [
            f"input={tiny_root / 'val_raw' / 'val.tfrecord'}",
            f"output_dir={out}",
            "scenes_per_shard=abc",
            f"hydra.run.dir={tmp_path}/h",
        ],
        monkeypatch,
        capsys,
    )
    assert (code, err) == (
        EXIT_USAGE,
        "drope-preprocess: error: scenes_per_shard: expected an integer, got str 'abc'",
    )
    assert not out.exists() or not list(out.iterdir())


def test_train_negative_learning_rate(tiny_root: Path, tmp_path, monkeypatch, capsys) -> None:
    code, err = _run(
        train_app,
        [
            *tiny_train(tiny_root),
            "trainer.max_steps=2",
            "model.optimizer.lr=-1",
            f"hydra.run.dir={tmp_path}/h",
            f"+callbacks.ckpt.dirpath={tmp_path}/ck",
        ],
        monkeypatch,
        capsys,
    )
    assert code == EXIT_USAGE and len(err.splitlines()) == 1, err
    assert err.startswith("drope-train: error: invalid config: model.optimizer.lr: ")
    assert "expected a number > 0, got -1" in err and "Traceback" not in err
    assert not (tmp_path / "ck").exists()
