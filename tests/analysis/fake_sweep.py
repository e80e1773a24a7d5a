"""A multirun folder in the layout ``drope-train -m`` leaves, written without training.

Each job gets ``.hydra/{config,hydra,overrides}.yaml`` (the fields the sweep reader uses, under
the same keys Hydra writes), a ``csv/version_0/metrics.csv`` written by Lightning's own
``CSVLogger`` and ``metrics.json`` (what the train app writes) -- except the jobs in ``csv_only``,
which have only the CSV log, so every metric source is exercised. Jobs in ``wandb_runs`` also
get an offline W&B run folder laid out as wandb 0.31 leaves it (its metrics live in the binary
``run-<id>.wandb`` log, left empty here: the reader only lists these folders).
"""

from __future__ import annotations

import json
from pathlib import Path

from lightning.pytorch.loggers import CSVLogger
from omegaconf import OmegaConf


def final_values(variant_index: int, seed: int) -> dict[str, float]:
    """Deterministic fake final metrics of one job."""
    base = 1.0 + 0.5 * variant_index + 0.01 * seed
    return {
        "test/minADE": base,
        "test/cv_minADE": 3.0,
        "test/metametric": 0.6 - 0.01 * variant_index + 0.001 * seed,
        "test/kinematic_metrics": 0.4,
        "test/interactive_metrics": 0.7,
        "test/map_based_metrics": 0.8,
        "val/minADE": base + 0.1,
    }


def write_fake_sweep(
    root: Path,
    variants: list[str],
    seeds: list[int],
    csv_only: tuple[int, ...] = (),
    wandb_runs: tuple[int, ...] = (),
) -> Path:
    """Write jobs ``root/<num>`` for every (variant, seed); those in ``csv_only`` lack
    ``metrics.json``."""
    num = 0
    for vi, variant in enumerate(variants):
        for seed in seeds:
            job = root / str(num)
            (job / ".hydra").mkdir(parents=True)
            overrides = [f"model/net/attention={variant}", f"seed={seed}"]
            OmegaConf.save(
                OmegaConf.create({"seed": seed, "task_name": "paper_ablation"}),
                job / ".hydra" / "config.yaml",
            )
            OmegaConf.save(
                OmegaConf.create(
                    {
                        "hydra": {
                            "runtime": {
                                "choices": {"model": "head_by_head", "model/net/attention": variant}
                            },
                            "overrides": {"task": overrides},
                            "job": {"num": num},
                        }
                    }
                ),
                job / ".hydra" / "hydra.yaml",
            )
            OmegaConf.save(OmegaConf.create(overrides), job / ".hydra" / "overrides.yaml")
            final = final_values(vi, seed)
            logger = CSVLogger(save_dir=str(job), name="csv", version=0)
            for step in range(0, 30, 10):
                logger.log_metrics(
                    {"train/loss": 3.0 / (1 + step / 10) + vi, "epoch": 0}, step=step
                )
            logger.log_metrics(final, step=29)
            logger.save()
            if num not in csv_only:
                (job / "metrics.json").write_text(json.dumps(final))
            if num in wandb_runs:
                offline = job / "wandb" / f"offline-run-20260101_000000-{num:08d}"
                (offline / "files").mkdir(parents=True)
                (offline / f"run-{num:08d}.wandb").write_bytes(b"")
            num += 1
    return root
