"""Issue 34 item 8: the same mistake has the same exit code in every app (the README's table):
an unreadable manifest or shard is usage (64) in drope-train as elsewhere, a read-only output
is usage (64) in ``drope-womd render`` as in the Hydra apps. (``--num-rollouts 0``, an empty
submission glob and ``init_from=`` of another config: ``test_wosac_faults.py``,
``test_checkpoint_faults.py``.)"""

from __future__ import annotations

import errno
import shutil
from pathlib import Path

import pytest

from drope_traj.apps import train as train_app
from drope_traj.apps.womd import main as womd_main
from drope_traj.core.errors import EXIT_USAGE
from drope_traj.data import shards
from drope_traj.womd import arrays_to_scenario, render, write_records
from tests.factories import make_scenario
from tests.reliability.test_one_line_errors import _run
from tests.tiny_run import tiny_train


@pytest.mark.parametrize("which", ["manifest.json", "shard"])
def test_an_unreadable_manifest_or_shard_is_usage_in_training(
    which: str, tiny_root: Path, tmp_path: Path, monkeypatch, capsys
) -> None:
    """Root reads any file, so the permission error is raised where the file is opened."""
    root = tmp_path / "train"
    shutil.copytree(tiny_root / "train", root)
    name = which if which == "manifest.json" else sorted(p.name for p in root.glob("*.tar"))[0]
    locked = root / name
    real = shards.gopen

    def gopen(url, *a, **k):
        if Path(str(url)) == locked:
            raise PermissionError(errno.EACCES, "Permission denied", str(url))
        return real(url, *a, **k)

    monkeypatch.setattr(shards, "gopen", gopen)
    code, err = _run(
        train_app,
        [
            *tiny_train(tiny_root),
            f"data.train_dir={root}",
            "trainer.max_steps=2",
            f"hydra.run.dir={tmp_path}/h",
            f"+callbacks.ckpt.dirpath={tmp_path}/ck",
        ],
        monkeypatch,
        capsys,
    )
    assert code == EXIT_USAGE and len(err.splitlines()) == 1, err
    assert err.startswith("drope-train: error: ") and str(locked) in err
    assert "Permission denied" in err and "Traceback" not in err


def test_render_onto_a_read_only_file_system_is_usage(tmp_path: Path, capsys, monkeypatch) -> None:
    record = tmp_path / "one.tfrecord"
    write_records(record, [arrays_to_scenario(make_scenario(3)).SerializeToString()])
    out = tmp_path / "ro" / "p.png"
    out.parent.mkdir()

    def read_only(path):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(render, "AtomicFile", read_only)
    assert womd_main(["render", str(record), "-o", str(out)]) == EXIT_USAGE
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith("drope-womd: error: ") and "Read-only file system" in line
    assert str(out) in line and list(out.parent.iterdir()) == []


def test_a_loader_workers_unreadable_shard_is_usage_too() -> None:
    """With ``data.num_workers > 0`` the worker's error arrives as text; its errno still rules."""
    from drope_traj.core.errors import EXIT_DATA, EXIT_IO, classify

    def wrapped(last: str) -> RuntimeError:
        return RuntimeError(
            "Caught ShardError in DataLoader worker process 0.\n"
            "Original Traceback (most recent call last):\n"
            '  File "x.py", line 1, in f\n    g()\n'
            f"drope_traj.data.shards.ShardError: {last}\n"
        )

    denied = "cannot open shard a.tar: [Errno 13] Permission denied: 'a.tar'"
    assert classify(wrapped(denied)) == (EXIT_USAGE, denied)
    assert classify(wrapped("corrupt shard a.tar: [Errno 5] Input/output error"))[0] == EXIT_IO
    assert classify(wrapped("corrupt shard a.tar: unexpected end of data"))[0] == EXIT_DATA
