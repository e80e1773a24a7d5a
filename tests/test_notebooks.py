"""The notebooks run end to end on tiny inputs made here (nbclient executes every cell).

Inputs: three SUMO-generated scenes (``drope-generate``), a fabricated checkpoint in the layout
of a ``drope-train`` run, and a fabricated multirun folder (``tests/analysis/fake_sweep.py``). The
notebooks' first cell reads ``DROPE_NB_*`` environment variables, which the kernel inherits.
The real WOMD scenario is drawn beside the generated ones when ``<repo>/../shared/womd`` exists.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import hydra
import nbformat
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from nbclient import NotebookClient
from omegaconf import OmegaConf, open_dict

from drope_traj.core.paths import CONF_DIR, PROJECT_ROOT
from tests.analysis.fake_sweep import write_fake_sweep

NOTEBOOKS = PROJECT_ROOT / "notebooks"
WOMD = PROJECT_ROOT.parent / "shared" / "womd" / "motion_data_one_scenario.tfrecord"


def execute(
    name: str, env: dict[str, str], monkeypatch: pytest.MonkeyPatch
) -> nbformat.NotebookNode:
    """Run ``notebooks/<name>`` in a fresh kernel with ``env`` set; return the executed notebook."""
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    book = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(
        book, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    ).execute()
    return book


def text_output(book: nbformat.NotebookNode) -> str:
    return "\n".join(
        o.get("text", "") for c in book.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )


def images(book: nbformat.NotebookNode) -> int:
    return sum(
        "image/png" in o.get("data", {})
        for c in book.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    )


def test_notebooks_are_stored_without_outputs() -> None:
    for path in sorted(NOTEBOOKS.glob("*.ipynb")):
        book = nbformat.read(path, as_version=4)
        assert "parameters" in book.cells[1].metadata.get("tags", []), path.name
        for cell in book.cells:
            if cell.cell_type == "code":
                assert not cell.outputs and cell.execution_count is None, path.name


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("generated")
    cmd = [
        sys.executable,
        "-m",
        "drope_traj.apps.generate",
        f"output_dir={out}",
        "num_scenes=3",
        "seed=11",
        "workers=1",
        f"hydra.run.dir={out / '.hydra-run'}",
    ]
    proc = subprocess.run(cmd, cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


@pytest.mark.slow
@pytest.mark.sumo
def test_01_data_draws_and_counts_generated_scenes(
    generated: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    book = execute(
        "01_data.ipynb",
        {
            "DROPE_NB_GENERATED": str(generated / "*" / "*.tfrecord*"),
            "DROPE_NB_WOMD": str(WOMD),
            "DROPE_NB_NUM_DRAWN": "1",
        },
        monkeypatch,
    )
    out = text_output(book)
    assert "3 generated scenes" in out and "agents per scene median" in out
    assert ("1 real WOMD scene(s) (found)" in out) == WOMD.exists()
    assert images(book) == 2


def fake_checkpoint(root: Path, variant: str) -> Path:
    """A run folder as ``drope-train`` leaves it: its config and a Lightning-style state dict."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                f"model/net/attention={variant}",
                "model.net.dim=32",
                "model.net.num_layers=1",
            ],
            return_hydra_config=True,
        )
    GlobalHydra.instance().clear()
    run = root / "runs" / "r0"
    (run / ".hydra").mkdir(parents=True)
    (run / "checkpoints").mkdir()
    with open_dict(cfg):
        hydra_node = cfg.pop("hydra")
    OmegaConf.save(cfg, run / ".hydra" / "config.yaml")
    OmegaConf.save(
        OmegaConf.create({"hydra": {"runtime": {"choices": dict(hydra_node.runtime.choices)}}}),
        run / ".hydra" / "hydra.yaml",
    )
    net = hydra.utils.instantiate(cfg.model.net)
    torch.save(
        {"state_dict": {f"net.{k}": v for k, v in net.state_dict().items()}},
        run / "checkpoints" / "last.ckpt",
    )
    return root


@pytest.mark.slow
@pytest.mark.sumo
def test_02_rollouts_per_variant_from_checkpoint_or_fresh(
    generated: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ckpts = fake_checkpoint(tmp_path / "logs", "head_by_head")
    book = execute(
        "02_rollouts.ipynb",
        {
            "DROPE_NB_SCENARIOS": str(generated / "train" / "*.tfrecord*"),
            "DROPE_NB_VARIANTS": "head_by_head,rpe",
            "DROPE_NB_NUM_ROLLOUTS": "4",
            "DROPE_NB_CHECKPOINTS": str(ckpts),
            "DROPE_NB_DIM": "32",
            "DROPE_NB_NUM_LAYERS": "1",
            "DROPE_NB_MAX_MAP_TOKENS": "64",
        },
        monkeypatch,
    )
    out = text_output(book)
    assert "head_by_head" in out and "checkpoint" in out.split("head_by_head", 1)[1].splitlines()[0]
    assert "freshly initialised (dim 32, 1 layers; no checkpoint)" in out
    assert images(book) == 2
    table = out.rsplit("const. vel.", 1)[1].split()
    assert table[0] == "head_by_head" and float(table[1]) > 0 and table[3] == "rpe"


@pytest.mark.slow
def test_03_sweeps_tables_and_curves_from_a_multirun(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sweep = write_fake_sweep(
        tmp_path / "logs" / "paper_ablation" / "multiruns" / "2026-01-01_00-00-00",
        ["rpe", "head_by_head"],
        [0, 1],
        wandb_runs=(3,),
    )
    from tests.analysis.test_table2 import _job

    runs = tmp_path / "table2"
    _job(runs, "head_by_head_s0", "head_by_head", 0, {}, frame_shift=-0.01)
    _job(runs, "scene_centric_s0", "scene_centric", 0, {"metametric": 0.6}, frame_shift=-0.1)
    book = execute(
        "03_sweeps.ipynb",
        {"DROPE_NB_LOG_ROOT": str(tmp_path / "logs"), "DROPE_NB_TABLE2": str(runs)},
        monkeypatch,
    )
    out = text_output(book)
    assert (
        "4 jobs in" in out and "table from the test split" in out and "W&B offline runs: 1" in out
    )
    markdown = [
        o["data"]["text/markdown"]
        for c in book.cells
        if c.cell_type == "code"
        for o in c.outputs
        if "text/markdown" in o.get("data", {})
    ]
    assert markdown and "| `rpe` | 0,1 |" in markdown[0]
    assert any("`scene_centric`" in m and "Frame test" in m for m in markdown[1:])
    assert images(book) == 3
    assert str(sweep) in out
