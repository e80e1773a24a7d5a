"""SUMO-generated traffic scenes written as WOMD ``Scenario`` TFRecords (the embedded dataset).

Pipeline per shard (one simulation each): :mod:`.network` (netgenerate + randomisation +
netconvert) -> :mod:`.demand` (vehicle types, randomTrips) -> :mod:`.simulate` (sumo CLI, FCD
and signal switches) -> :mod:`.roadmap` (map features, cropped per scene) -> :mod:`.scenes`
(windows -> :class:`~drope_traj.womd.arrays.ScenarioArrays`) -> :mod:`.generator` (parallel
shards, manifest, resume). Settings live in :mod:`.config`; the app is ``drope-generate``.
"""
