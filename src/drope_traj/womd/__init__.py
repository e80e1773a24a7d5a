"""WOMD file layer without TensorFlow: TFRecord framing, private-pool protos, numpy conversion.

Public API::

    from drope_traj.womd import (
        TFRecordError, ReadStats, TFRecordWriter, iter_records, iter_records_with_offsets,
        write_records, scenario_to_arrays, arrays_to_scenario, load_scenarios,
        read_scenario_protos, ScenarioArrays, protos,
    )

Message classes live in :mod:`drope_traj.womd.protos` (``protos.Scenario``,
``protos.SimAgentsChallengeSubmission``, ...).
"""

from drope_traj.womd import protos
from drope_traj.womd.arrays import MapKind, ObjectType, ScenarioArrays, SignalState
from drope_traj.womd.convert import (
    LocatedScenario,
    arrays_to_scenario,
    expand_paths,
    iter_located_scenarios,
    load_scenarios,
    read_scenario_protos,
    scenario_to_arrays,
)
from drope_traj.womd.tfrecord import (
    ReadStats,
    TFRecordError,
    TFRecordWriter,
    iter_records,
    iter_records_with_offsets,
    write_records,
)

__all__ = [
    "LocatedScenario",
    "MapKind",
    "ObjectType",
    "ReadStats",
    "ScenarioArrays",
    "SignalState",
    "TFRecordError",
    "TFRecordWriter",
    "arrays_to_scenario",
    "expand_paths",
    "iter_located_scenarios",
    "iter_records",
    "iter_records_with_offsets",
    "load_scenarios",
    "protos",
    "read_scenario_protos",
    "scenario_to_arrays",
    "write_records",
]
