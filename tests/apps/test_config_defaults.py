"""Issue 33 item 5: a project class built from its code defaults is the one the YAML configures.

Every node of the composed ``train`` / ``eval`` / ``preprocess`` / ``generate`` configs whose
``_target_`` is the project's own is compared key by key with the target's signature defaults. A
key the YAML sets to a literal must equal the code default, except for the few differences listed
in :data:`DOCUMENTED`, each with what the code default means.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterator

import pytest
from hydra.utils import get_object, instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf

from drope_traj.apps.config import compose
from drope_traj.kinematics import ActionSpace

#: ``<target>.<parameter>`` -> why the code default differs from the YAML on purpose.
DOCUMENTED = {
    "drope_traj.data.datamodule.SceneDataModule.eval_batch_size": (
        "None means the training batch size; the YAML spells out the same 8"
    ),
    # None: the built-in TypeDynamics of each type, which the YAML spells out
    # (test_action_space_yaml_equals_the_built_in_dynamics checks that they are equal).
    "drope_traj.kinematics.ActionSpace.from_grid.vehicle": "the built-in vehicle dynamics",
    "drope_traj.kinematics.ActionSpace.from_grid.pedestrian": "the built-in pedestrian dynamics",
    "drope_traj.kinematics.ActionSpace.from_grid.cyclist": "the built-in cyclist dynamics",
}


def project_nodes(node: object, key: str = "") -> Iterator[tuple[str, DictConfig]]:
    """``(key, node)`` of every node below ``node`` whose ``_target_`` is drope-traj's."""
    if isinstance(node, DictConfig):
        target = node.get("_target_") if "_target_" in node else None
        if isinstance(target, str) and target.startswith("drope_traj."):
            yield key, node
        for child in node:
            yield from project_nodes(node._get_node(child), f"{key}.{child}".lstrip("."))
    elif isinstance(node, ListConfig):
        for i, child in enumerate(node):
            yield from project_nodes(child, f"{key}[{i}]")


def literal(node: DictConfig, name: str) -> tuple[bool, object]:
    """``(True, value)`` for a key set to a plain value; ``(False, None)`` for an interpolation,
    a missing value or a nested config (compared on its own, or built from the run)."""
    if OmegaConf.is_missing(node, name) or OmegaConf.is_interpolation(node, name):
        return False, None
    value = node[name]
    if isinstance(value, DictConfig | ListConfig):
        return False, None
    return True, value


def mismatches(config_name: str) -> list[str]:
    found = []
    for key, node in project_nodes(compose(config_name)):
        target = get_object(node._target_)
        for name, param in inspect.signature(target).parameters.items():
            if name not in node or param.default is inspect.Parameter.empty:
                continue
            is_literal, value = literal(node, name)
            if not is_literal or f"{node._target_}.{name}" in DOCUMENTED:
                continue
            default = param.default
            same = value == default or (
                isinstance(value, float)
                and isinstance(default, float)
                and math.isclose(value, default)
            )
            if not same:
                found.append(f"{key}.{name}: YAML {value!r}, code {default!r}")
    return found


@pytest.mark.parametrize("config_name", ["train", "eval", "preprocess", "generate"])
def test_code_defaults_equal_the_yaml_defaults(config_name: str) -> None:
    assert mismatches(config_name) == []


def test_the_documented_differences_still_exist() -> None:
    """A difference that was resolved must leave the list (it would hide a future one)."""
    seen = set()
    for config_name in ("train", "eval", "preprocess"):
        for _, node in project_nodes(compose(config_name)):
            for name in node:
                seen.add(f"{node._target_}.{name}")
    assert set(DOCUMENTED) <= seen


def test_action_space_yaml_equals_the_built_in_dynamics() -> None:
    from_yaml = instantiate(compose("train").model.action_space)
    built_in = ActionSpace.from_grid()
    assert from_yaml.type_dynamics() == built_in.type_dynamics()
    assert from_yaml.num_actions == built_in.num_actions
