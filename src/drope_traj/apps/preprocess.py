"""``drope-preprocess``: scenario TFRecords -> model-ready scene shards (Hydra app).

Thin app: compose ``conf/preprocess.yaml``, instantiate the action space and scene settings,
call :func:`drope_traj.data.writing.preprocess` (or only rebuild the manifest with
``stage=manifest``). Examples::

    drope-preprocess input='data/generated/train/*.tfrecord*' output_dir=data/processed/train
    drope-preprocess -m hydra/launcher=submitit_slurm num_jobs=50 'job_index=range(0,50)' \\
        input=... output_dir=...

See ``conf/preprocess.yaml`` for every option and ``drope_traj.data.writing`` for the format.

Exit codes: 0 done; 64 usage error (a bad key, override or path); 65 (``EX_DATAERR``) a data error,
e.g. the input holds records but not one became a scene (one line on stderr counts the reasons;
the manifest lists every skipped record); 74 I/O error (disk full). See ``drope_traj.core.errors``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from drope_traj.apps.runtime import hydra_app
from drope_traj.core.errors import EXIT_DATA, UsageError
from drope_traj.data.writing import NoScenesError, build_manifest, preprocess

log = logging.getLogger(__name__)


def run(cfg: DictConfig) -> dict:
    """Preprocess (or re-index) what ``cfg`` names; returns the manifest."""
    space = hydra.utils.instantiate(cfg.action_space)
    scene = hydra.utils.instantiate(cfg.scene)
    if cfg.stage == "manifest":
        manifest = build_manifest(Path(cfg.output_dir), space, scene, cfg.scenes_per_shard)
    elif cfg.stage == "all":
        inputs = OmegaConf.to_container(cfg.input) if OmegaConf.is_list(cfg.input) else cfg.input
        manifest = preprocess(
            inputs,
            cfg.output_dir,
            space,
            scene,
            scenes_per_shard=cfg.scenes_per_shard,
            num_workers=cfg.num_workers,
            num_jobs=cfg.num_jobs,
            job_index=cfg.job_index,
            overwrite=cfg.overwrite,
        )
    else:
        raise UsageError(f"stage must be 'all' or 'manifest', got {cfg.stage!r}")
    print(
        f"{cfg.output_dir}: {manifest['num_scenes']} scenes in {manifest['num_shards']} shards, "
        f"{manifest['num_skipped']} skipped (config {manifest['config_hash']})"
    )
    return manifest


@hydra_app("preprocess", "drope-preprocess")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except NoScenesError as exc:
        raise NoScenesError(f"{cfg.output_dir}: {exc}") from None


#: Exit code when a non-empty input yields no scene (sysexits' EX_DATAERR).
EXIT_NO_SCENES = EXIT_DATA


if __name__ == "__main__":
    main()
