"""Scene preprocessing: WOSAC agent sets, caps, map tokens, invariance, real WOMD."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drope_traj.core.layout import TOKEN_CURRENT_STEP, TOKEN_NUM_STEPS
from drope_traj.data.scene import SCENE_FIELDS, SceneError, build_scene, split_polyline
from drope_traj.data.schema import MODEL_MEMBERS
from drope_traj.kinematics import ActionSpace
from drope_traj.womd import load_scenarios
from drope_traj.womd.arrays import MapKind, ScenarioArrays
from tests.factories import make_scenario, small_config, small_space

POSE_FIELDS = {"agent_pos", "map_pos", "origin"}


def test_fields_shapes_and_dtypes() -> None:
    sc = make_scenario(0)
    scene = build_scene(sc, small_space(), small_config(), "file.tfrecord", 7)
    assert set(scene) == set(SCENE_FIELDS)
    for name, (dtype, shape) in SCENE_FIELDS.items():
        value = scene[name]
        assert (
            str(value.dtype).startswith("<U") if dtype == "str" else value.dtype == np.dtype(dtype)
        ), name
        assert value.ndim == (len(shape.split(",")) if shape else 0), name
    a = len(scene["agent_id"])
    assert scene["agent_pos"].shape == (a, TOKEN_NUM_STEPS, 2)
    assert scene["map_points"].shape[1:] == (5, 2)
    assert str(scene["source"]) == "file.tfrecord" and int(scene["record_index"]) == 7
    assert str(scene["scenario_id"]) == sc.scenario_id


def test_wosac_agent_sets_and_labels() -> None:
    sc = make_scenario(1, num_objects=8)
    scene = build_scene(sc, small_space(), small_config(), "f", 0)
    ids = scene["agent_id"]
    assert ids[0] == sc.object_id[sc.sdc_index] and int(scene["sdc_index"]) == 0
    sim_ids = set(sc.object_id[sc.valid[:, 10]])
    assert set(ids[scene["agent_sim_mask"]]) == sim_ids
    assert set(ids[scene["agent_eval_mask"]]) == set(sc.object_id[[0, 1, 2]])
    # The late object (valid from 10 Hz step 30) is seen only in the future: not kept.
    assert sc.object_id[-1] not in ids
    # The leaving object (valid up to 10 Hz step 59) has labels only up to its last 2 Hz step.
    gone = int(np.flatnonzero(ids == sc.object_id[-2])[0])
    assert (scene["action"][gone, :11] >= 0).all() and (scene["action"][gone, 11:] == -1).all()
    # Object a-3 misses 10 Hz step 55 = 2 Hz step 11: transitions 10->11 and 11->12 are masked.
    gap = int(np.flatnonzero(ids == sc.object_id[-3])[0])
    assert (
        scene["action"][gap, 10] == -1
        and scene["action"][gap, 11] == -1
        and scene["action"][gap, 12] >= 0
    )
    assert (scene["action"][:, -1] == -1).all()
    np.testing.assert_array_equal(scene["prev_action"][:, 1:], scene["action"][:, :-1])
    # Invalid steps hold zeros, never made-up values.
    assert (scene["agent_pos"][~scene["agent_valid"]] == 0).all()
    assert (np.abs(scene["agent_heading"]) <= np.pi).all()
    # Origin = sdc at the current step.
    np.testing.assert_allclose(scene["agent_pos"][0, TOKEN_CURRENT_STEP], 0.0, atol=1e-6)


def test_agent_cap_keeps_every_sim_agent() -> None:
    sc = make_scenario(2, num_objects=10)
    scene = build_scene(sc, small_space(), small_config(max_agents=3), "f", 0)
    num_sim = int(sc.valid[:, 10].sum())
    assert scene["agent_sim_mask"].sum() == num_sim  # all kept although the cap is 3
    assert int(scene["num_sim_over_cap"]) == num_sim - 3
    # Non-sim objects seen in the history went; the future-only one was never a candidate.
    assert int(scene["num_agents_dropped"]) == 10 - num_sim - 1
    roomy = build_scene(sc, small_space(), small_config(max_agents=64), "f", 0)
    assert len(roomy["agent_id"]) == 9 and int(roomy["num_agents_dropped"]) == 0
    assert sc.object_id[-1] not in roomy["agent_id"]


def with_object(
    sc: ScenarioArrays, x: np.ndarray, y: np.ndarray, valid: np.ndarray
) -> ScenarioArrays:
    """``sc`` plus one car with the given 10 Hz track (appended last)."""

    def add(a: np.ndarray, row) -> np.ndarray:
        return np.concatenate((a, np.asarray(row, dtype=a.dtype)[None]))

    t = sc.num_steps
    return dataclasses.replace(
        sc,
        object_id=add(sc.object_id, 9999),
        object_type=add(sc.object_type, 1),
        x=add(sc.x, x),
        y=add(sc.y, y),
        z=add(sc.z, np.zeros(t)),
        heading=add(sc.heading, np.zeros(t)),
        vx=add(sc.vx, np.full(t, 5.0)),
        vy=add(sc.vy, np.zeros(t)),
        valid=add(sc.valid, valid),
        length=add(sc.length, np.full(t, 4.5)),
        width=add(sc.width, np.full(t, 2.0)),
        height=add(sc.height, np.full(t, 1.6)),
    )


@pytest.mark.parametrize("max_agents", [7, 64])
def test_future_only_object_leaves_model_inputs_unchanged(max_agents) -> None:
    """Two scenarios that differ only in an object seen after the current step: same inputs.

    The object drives past the sdc at 1 m in the future, so a ranking over every step would put it
    first among the context agents and (with the cap binding at 7) push out one seen in history.
    """
    sc = make_scenario(6, num_objects=12)
    history_only = sc.valid.copy()
    history_only[3:9, 10:] = False  # six context agents: seen at 2 Hz steps 0 and 1 only
    sc = dataclasses.replace(sc, valid=history_only)
    valid = np.zeros(sc.num_steps, dtype=bool)
    valid[15:] = True  # first seen at 10 Hz step 15 (2 Hz step 3, after the current step 2)
    sdc_x, sdc_y = sc.x[sc.sdc_index], sc.y[sc.sdc_index]
    other = with_object(sc, sdc_x + 1.0, sdc_y, valid)
    far = with_object(sc, sdc_x + 500.0, sdc_y - 300.0, valid)
    base = build_scene(sc, small_space(), small_config(max_agents=max_agents), "f", 0)
    for variant in (other, far):
        scene = build_scene(variant, small_space(), small_config(max_agents=max_agents), "f", 0)
        assert 9999 not in scene["agent_id"]
        assert len(scene["agent_id"]) == (
            7 if max_agents == 7 else 5 + 6
        )  # 5 sim + the context kept
        for name in (*MODEL_MEMBERS, "num_agents_dropped"):
            np.testing.assert_array_equal(scene[name], base[name], err_msg=name)


def test_map_tokens_segments_lights_and_cap() -> None:
    sc = make_scenario(3)
    scene = build_scene(sc, small_space(), small_config(), "f", 0)
    kinds = scene["map_kind"]
    assert (kinds == MapKind.LANE).sum() == 3 + 1 + 1 + 1  # the 60 m lane -> 3 pieces of 20 m
    stop = kinds == MapKind.STOP_SIGN
    assert (
        stop.sum() == 1
        and scene["map_heading"][stop] == 0
        and (scene["map_points"][stop] == 0).all()
    )
    # Points in the segment frame: straight lanes along +x lie on the local x axis, centred.
    lane = np.flatnonzero(kinds == MapKind.LANE)[0]
    np.testing.assert_allclose(scene["map_points"][lane, :, 1], 0.0, atol=1e-4)
    np.testing.assert_allclose(scene["map_points"][lane, :, 0], np.linspace(-10, 10, 5), atol=1e-4)
    # The signalled lane (feature 100 = the 60 m lane) carries GO then STOP; others no light.
    lights = scene["map_light"]
    assert (lights[:3, :8] == 6).all() and (lights[:3, 8:] == 4).all() and (lights[3:] == 0).all()
    capped = build_scene(sc, small_space(), small_config(max_map_tokens=4), "f", 0)
    assert len(capped["map_pos"]) == 4 and int(capped["num_map_dropped"]) == len(kinds) - 4


def test_split_polyline_respects_length() -> None:
    t = np.linspace(0, np.pi, 200)
    arc = np.stack((30 * np.cos(t), 30 * np.sin(t)), -1)  # 94 m half circle
    mid, heading, local = split_polyline(arc, 25.0, 11)
    assert len(mid) == 4
    seg = np.linalg.norm(np.diff(local, axis=1), axis=-1).sum(-1)
    assert (seg <= 25.0 + 1e-6).all()
    np.testing.assert_allclose(local[:, 5], 0.0, atol=1e-9)  # midpoint at the origin of its frame
    mid1, heading1, local1 = split_polyline(np.array([[1.0, 2.0], [1.0, 2.0]]), 25.0, 3)
    assert len(mid1) == 1 and heading1[0] == 0 and (local1 == 0).all()


def test_translation_leaves_pose_free_features_unchanged() -> None:
    sc = make_scenario(4)
    dx, dy = 12345.678, -9876.54321
    moved = dataclasses.replace(
        sc, x=sc.x + dx, y=sc.y + dy, map_points=sc.map_points + np.array([dx, dy, 0.0])
    )
    a = build_scene(sc, small_space(), small_config(), "f", 0)
    b = build_scene(moved, small_space(), small_config(), "f", 0)
    np.testing.assert_allclose(b["origin"] - a["origin"], [dx, dy], atol=1e-9)
    for name in MODEL_MEMBERS:  # the log payload is in the scenario frame by design
        if name == "origin":
            continue
        if a[name].dtype.kind == "f":
            np.testing.assert_allclose(a[name], b[name], atol=2e-4, err_msg=name)
        else:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_bad_scenarios_raise_scene_error() -> None:
    sc = make_scenario(5)
    with pytest.raises(SceneError, match="current index"):
        build_scene(
            dataclasses.replace(sc, current_index=11), small_space(), small_config(), "f", 0
        )
    valid = sc.valid.copy()
    valid[0, 10] = False
    with pytest.raises(SceneError, match="sdc"):
        build_scene(dataclasses.replace(sc, valid=valid), small_space(), small_config(), "f", 0)


def test_real_womd_scenario_preprocesses(scenario_path) -> None:
    sc = next(load_scenarios(scenario_path))
    scene = build_scene(
        sc,
        ActionSpace.from_grid(),
        small_config(max_agents=128, max_map_tokens=1024, points_per_token=11),
        str(scenario_path),
        0,
    )
    assert str(scene["scenario_id"]) == "637f20cafde22ff8"
    assert scene["agent_sim_mask"].sum() == 50  # the real submission holds 50 objects
    assert scene["agent_eval_mask"].sum() == 1 + len(sc.tracks_to_predict)
    assert scene["agent_id"][0] == sc.object_id[sc.sdc_index]
    valid = scene["agent_valid"]
    assert (scene["action"][:, :-1][valid[:, :-1] & valid[:, 1:]] >= 0).all()
    assert (scene["action"][:, :-1][~(valid[:, :-1] & valid[:, 1:])] == -1).all()
    assert (np.abs(scene["agent_heading"]) <= np.pi).all()
    seg = np.linalg.norm(np.diff(scene["map_points"], axis=1), axis=-1).sum(-1)
    assert (seg <= 25.0 + 1e-3).all()
    assert set(np.unique(scene["map_kind"])) >= {
        MapKind.LANE,
        MapKind.ROAD_LINE,
        MapKind.ROAD_EDGE,
        MapKind.STOP_SIGN,
    }
    assert (scene["map_light"] > 0).any()


def _token_transitions(scene: dict[str, np.ndarray], space: ActionSpace) -> tuple:
    """Every labelled token whose next token continues the chain (not the current-step reset):
    its state, its label and the next token's state, as float64 tensors."""
    import torch

    state = np.concatenate(
        (scene["agent_pos"], scene["agent_heading"][..., None], scene["agent_speed"][..., None]),
        axis=-1,
    ).astype(np.float64)  # [A, T, 4]
    label = scene["action"].astype(np.int64)  # [A, T]
    chained = label >= 0
    chained[:, TOKEN_CURRENT_STEP - 1] = (
        False  # the chain restarts from the log at the current step
    )
    a, t = np.nonzero(chained)
    types = np.broadcast_to(scene["agent_type"][:, None], label.shape)[a, t].astype(np.int64)
    nxt = space.step(
        torch.from_numpy(state[a, t]), torch.from_numpy(label[a, t]), torch.from_numpy(types)
    ).numpy()
    return nxt, state[a, t + 1], a


