"""Issue 34: the README's exit-code table holds for every app. The test reads the table and the
apps it names from the README, and runs one case per app and row (where the app has such a
case), checking the exit code, the one line ``<app>: error: ...`` and, for 74, that the line
names the output. Cases for 74 and 1 inject the fault (a full disk, a bug) at the app's edge;
the real faults are in the other tests of this folder."""

from __future__ import annotations

import errno
import re
import sys
from pathlib import Path

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra

from drope_traj.apps import eval as eval_app
from drope_traj.apps import generate as generate_app
from drope_traj.apps import preprocess as preprocess_app
from drope_traj.apps import train as train_app
from drope_traj.apps import wosac
from drope_traj.apps.womd import main as womd_main
from drope_traj.core import errors
from drope_traj.core.paths import PROJECT_ROOT
from drope_traj.data import writing
from drope_traj.womd import arrays_to_scenario, render, write_records
from tests.factories import make_scenario
from tests.reliability.test_atomic_abort import _FullDisk
from tests.reliability.test_one_line_errors import _run

README = PROJECT_ROOT / "README.md"


def _table() -> tuple[dict[int, str], set[str]]:
    """``{code: meaning}`` of the README's exit-code table and the apps its paragraph names."""
    text = README.read_text()
    start = text.index("Exit codes of every app")
    section = text[start : text.index("\n\n", text.index("| code | meaning |", start) + 1)]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\| (\d+) \| (.+) \|$", line)
        if m:
            rows[int(m[1])] = m[2]
    intro = section[: section.index("| code |")]
    return rows, set(re.findall(r"`(drope-[a-z]+)`", intro))


def test_the_table_is_the_one_of_drope_traj_errors() -> None:
    rows, apps = _table()
    assert set(rows) == {0, errors.EXIT_USAGE, errors.EXIT_DATA, errors.EXIT_IO, 1}
    assert apps == {
        "drope-preprocess",
        "drope-train",
        "drope-eval",
        "drope-generate",
        "drope-womd",
        "drope-wosac",
    }
    assert apps == {app for app, _ in CASES}


def _enospc(*_a, **_k):
    raise OSError(errno.ENOSPC, "No space left on device")


def _bug(*_a, **_k):
    raise ZeroDivisionError("a bug")


class _FullStdout:
    def write(self, text: str) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")

    def flush(self) -> None:
        pass

    def fileno(self) -> int:
        raise OSError(errno.EBADF, "no descriptor")


@pytest.fixture
def inputs(tmp_path: Path, tiny_root: Path) -> dict[str, Path]:
    from tests.reliability.test_wosac_faults import _pair

    record, shard = _pair(tmp_path)
    good = tmp_path / "good.tfrecord"
    write_records(good, [arrays_to_scenario(make_scenario(3)).SerializeToString()])
    (tmp_path / "random.tfrecord").write_bytes(b"\x07" * 100)
    archive = tmp_path / "cut.tar.gz"
    archive.write_bytes(b"\x1f\x8b\x08\x00" + b"\x00" * 20)
    torch.save({"state_dict": {"w": torch.zeros(2)}}, tmp_path / "weights.ckpt")
    (tmp_path / "empty.ckpt").write_bytes(b"")
    return {
        "tmp": tmp_path,
        "record": record,
        "shard": shard,
        "good": good,
        "random": tmp_path / "random.tfrecord",
        "archive": archive,
        "raw": tiny_root / "val_raw" / "val.tfrecord",
        "empty_ckpt": tmp_path / "empty.ckpt",
        "tiny": tiny_root,
    }


def _wosac(args, monkeypatch, capsys):
    code = wosac.main(args)
    return code, capsys.readouterr().err.strip()


def _womd(args, monkeypatch, capsys):
    code = womd_main(args)
    return code, capsys.readouterr().err.strip()


def _hydra(app):
    def run(args, monkeypatch, capsys):
        return _run(app, args, monkeypatch, capsys)

    return run


