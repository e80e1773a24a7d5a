"""``drope-generate``: make the embedded SUMO dataset (WOMD Scenario TFRecords).

A thin Hydra app: compose ``conf/generate.yaml``, build the typed config, run
:func:`drope_traj.sumo.generator.generate_dataset` and print its summary.

Example::

    drope-generate num_scenes=8 seed=11 output_dir=/tmp/tiny
    drope-generate output_dir=data/generated splits.train.num_scenes=1500 \\
        splits.val.num_scenes=64 splits.test.num_scenes=64

A user error prints one line and exits 64 (usage), 65 (data) or 74 (I/O); see
``drope_traj.core.errors``.
"""

from __future__ import annotations

import logging

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from drope_traj.apps.runtime import hydra_app
from drope_traj.sumo.config import ConfigError, GenerateConfig, SplitConfig
from drope_traj.sumo.generator import GenerateSummary, generate_dataset

log = logging.getLogger(__name__)


def _number(cfg: DictConfig, key: str, kind: type = int):
    """``cfg[key]`` as ``kind``; a ``ConfigError`` naming the key when it is not one."""
    value = OmegaConf.select(cfg, key)
    try:
        if kind is int and (isinstance(value, bool) or float(value) != int(float(value))):
            raise ValueError
        return kind(value)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{key}: expected {'an integer' if kind is int else 'a number'}, got {value!r}"
        ) from None


def build_config(cfg: DictConfig) -> GenerateConfig:
    """Typed, validated settings from the composed Hydra config."""
    splits = []
    for name, split in cfg.splits.items():
        unknown = set(split) - {"num_scenes", "fraction"}
        if unknown:
            raise ConfigError(
                f"splits.{name}: unknown keys {sorted(unknown)}; allowed are "
                "['fraction', 'num_scenes']"
            )
        count = None if split.num_scenes is None else _number(cfg, f"splits.{name}.num_scenes")
        splits.append(SplitConfig(str(name), count, _number(cfg, f"splits.{name}.fraction", float)))
    return GenerateConfig(
        output_dir=str(cfg.output_dir),
        seed=_number(cfg, "seed"),
        num_scenes=_number(cfg, "num_scenes"),
        scenes_per_shard=_number(cfg, "scenes_per_shard"),
        workers=_number(cfg, "workers"),
        splits=splits,
        network=instantiate(cfg.network, _convert_="all"),
        demand=instantiate(cfg.demand, _convert_="all"),
        scenes=instantiate(cfg.scenes, _convert_="all"),
    )


def format_summary(summary: GenerateSummary) -> str:
    """The end-of-run report printed by the CLI."""
    lines = [
        f"scenes: {summary.num_scenes} ({summary.made_scenes} made now, "
        f"{summary.skipped_shards} shards already done)",
        "objects by type: " + ", ".join(f"{k} {v}" for k, v in summary.objects_by_type.items()),
        "map features by kind: "
        + ", ".join(f"{k} {v}" for k, v in summary.map_features_by_kind.items()),
        f"windows: {summary.windows}, dropped as jammed: {summary.jammed_windows}",
        "mean vehicle speed per simulation (m/s): "
        + ", ".join(f"{v:.2f}" for v in summary.mean_speed_per_simulation),
        f"time: {summary.seconds:.1f} s, {summary.seconds_per_scene * 1000:.0f} ms per scene",
    ]
    return "\n".join(lines)


def generate(cfg: DictConfig) -> GenerateSummary:
    """Compose -> build -> run; returns the summary (the app prints it)."""
    settings = build_config(cfg)
    log.info("generating %s into %s", settings.split_counts(), settings.output_dir)
    return generate_dataset(settings)


@hydra_app("generate", "drope-generate")
def main(cfg: DictConfig) -> None:
    """Console entry point ``drope-generate``."""
    log.debug("config:\n%s", OmegaConf.to_yaml(cfg))
    print(format_summary(generate(cfg)))


if __name__ == "__main__":
    main()
