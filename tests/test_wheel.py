"""A regular install works outside the repository: wheel, fresh venv, apps from a temp folder.

The wheel carries ``conf/`` as ``drope_traj/conf`` (pyproject ``[tool.hatch.build.targets.wheel]``)
and :mod:`drope_traj.core.paths` picks that copy when the package does not run from a checkout. The
fresh venv gets only the wheel (``--no-deps``); its dependencies (torch, Lightning, SUMO, ...) come
from this test's own environment through a ``.pth`` line, added after the install so that pip sees
an empty venv. ``.ci/run`` runs this after the fast suite (``pytest -m slow -k wheel``).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

from drope_traj.core.paths import PROJECT_ROOT
from tests.factories import TINY_SUMO

#: Small SUMO nets and few scenes (tests/factories.py's TINY_SUMO), one shard per split.
GENERATE = [
    "seed=7",
    "workers=2",
    "scenes_per_shard=4",
    "splits.train.num_scenes=4",
    "splits.val.num_scenes=2",
    "splits.test.num_scenes=2",
    *TINY_SUMO,
]
#: The quickstart's experiment, cut to seconds.
TINY = [
    "experiment=quickstart",
    "data.eval_batch_size=2",
    "model.net.dim=32",
    "model.net.num_layers=1",
    "model.num_eval_rollouts=2",
]


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{' '.join(cmd)} exited {proc.returncode}:\n{out[-4000:]}"
    return out


@pytest.mark.slow
def test_wheel_installed_in_a_fresh_venv_runs_the_apps_from_any_folder(tmp_path: Path) -> None:
    start = time.perf_counter()
    wheels = tmp_path / "wheels"
    isolation = [] if importlib.util.find_spec("hatchling") is None else ["--no-build-isolation"]
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", *isolation, "-w", str(wheels)]
        + [str(PROJECT_ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = wheels.glob("drope_traj-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "-q"]
        + ["--no-deps", "--no-index", str(wheel)],
        check=True,
        capture_output=True,
    )
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    ours = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    (Path(site) / "_dependencies.pth").write_text("".join(f"{p}\n" for p in ours))

    work = tmp_path / "empty folder"  # cwd outside the repository, a space in its name
    work.mkdir()
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "PROJECT_ROOT", "DROPE_CONF_DIR", "HYDRA_FULL_ERROR")
    }
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    where = json.loads(
        _run(
            [
                str(python),
                "-c",
                "import json, drope_traj.core.paths as p; print(json.dumps("
                "{'file': p.__file__, 'conf': str(p.CONF_DIR), 'root': str(p.PROJECT_ROOT), "
                "'checkout': p.FROM_CHECKOUT}))",
            ],
            work,
            env,
        )  # fmt: skip
    )
    assert where["file"].startswith(str(venv)) and not where["checkout"]
    assert Path(where["conf"]) == Path(where["file"]).parents[1] / "conf"  # drope_traj/conf
    assert (Path(where["conf"]) / "callbacks" / "progress_log.yaml").is_file()
    assert Path(where["root"]) == work

    bin_ = venv / "bin"
    _run([str(bin_ / "drope-generate"), "output_dir=data/generated", *GENERATE], work, env)
    for split in ("train", "val", "test"):
        _run(
            [str(bin_ / "drope-preprocess"), f"input=data/generated/{split}/*.tfrecord*"]
            + [f"output_dir=data/processed/{split}", "num_workers=1"],
            work,
            env,
        )
    out = _run(
        [str(bin_ / "drope-train"), *TINY, "trainer.max_steps=2", "trainer.val_check_interval=2"]
        + ["callbacks.progress_log.first_after=1", "hydra.run.dir=logs/tiny/train"],
        work,
        env,
    )
    assert "train: 2/2 steps (100 %)" in out
    ckpt = work / "logs" / "tiny" / "train" / "checkpoints" / "last.ckpt"
    assert ckpt.is_file()  # paths.root_dir is the folder the apps run in
    out = _run(
        [str(bin_ / "drope-eval"), *TINY, f"ckpt_path={ckpt}", "num_pictures=1", "gif=false"]
        + ["hydra.run.dir=logs/tiny/eval"],
        work,
        env,
    )
    assert "test: 2/2 scenes (100 %)" in out
    metrics = json.loads((work / "logs" / "tiny" / "eval" / "metrics.json").read_text())
    assert 0 < metrics["test/metametric"] <= 1
    print(f"wheel -> venv -> generate/preprocess/train/eval: {time.perf_counter() - start:.0f} s")


def test_a_checkout_reads_the_repository_configs() -> None:
    """Editable installs and ``make`` runs edit ``conf/`` in place, never a packaged copy."""
    from drope_traj.core import paths

    assert paths.FROM_CHECKOUT
    assert paths.PROJECT_ROOT == Path(paths.__file__).resolve().parents[3]
    if "DROPE_CONF_DIR" not in os.environ:
        assert paths.CONF_DIR == paths.PROJECT_ROOT / "conf"