#: (app, code) -> (runner, arguments from the inputs, faults to inject, what the line names).
CASES = {
    ("drope-womd", 0): (_womd, lambda i: ["inspect", str(i["good"])], {}, None),
    ("drope-womd", 64): (_womd, lambda i: ["inspect", str(i["tmp"] / "no.tfrecord")], {}, "no."),
    ("drope-womd", 65): (_womd, lambda i: ["inspect", str(i["random"])], {}, "random.tfrecord"),
    ("drope-womd", 74): (
        _womd,
        lambda i: ["render", str(i["good"]), "-o", str(i["tmp"] / "p.png")],
        {"full_render": True},
        "under {tmp}",
    ),
    ("drope-wosac", 0): (
        _wosac,
        lambda i: [
            "--scenario",
            str(i["record"]),
            "--rollouts",
            str(i["shard"]),
            "--num-rollouts",
            "4",
        ],
        {},
        None,
    ),
    ("drope-wosac", 64): (
        _wosac,
        lambda i: ["--scenario", str(i["record"]), "--rollouts", str(i["shard"]), "--device", "x"],
        {},
        "--device",
    ),
    ("drope-wosac", 65): (
        _wosac,
        lambda i: ["--scenario", str(i["record"]), "--rollouts", str(i["archive"])],
        {},
        "cut.tar.gz",
    ),
    ("drope-wosac", 74): (
        _wosac,
        lambda i: [
            "--scenario",
            str(i["record"]),
            "--rollouts",
            str(i["shard"]),
            "--num-rollouts",
            "4",
        ],
        {"full_stdout": True},
        "to stdout",
    ),
    ("drope-wosac", 1): (
        _wosac,
        lambda i: [
            "--scenario",
            str(i["record"]),
            "--rollouts",
            str(i["shard"]),
            "--num-rollouts",
            "4",
        ],
        {"patch": (wosac, "score_scenario", _bug)},
        None,
    ),
    ("drope-preprocess", 64): (
        _hydra(preprocess_app),
        lambda i: [f"input={i['tmp']}/none.tfrecord", f"output_dir={i['tmp']}/o"],
        {},
        "none.tfrecord",
    ),
    ("drope-preprocess", 65): (
        _hydra(preprocess_app),
        lambda i: [f"input={i['random']}", f"output_dir={i['tmp']}/o"],
        {},
        "{tmp}/o",
    ),
    ("drope-preprocess", 74): (
        _hydra(preprocess_app),
        lambda i: [f"input={i['raw']}", f"output_dir={i['tmp']}/o"],
        {"patch": (writing, "write_shard", _enospc)},
        "under {tmp}/o",
    ),
    ("drope-train", 64): (_hydra(train_app), lambda i: ["trainer.max_steps=abc"], {}, "max_steps"),
    ("drope-train", 65): (
        _hydra(train_app),
        lambda i: [f"ckpt_path={i['empty_ckpt']}"],
        {},
        "empty.ckpt",
    ),
    ("drope-train", 74): (
        _hydra(train_app),
        lambda i: [f"paths.output_dir={i['tmp']}/run"],
        {"patch": (train_app, "check_resume", _enospc)},
        "under {tmp}/run",
    ),
    ("drope-train", 1): (
        _hydra(train_app),
        lambda i: [],
        {"patch": (train_app, "check_resume", _bug)},
        None,
    ),
    ("drope-eval", 64): (
        _hydra(eval_app),
        lambda i: [f"ckpt_path={i['tmp']}/missing.ckpt"],
        {},
        "missing.ckpt",
    ),
    ("drope-eval", 65): (
        _hydra(eval_app),
        lambda i: [f"ckpt_path={i['empty_ckpt']}"],
        {},
        "empty.ckpt",
    ),
    ("drope-eval", 74): (
        _hydra(eval_app),
        lambda i: [f"ckpt_path={i['empty_ckpt']}", f"paths.output_dir={i['tmp']}/ev"],
        {"patch": (eval_app, "load_checkpoint", _enospc)},
        "under {tmp}/ev",
    ),
    ("drope-generate", 64): (
        _hydra(generate_app),
        lambda i: ["num_scenes=abc", f"output_dir={i['tmp']}/g"],
        {},
        "num_scenes",
    ),
    ("drope-generate", 74): (
        _hydra(generate_app),
        lambda i: [f"output_dir={i['tmp']}/g"],
        {"patch": (generate_app, "generate_dataset", _enospc)},
        "under {tmp}/g",
    ),
}


@pytest.mark.parametrize(("app", "code"), sorted(CASES), ids=[f"{a}-{c}" for a, c in sorted(CASES)])
def test_each_app_gives_the_tables_code(app: str, code: int, inputs, monkeypatch, capsys) -> None:
    rows, _ = _table()
    assert code in rows
    runner, make_args, faults, names = CASES[(app, code)]
    tmp = inputs["tmp"]
    args = make_args(inputs)
    if runner not in (_wosac, _womd):
        args = [*args, f"hydra.run.dir={tmp}/h"]
    if "patch" in faults:
        monkeypatch.setattr(*faults["patch"])
    if faults.get("full_render"):

        class FullDiskFile(render.AtomicFile):
            def __init__(self, path) -> None:
                super().__init__(path)
                self.file = _FullDisk(self.file)

        monkeypatch.setattr(render, "AtomicFile", FullDiskFile)
    if faults.get("full_stdout"):
        monkeypatch.setattr(sys, "stdout", _FullStdout())
        monkeypatch.setattr(wosac.os, "dup2", lambda *a: None)
    if code == 1:  # a bug keeps its traceback: the error propagates, Python exits 1
        monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
        GlobalHydra.instance().clear()
        with pytest.raises(ZeroDivisionError):
            if runner is _wosac:
                wosac.main(args)
            else:
                monkeypatch.setattr(sys, "argv", [app, *args])
                train_app.main()
        return
    got, err = runner(args, monkeypatch, capsys)
    assert got == code, err
    if code == 0:
        assert "error" not in err
        return
    assert len(err.splitlines()) == 1 and err.startswith(f"{app}: error: "), err
    assert "Traceback" not in err
    if names:
        assert names.format(tmp=tmp) in err, err
