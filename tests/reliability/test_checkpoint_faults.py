"""Issue 34 items 1, 2, 6, 8 (init_from) and 9 (max_steps): checkpoint mistakes through the apps'
entry points are one line ``<app>: error: ...`` naming ``key=path`` with the README's code, no
traceback, and no checkpoint written."""

from __future__ import annotations

import pickle
import sys
import zipfile
from pathlib import Path

import pytest
import torch
from hydra.core.global_hydra import GlobalHydra

from drope_traj.apps import eval as eval_app
from drope_traj.apps import train as train_app
from drope_traj.core.errors import EXIT_DATA, EXIT_USAGE
from drope_traj.model import checkpoint_io
from tests.reliability.test_one_line_errors import _run
from tests.tiny_run import tiny_train


class _Boom:
    """Unpickling this would run ``print`` (weights_only refuses it)."""

    def __reduce__(self):
        return (print, ("pickle ran",))


@pytest.fixture(scope="module")
def trained(tiny_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-step tiny run's ``last.ckpt`` (a real Lightning checkpoint)."""
    out = tmp_path_factory.mktemp("trained")
    argv = [*tiny_train(tiny_root), "trainer.max_steps=3", f"+callbacks.ckpt.dirpath={out}"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sys, "argv", ["drope-train", *argv, f"hydra.run.dir={out}/run"])
        GlobalHydra.instance().clear()
        train_app.main()
    GlobalHydra.instance().clear()
    return out / "last.ckpt"


@pytest.fixture(scope="module")
def not_lightning(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("not_lightning")
    files = {
        "plain_state_dict": {"w": torch.zeros(3)},
        "no_lightning_keys": {"state_dict": {"w": torch.zeros(3)}},
        "a_list": [torch.zeros(3)],
    }
    paths = {}
    for name, obj in files.items():
        torch.save(obj, root / f"{name}.ckpt")
        paths[name] = root / f"{name}.ckpt"
    with zipfile.ZipFile(root / "foreign.ckpt", "w") as zf:
        zf.writestr("readme.txt", "not a checkpoint")
    paths["foreign_zip"] = root / "foreign.ckpt"
    with zipfile.ZipFile(root / "pickle.ckpt", "w") as zf:  # torch's layout, a hostile pickle
        zf.writestr("archive/data.pkl", pickle.dumps(_Boom()))
        zf.writestr("archive/version", "3\n")
    paths["malicious_pickle"] = root / "pickle.ckpt"
    return paths


def _train(args: list[str], monkeypatch, capsys, root: Path, out: Path) -> tuple[int, str]:
    return _run(
        train_app,
        [*tiny_train(root), f"hydra.run.dir={out}", f"+callbacks.ckpt.dirpath={out}/ck", *args],
        monkeypatch,
        capsys,
    )


def _one_line(err: str, app: str) -> None:
    assert len(err.splitlines()) == 1 and err.startswith(f"{app}: error: "), err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    "name", ["plain_state_dict", "no_lightning_keys", "a_list", "foreign_zip", "malicious_pickle"]
)
def test_resume_from_a_file_that_is_not_a_lightning_checkpoint(
    name, not_lightning, tiny_root, tmp_path, monkeypatch, capsys
) -> None:
    """Item 2: ``ckpt_path=`` gives one line and exit 65, as ``init_from=`` and drope-eval do."""
    path = not_lightning[name]
    codes, errs = {}, {}
    for key in ("ckpt_path", "init_from"):
        code, err = _train(
            ["trainer.max_steps=2", f"{key}={path}"], monkeypatch, capsys, tiny_root, tmp_path
        )
        _one_line(err, "drope-train")
        assert f"{key}={path}" in err and "pickle ran" not in err
        codes[key], errs[key] = code, err
    code, err = _run(
        eval_app, [f"ckpt_path={path}", f"hydra.run.dir={tmp_path}/e"], monkeypatch, capsys
    )
    _one_line(err, "drope-eval")
    codes["eval"] = code
    if name == "no_lightning_keys":  # weights (of another network here): never resumable
        assert codes["ckpt_path"] == EXIT_DATA
        assert "not a Lightning training checkpoint" in errs["ckpt_path"]
    else:
        assert set(codes.values()) == {EXIT_DATA}, codes
    assert not (tmp_path / "ck").exists() or not list((tmp_path / "ck").iterdir())


def test_eval_refuses_a_checkpoint_with_a_nan_parameter(
    trained, tmp_path, monkeypatch, capsys
) -> None:
    """Item 1: scored before, exit 0 with a full metrics table; now one line naming it, 65."""
    state = torch.load(trained, weights_only=True)
    name = next(k for k, v in state["state_dict"].items() if v.is_floating_point())
    state["state_dict"][name].view(-1)[0] = float("nan")
    bad = tmp_path / "nan.ckpt"
    torch.save(state, bad)
    code, err = _run(
        eval_app, [f"ckpt_path={bad}", f"hydra.run.dir={tmp_path}/e"], monkeypatch, capsys
    )
    _one_line(err, "drope-eval")
    assert code == EXIT_DATA and f"ckpt_path={bad}: parameter {name}" in err and "NaN" in err
    assert not (tmp_path / "e" / "metrics.json").exists()


def test_an_unreadable_checkpoint_is_permission_denied(
    trained, tmp_path, monkeypatch, capsys
) -> None:
    """Item 6: chmod 000 was "not a PyTorch checkpoint ... damaged", 65 (``is_zipfile`` swallows
    the error); now "permission denied", 64. Root reads any file, so the denial is simulated
    there."""
    path = tmp_path / "locked.ckpt"
    path.write_bytes(trained.read_bytes())
    path.chmod(0o000)
    real_open = open

    def denying_open(file, *a, **k):
        if Path(file) == path:
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *a, **k)

    monkeypatch.setattr(checkpoint_io, "open", denying_open, raising=False)
    try:
        for app, prog in ((train_app, "drope-train"), (eval_app, "drope-eval")):
            code, err = _run(
                app, [f"ckpt_path={path}", f"hydra.run.dir={tmp_path}/h"], monkeypatch, capsys
            )
            _one_line(err, prog)
            assert code == EXIT_USAGE and f"ckpt_path={path}: permission denied" in err
    finally:
        path.chmod(0o644)


def test_init_from_another_config_is_usage_as_ckpt_path_is(
    trained, tiny_root, tmp_path, monkeypatch, capsys
) -> None:
    """Item 8: ``init_from=`` a checkpoint of another width was 65, ``ckpt_path=`` 64."""
    code, err = _train(
        ["trainer.max_steps=2", f"init_from={trained}", "model.net.dim=32"],
        monkeypatch,
        capsys,
        tiny_root,
        tmp_path,
    )
    _one_line(err, "drope-train")
    assert code == EXIT_USAGE and f"init_from={trained}" in err and "do not fit" in err


def test_resume_with_max_steps_below_the_checkpoint_is_refused(
    trained, tiny_root, tmp_path, monkeypatch, capsys
) -> None:
    """Item 9: exited 0 without training or a word; now one line naming the key, 64."""
    code, err = _train(
        ["trainer.max_steps=2", f"ckpt_path={trained}"], monkeypatch, capsys, tiny_root, tmp_path
    )
    _one_line(err, "drope-train")
    assert code == EXIT_USAGE
    assert "trainer.max_steps=2 is below the step of" in err and "(3)" in err
    assert not (tmp_path / "ck").exists()
