"""``drope-generate``: make the embedded SUMO dataset (WOMD Scenario TFRecords).

A thin Hydra app: compose ``conf/generate.yaml``, build the typed config
(:func:`drope_traj.sumo.config.build_config`), run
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

from omegaconf import DictConfig, OmegaConf

from drope_traj.apps.runtime import hydra_app
from drope_traj.sumo.config import build_config
from drope_traj.sumo.generator import GenerateSummary, generate_dataset

log = logging.getLogger(__name__)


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
