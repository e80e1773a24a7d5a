"""drope_traj.data: scenes (2 Hz), shards, the streaming dataset and the DataModule.

Modules (import what you need; this package imports nothing heavy itself):

* ``batch``: ``SceneBatch`` (padded, model-ready; its time axis is ``drope_traj.core.layout``'s 2 Hz
  tokens).
* ``schema``: ``SCHEMA``, every shard member (dtype, shape symbols, group, finiteness),
  ``check_scene``.
* ``scene``: ``build_scene(ScenarioArrays, ActionSpace, SceneConfig, source, record_index)``,
  ``log_payload`` / ``scenario_from_log`` (the evaluation payload).
* ``shards``: tar/``.npy`` shard I/O checked against ``SCHEMA``, ``read_manifest``, ``ShardError``.
* ``writing``: ``preprocess(...)`` (what ``drope-preprocess`` runs), ``build_manifest``.
* ``collate``: ``collate_scenes(list of scenes) -> SceneBatch``.
* ``dataset``: ``SceneStream`` (rank/worker split, deterministic shuffle, exact resume).
* ``datamodule``: ``SceneDataModule`` (LightningDataModule), ``EpochLoader``.
"""
