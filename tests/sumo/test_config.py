"""Config validation and the SUMO-missing message (no SUMO run needed)."""

from __future__ import annotations

from pathlib import Path

import pytest

from drope_traj.sumo import tools
from drope_traj.sumo.config import ConfigError
from tests.factories import tiny_generate_config


def test_default_config_composes(tmp_path: Path) -> None:
    cfg = tiny_generate_config(tmp_path, ["num_scenes=384", "scenes_per_shard=128"])
    assert cfg.split_counts() == {"train": 256, "val": 64, "test": 64}


def test_explicit_split_counts_win(tmp_path: Path) -> None:
    cfg = tiny_generate_config(
        tmp_path,
        ["splits.train.num_scenes=1500", "splits.val.num_scenes=64", "splits.test.num_scenes=64"],
    )
    assert cfg.split_counts() == {"train": 1500, "val": 64, "test": 64}


def test_num_scenes_is_shared_by_fraction(tmp_path: Path) -> None:
    cfg = tiny_generate_config(tmp_path, ["num_scenes=8"])
    counts = cfg.split_counts()
    assert sum(counts.values()) == 8 and counts["train"] >= counts["val"] >= 1


def test_unknown_family_names_key_and_allowed_values(tmp_path: Path) -> None:
    with pytest.raises(Exception) as err:
        tiny_generate_config(
            tmp_path, ["network.families=[grid,hexagon]", "network.family_weights=[1,1]"]
        )
    text = str(err.value) + str(err.value.__cause__)
    assert "network.families" in text and "hexagon" in text
    assert "grid" in text and "spider" in text and "random" in text


@pytest.mark.parametrize(
    "override, key",
    [
        ("demand.car_density=[100,900]", "demand.car_density"),
        ("demand.pedestrian_ratio=[-1,0.5]", "demand.pedestrian_ratio"),
        ("scenes.window_stride_s=2.0", "scenes.window_stride_s"),
        ("scenes.max_tracks_to_predict=9", "scenes.max_tracks_to_predict"),
    ],
)
def test_impossible_values_name_the_key(tmp_path: Path, override: str, key: str) -> None:
    with pytest.raises(Exception) as err:
        tiny_generate_config(tmp_path, [override])
    cause = err.value if isinstance(err.value, ConfigError) else err.value.__cause__
    assert isinstance(cause, ConfigError) and key in str(cause)


def test_missing_sumo_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SUMO_HOME", raising=False)
    tools.sumo_home.cache_clear()

    def missing(name: str):
        raise tools.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(tools.metadata, "distribution", missing)
    try:
        with pytest.raises(tools.SumoNotFoundError, match="pip install eclipse-sumo sumolib"):
            tools.check_sumo()
    finally:
        tools.sumo_home.cache_clear()
