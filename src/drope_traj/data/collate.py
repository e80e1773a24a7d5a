"""Pad a list of scenes (``scene.SCENE_FIELDS`` numpy dicts) into one ``SceneBatch``.

Shapes after collation (B scenes, A = most agents in the batch, M = most map tokens, T = 19,
P = points per token): see ``SceneBatch``. Padding: masks/validity ``False``, ``action`` and
``prev_action`` ``-1``, everything else ``0``. Integer fields widen to int64, floats stay
float32 except ``origin`` (float64). The variable-sized ``log_*`` members (evaluation payload),
when decoded, become one ``ScenarioArrays`` per scene in ``SceneBatch.scenarios`` (not padded).
"""

from __future__ import annotations

import numpy as np
import torch

from drope_traj.data.batch import SceneBatch
from drope_traj.data.scene import scenario_from_log

_AGENT_FIELDS = (
    "agent_id",
    "agent_type",
    "agent_size",
    "agent_pos",
    "agent_heading",
    "agent_speed",
    "agent_vel_local",
    "agent_log_pos",
    "agent_log_heading",
    "agent_log_speed",
    "agent_valid",
    "action",
    "prev_action",
    "agent_sim_mask",
    "agent_eval_mask",
    "agent_z",
)
_MAP_FIELDS = (
    "map_points",
    "map_pos",
    "map_heading",
    "map_kind",
    "map_subtype",
    "map_light",
    "map_feature",
)
_FILL = {"action": -1, "prev_action": -1}


def _pad_stack(arrays: list[np.ndarray], length: int, fill: int) -> torch.Tensor:
    """Stack ``[n_i, ...]`` arrays into ``[B, length, ...]``, padding axis 0 with ``fill``."""
    first = arrays[0]
    dtype = first.dtype
    if np.issubdtype(dtype, np.integer):
        dtype = np.dtype(np.int64)
    out = np.full((len(arrays), length, *first.shape[1:]), fill, dtype=dtype)
    for i, a in enumerate(arrays):
        out[i, : len(a)] = a
    return torch.from_numpy(out)


def collate_scenes(scenes: list[dict[str, np.ndarray]]) -> SceneBatch:
    """Collate scenes into a padded ``SceneBatch`` (the DataLoader's ``collate_fn``)."""
    if not scenes:
        raise ValueError("collate_scenes needs at least one scene")
    num_agents = max(len(s["agent_id"]) for s in scenes)
    num_map = max(1, max(len(s["map_pos"]) for s in scenes))  # keep M >= 1 so shapes stay valid
    out: dict = {}
    for name in _AGENT_FIELDS:
        out[name] = _pad_stack([s[name] for s in scenes], num_agents, _FILL.get(name, 0))
    for name in _MAP_FIELDS:
        out[name] = _pad_stack([s[name] for s in scenes], num_map, 0)
    out["agent_mask"] = _pad_stack(
        [np.ones(len(s["agent_id"]), bool) for s in scenes], num_agents, 0
    )
    out["map_mask"] = _pad_stack([np.ones(len(s["map_pos"]), bool) for s in scenes], num_map, 0)
    out["sdc_index"] = torch.tensor([int(s["sdc_index"]) for s in scenes], dtype=torch.long)
    out["origin"] = torch.from_numpy(np.stack([s["origin"] for s in scenes]).astype(np.float64))
    out["record_index"] = torch.tensor([int(s["record_index"]) for s in scenes], dtype=torch.long)
    out["scenario_id"] = [str(s["scenario_id"]) for s in scenes]
    out["source"] = [str(s["source"]) for s in scenes]
    if all(
        "log_x" in s for s in scenes
    ):  # the evaluation payload was decoded: one scenario per scene
        out["scenarios"] = [scenario_from_log(s) for s in scenes]
    return SceneBatch(**out)