def _assert_tokens_follow_labels(scene: dict[str, np.ndarray], space: ActionSpace) -> None:
    stepped, following, _ = _token_transitions(scene, space)
    assert len(stepped) > 0
    # float32 storage of positions up to ~100 m from the origin: ~1e-5 m
    np.testing.assert_allclose(stepped[:, :2], following[:, :2], atol=2e-4, rtol=0)
    dh = np.angle(np.exp(1j * (stepped[:, 2] - following[:, 2])))
    np.testing.assert_allclose(dh, 0.0, atol=2e-5)
    np.testing.assert_allclose(stepped[:, 3], following[:, 3], atol=2e-5)


@pytest.mark.parametrize("seed", range(4))
def test_stepping_a_token_with_its_label_gives_the_next_token(seed: int) -> None:
    """The contract rollout relies on: a training token is the state its action acts on."""
    space = small_space()
    scene = build_scene(make_scenario(seed, num_objects=10), space, small_config(), "f", 0)
    _assert_tokens_follow_labels(scene, space)
    speed = scene["agent_speed"]
    np.testing.assert_array_equal(scene["agent_vel_local"][..., 0], speed)
    assert (scene["agent_vel_local"][..., 1] == 0).all()  # no side slip, as rollout feeds it
    # The current step is the log (the reset), and the log stays in the shard for the targets.
    c = TOKEN_CURRENT_STEP
    np.testing.assert_array_equal(scene["agent_pos"][:, c], scene["agent_log_pos"][:, c])
    np.testing.assert_array_equal(scene["agent_heading"][:, c], scene["agent_log_heading"][:, c])
    valid = scene["agent_valid"]
    off = np.linalg.norm(scene["agent_pos"] - scene["agent_log_pos"], axis=-1)[valid]
    assert off.max() < 1.0  # the reconstruction tracks the log (9 x 9 bins here) ...
    assert (off > 1e-4).any()  # ... but is not the log (labels are quantised)


def test_real_womd_tokens_follow_labels(scenario_path) -> None:
    space = ActionSpace.from_grid()
    sc = next(load_scenarios(scenario_path))
    config = small_config(max_agents=128, max_map_tokens=1024, points_per_token=11)
    _assert_tokens_follow_labels(build_scene(sc, space, config, "f", 0), space)
