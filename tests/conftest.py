"""Fixtures shared by more than one test folder: one intra-op thread, composed Hydra configs, the
synthetic scenarios and batches, the real WOMD sample, the tiny SUMO dataset and tiny shards.

The conftests only declare fixtures; what they build comes from ``tests/factories.py`` (scenarios,
batches, shards, networks) and ``tests/tiny_run.py`` (the tiny app runs). Fixtures of one folder
live in that folder's ``conftest.py``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from drope_traj.apps.config import register as register_config
from drope_traj.core.paths import CONF_DIR
from drope_traj.data.batch import SceneBatch
from drope_traj.kinematics import ActionSpace
from drope_traj.womd.arrays import ScenarioArrays
from drope_traj.womd.rollouts import ScenarioRolloutArrays
from tests.factories import (
    OFFICIAL_FILE,
    SCENARIO_FILE,
    SHARED_WOMD,
    SUBMISSION_FILE,
    make_arrays,
    make_rollouts,
    road_scenario,
    synthetic_batch,
    tiny_action_space,
    tiny_sumo_dataset,
)
from tests.tiny_run import make_tiny_data, tiny_space


def pytest_configure(config: pytest.Config) -> None:
    register_config()  # the schemas and resolvers every composed config names
    # Tests run on tiny tensors, often two xdist workers on two cores: one intra-op thread per
    # worker avoids oversubscription (measured ~10x faster rollouts than the default here).
    torch.set_num_threads(1)


@pytest.fixture
def compose_cfg(tmp_path: Path) -> Iterator[Callable[..., DictConfig]]:
    """Compose ``conf/<config_name>.yaml`` with overrides, outputs redirected into ``tmp_path``.

    The returned config carries the ``hydra`` node (``return_hydra_config=True``) so that
    ``${hydra:...}`` interpolations resolve once ``HydraConfig`` is set from it.
    """
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):

        def _compose(config_name: str = "train", overrides: list[str] | None = None) -> DictConfig:
            cfg = compose(config_name, overrides=list(overrides or []), return_hydra_config=True)
            with open_dict(cfg):
                cfg.paths.output_dir = str(tmp_path / "output")
                cfg.paths.log_dir = str(tmp_path / "logs")
                cfg.hydra.runtime.output_dir = str(tmp_path / "output")
                cfg.hydra.job.num = 0
            HydraConfig.instance().set_config(cfg)
            return cfg

        yield _compose
    GlobalHydra.instance().clear()


# ------------------------------------------------------------------------------------------------
# Synthetic scenes (tests/factories.py)
# ------------------------------------------------------------------------------------------------


@pytest.fixture
def synthetic() -> tuple[ScenarioArrays, ScenarioRolloutArrays]:
    """The straight two-lane road and noisy rollouts of its log."""
    scenario = road_scenario()
    return scenario, make_rollouts(scenario)


@pytest.fixture
def space() -> ActionSpace:
    return tiny_action_space()


@pytest.fixture
def batch(space: ActionSpace) -> SceneBatch:
    return synthetic_batch(space)


@pytest.fixture()
def synthetic_file(tmp_path: Path) -> Path:
    """A TFRecord file with three synthetic scenarios written by our own writer."""
    from drope_traj.womd import TFRecordWriter, arrays_to_scenario

    path = tmp_path / "synthetic.tfrecord"
    with TFRecordWriter(path) as writer:
        for seed in range(3):
            arrays = make_arrays(seed, num_objects=5, num_steps=91, scenario_id=f"syn{seed}")
            writer.write(arrays_to_scenario(arrays).SerializeToString())
    return path


# ------------------------------------------------------------------------------------------------
# The real WOMD sample (skipped when absent)
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def scenario_path() -> Path:
    """Path of the real one-scenario TFRecord (skips the test when it is not available)."""
    if not SCENARIO_FILE.is_file():
        pytest.skip(f"real WOMD sample not found at {SCENARIO_FILE}")
    return SCENARIO_FILE


@pytest.fixture(scope="session")
def scenario_record(scenario_path: Path) -> bytes:
    """The raw payload bytes of the real scenario's single record."""
    data = scenario_path.read_bytes()
    return data[12:-4]


@pytest.fixture(scope="session")
def submission_path() -> Path:
    if not SUBMISSION_FILE.is_file():
        pytest.skip(f"real submission sample not found at {SUBMISSION_FILE}")
    return SUBMISSION_FILE


@pytest.fixture(scope="session")
def womd_pair() -> tuple[Path, Path, dict]:
    """``(scenario tfrecord, submission binproto, official 2025 metrics)``; skips if absent."""
    if not (SCENARIO_FILE.is_file() and SUBMISSION_FILE.is_file() and OFFICIAL_FILE.is_file()):
        pytest.skip(f"public WOMD pair not found under {SHARED_WOMD}")
    return SCENARIO_FILE, SUBMISSION_FILE, json.loads(OFFICIAL_FILE.read_text())


@pytest.fixture(scope="session")
def womd_arrays(womd_pair):
    """The public scenario and its submission as arrays."""
    from drope_traj.womd.convert import load_scenarios
    from drope_traj.womd.submission import read_submission

    scenario_file, submission_file, _ = womd_pair
    return next(load_scenarios(scenario_file)), next(read_submission(submission_file))


# ------------------------------------------------------------------------------------------------
# The tiny SUMO dataset, generated once per test session
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def shared_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder shared by all xdist workers of this session."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if root.name.startswith("popen-gw") else root


@pytest.fixture(scope="session")
def tiny_dataset(shared_root: Path) -> Path:
    """Output folder of the tiny dataset (made once per session)."""
    return tiny_sumo_dataset(shared_root / "sumo-tiny-a")


# ------------------------------------------------------------------------------------------------
# Tiny shards for the app runs (tests/tiny_run.py)
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def data_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 train, 4 val and 4 test scenes labelled with the tiny action space."""
    return make_tiny_data(tmp_path_factory.mktemp("tiny_data"), tiny_space(), 12, 4, 4)
