"""Issue 15 item 5: a user error in a Hydra app is one line on stderr naming the key, file or path,
with a documented exit code (``drope_traj.core.errors``): 64 usage, 65 data, 74 I/O; the traceback
only with ``HYDRA_FULL_ERROR=1``."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra

from drope_traj.apps import eval as eval_app
from drope_traj.apps import generate as generate_app
from drope_traj.apps import preprocess as preprocess_app
from drope_traj.apps import train as train_app
from drope_traj.core.errors import (
    EXIT_DATA,
    EXIT_IO,
    EXIT_USAGE,
    ConfigValueError,
    classify,
    one_line,
)
from drope_traj.core.paths import PROJECT_ROOT
from drope_traj.data import writing
from tests.tiny_run import tiny_train


def _run(app, argv: list[str], monkeypatch, capsys) -> tuple[int, str]:
    """Run ``app``'s console entry in-process; (exit code, stderr without library warnings)."""
    monkeypatch.setattr(sys, "argv", ["app", *argv])
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    GlobalHydra.instance().clear()
    with pytest.raises(SystemExit) as info:
        app.main()
    err = [
        ln[ln.index("drope-") :] if "drope-" in ln else ln
        for ln in capsys.readouterr().err.splitlines()
        if "drope-" in ln or "Traceback" in ln
    ]
    return info.value.code, "\n".join(err)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ckpt")
    torch.save({"state_dict": {"w": torch.zeros(64, 64)}}, root / "good.ckpt")
    data = (root / "good.ckpt").read_bytes()
    (root / "truncated.ckpt").write_bytes(data[: len(data) * 7 // 10])
    (root / "empty.ckpt").write_bytes(b"")
    (root / "random.ckpt").write_bytes(os.urandom(4096))
    (root / "folder.ckpt").mkdir()
    return root


@pytest.mark.parametrize(
    ("override", "code", "names"),
    [
        ("trainer.max_steps=abc", EXIT_USAGE, "trainer.max_steps: expected int, got str 'abc'"),
        ("trainer.max_stepz=3", EXIT_USAGE, "trainer.max_stepz"),
        ("trainer=nonexistent", EXIT_USAGE, "trainer/nonexistent"),
        ("seed=abc", EXIT_USAGE, "seed"),
        ("trainer.max_steps=[1", EXIT_USAGE, "'[1'"),
        ("ckpt_path={ck}/missing.ckpt", EXIT_USAGE, "ckpt_path={ck}/missing.ckpt: no such file"),
        ("ckpt_path={ck}/folder.ckpt", EXIT_USAGE, "ckpt_path={ck}/folder.ckpt: is a folder"),
        ("ckpt_path={ck}/empty.ckpt", EXIT_DATA, "ckpt_path={ck}/empty.ckpt: empty file"),
        (
            "ckpt_path={ck}/random.ckpt",
            EXIT_DATA,
            "ckpt_path={ck}/random.ckpt: not a PyTorch checkpoint",
        ),
        (
            "ckpt_path={ck}/truncated.ckpt",
            EXIT_DATA,
            "ckpt_path={ck}/truncated.ckpt: not a PyTorch checkpoint",
        ),
    ],
)
def test_train_usage_errors(
    override, code, names, checkpoints, tmp_path, monkeypatch, capsys
) -> None:
    got, err = _run(
        train_app,
        [override.format(ck=checkpoints), f"hydra.run.dir={tmp_path}", "logger=csv"],
        monkeypatch,
        capsys,
    )
    assert (got, len(err.splitlines())) == (code, 1), err
    assert err.startswith("drope-train: error: ") and names.format(ck=checkpoints) in err
    assert "weights_only=False" not in err


def test_eval_refuses_a_random_checkpoint(checkpoints, tmp_path, monkeypatch, capsys) -> None:
    got, err = _run(
        eval_app,
        [f"ckpt_path={checkpoints}/random.ckpt", f"hydra.run.dir={tmp_path}"],
        monkeypatch,
        capsys,
    )
    assert (
        got == EXIT_DATA
        and err.startswith("drope-eval: error: ckpt_path=")
        and len(err.splitlines()) == 1
    )


def test_eval_checkpoint_without_state_dict(checkpoints, tmp_path, monkeypatch, capsys) -> None:
    torch.save({"weights": 1}, tmp_path / "other.ckpt")
    got, err = _run(
        eval_app,
        [f"ckpt_path={tmp_path}/other.ckpt", f"hydra.run.dir={tmp_path}"],
        monkeypatch,
        capsys,
    )
    assert got == EXIT_DATA and "holds no 'state_dict'" in err


def test_generate_bad_number(tmp_path, monkeypatch, capsys) -> None:
    got, err = _run(
        generate_app,
        ["num_scenes=abc", f"output_dir={tmp_path}/g", f"hydra.run.dir={tmp_path}"],
        monkeypatch,
        capsys,
    )
    assert (got, err) == (
        EXIT_USAGE,
        "drope-generate: error: num_scenes: expected an integer, got 'abc'",
    )


@pytest.fixture
def raw_input(tiny_root: Path) -> Path:
    return tiny_root / "val_raw" / "val.tfrecord"


def test_preprocess_paths(raw_input, tmp_path, monkeypatch, capsys) -> None:

    def run(*a):
        return _run(preprocess_app, [*a, f"hydra.run.dir={tmp_path}/h"], monkeypatch, capsys)

    got, err = run(f"input={tmp_path}/none.tfrecord", f"output_dir={tmp_path}/o")
    assert (got, err) == (
        EXIT_USAGE,
        f"drope-preprocess: error: no such file: '{tmp_path}/none.tfrecord'",
    )
    got, err = run(f"output_dir={tmp_path}/o")
    assert got == EXIT_USAGE and "Missing mandatory value: input" in err
    (tmp_path / "afile").write_text("")
    got, err = run(f"input={raw_input}", f"output_dir={tmp_path}/afile")
    assert got == EXIT_USAGE and f"'{tmp_path}/afile': File exists (expected a folder" in err
    got, err = run(f"input={raw_input}", f"output_dir={tmp_path}/afile/sub")
    assert got == EXIT_USAGE and f"'{tmp_path}/afile/sub'" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    ("fault", "code", "says"),
    [
        (
            PermissionError(errno.EACCES, "Permission denied", "{out}/.x.tar.tmp"),
            EXIT_USAGE,
            "'{out}/.x.tar.tmp': Permission denied",
        ),
        (
            OSError(errno.EROFS, "Read-only file system", "{out}/.x.tar.tmp"),
            EXIT_USAGE,
            "Read-only file system",
        ),
        (
            OSError(errno.ENOSPC, "No space left on device"),
            EXIT_IO,
            "No space left on device (errno 28) while writing under {out}",
        ),
    ],
)
def test_preprocess_write_faults(
    fault, code, says, raw_input, tmp_path, monkeypatch, capsys
) -> None:
    out = tmp_path / "o"
    if fault.filename:
        fault = type(fault)(fault.errno, fault.strerror, fault.filename.format(out=out))

    def broken(*_a, **_k):
        raise fault

    monkeypatch.setattr(writing, "write_shard", broken)
    got, err = _run(
        preprocess_app,
        [f"input={raw_input}", f"output_dir={out}", f"hydra.run.dir={tmp_path}/h"],
        monkeypatch,
        capsys,
    )
    assert (got, len(err.splitlines())) == (code, 1) and says.format(out=out) in err, err


def test_bad_shard_in_training_is_one_data_line(tiny_root, tmp_path, monkeypatch, capsys) -> None:
    bad = tmp_path / "train"
    shutil.copytree(tiny_root / "train", bad)
    shard = sorted(bad.glob("*.tar"))[0]
    shard.write_bytes(shard.read_bytes()[:2000])
    args = [
        *tiny_train(tiny_root),
        f"data.train_dir={bad}",
        "trainer.max_steps=2",
        f"hydra.run.dir={tmp_path}/h",
    ]
    got, err = _run(train_app, args, monkeypatch, capsys)
    assert (got, len(err.splitlines())) == (EXIT_DATA, 1) and shard.name in err, err
    got, err = _run(train_app, [*args, f"data.train_dir={tmp_path}/nowhere"], monkeypatch, capsys)
    assert (
        got == EXIT_USAGE
        and f"{tmp_path}/nowhere/manifest.json" in err
        and "run drope-preprocess" in err
    )


def test_full_error_gives_the_traceback(monkeypatch, tmp_path) -> None:
    monkeypatch.setattr(sys, "argv", ["app", "trainer.max_steps=abc", f"hydra.run.dir={tmp_path}"])
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    GlobalHydra.instance().clear()
    with pytest.raises(ConfigValueError, match="trainer.max_steps"):
        train_app.main()


def test_a_bug_keeps_its_traceback() -> None:
    assert classify(KeyError("x")) is None and classify(ZeroDivisionError()) is None


def test_dataloader_worker_message_is_reduced_to_its_last_line() -> None:
    wrapped = (
        "Caught ShardError in DataLoader worker process 0.\n"
        "Original Traceback (most recent call last):\n"
        '  File "x.py", line 1, in f\n    g()\n'
        "drope_traj.data.shards.ShardError: corrupt shard a.tar: eof\n"
    )
    assert one_line(wrapped) == "corrupt shard a.tar: eof"
    assert classify(RuntimeError(wrapped)) == (EXIT_DATA, "corrupt shard a.tar: eof")


def test_composition_error_from_the_console_is_one_line(tmp_path) -> None:
    """Hydra's own composition error, through the real entry point (one subprocess)."""
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT / "src"), "PROJECT_ROOT": str(PROJECT_ROOT)}
    env.pop("HYDRA_FULL_ERROR", None)
    proc = subprocess.run(
        [sys.executable, "-m", "drope_traj.apps.train", "foo=1", f"hydra.run.dir={tmp_path}"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == EXIT_USAGE
    assert proc.stderr.strip() == (
        "drope-train: error: Could not override 'foo'. To append to your config use +foo=1"
    )
