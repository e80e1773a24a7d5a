"""Fixtures for the SUMO generator tests: a tiny dataset, generated once per test session.

Under pytest-xdist every worker asks for the same dataset; a file lock in the session's shared
temporary root makes the first worker build it and the others reuse it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from filelock import FileLock
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from drope_traj.core.paths import CONF_DIR
from drope_traj.sumo.config import GenerateConfig, build_config
from drope_traj.sumo.generator import generate_dataset

#: Small nets, short warm-up, few scenes: the whole dataset takes a few seconds per shard.
TINY = [
    "num_scenes=6",
    "scenes_per_shard=4",
    "seed=7",
    "workers=2",
    "network.families=[grid,spider]",
    "network.family_weights=[0.6,0.4]",
    "network.grid_junctions=[3,4]",
    "network.grid_attach_m=[0,0]",
    "network.spider_arms=[4,5]",
    "network.spider_circles=[2,2]",
    "network.max_car_lane_km=12",
    "scenes.warmup_s=100",
    "scenes.max_sdcs_per_window=3",
]


def tiny_config(output_dir: Path, overrides: list[str] | None = None) -> GenerateConfig:
    """The tiny test config composed from the real ``conf/generate.yaml``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("generate", overrides=[*TINY, f"output_dir={output_dir}", *(overrides or [])])
    GlobalHydra.instance().clear()
    return build_config(cfg)


@pytest.fixture(scope="session")
def shared_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder shared by all xdist workers of this session."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if root.name.startswith("popen-gw") else root


def _generated(shared_root: Path, name: str) -> Path:
    out = shared_root / name
    with FileLock(str(out) + ".lock"):
        if not (out / "manifest.json").exists() or not _complete(out):
            generate_dataset(tiny_config(out), progress=False)
    return out


def _complete(out: Path) -> bool:
    return json.loads((out / "manifest.json").read_text()).get("complete", False)


@pytest.fixture(scope="session")
def tiny_dataset(shared_root: Path) -> Path:
    """Output folder of the tiny dataset (made once per session)."""
    return _generated(shared_root, "sumo-tiny-a")


@pytest.fixture(scope="session")
def tiny_dataset_again(shared_root: Path) -> Path:
    """The same config generated a second time into another folder."""
    return _generated(shared_root, "sumo-tiny-b")


@pytest.fixture(scope="session")
def tiny_config_factory() -> Callable[..., GenerateConfig]:
    return tiny_config
