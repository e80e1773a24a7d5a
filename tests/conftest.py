"""Generic fixtures shared by every test folder: one intra-op thread, composed Hydra configs.

Area-specific helpers live in each folder's own ``conftest.py``.
"""

from __future__ import annotations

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
from drope_traj.kinematics import ActionSpace

#: The kinematic model as an unbounded 10 Hz integrator (one 0.1 s sub-step per control), which
#: turns random controls into the synthetic logs of the tests: ``LOG_10HZ.integrate(s0, a, w)``.
LOG_10HZ = ActionSpace(accel_bins=(0.0,), yaw_rate_bins=(0.0,), dt=0.1, substeps=1)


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
