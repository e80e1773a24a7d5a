"""The eval app on a tiny run's checkpoint: realism between constant velocity and the log, the
reference cache, and shards alone scoring as the raw TFRecords do."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from drope_traj.apps.eval import evaluate
from drope_traj.apps.train import train
from tests.factories import make_split
from tests.tiny_run import tiny, tiny_space, two_steps_with_last_checkpoint


def test_eval_places_realism_between_constant_velocity_and_the_log(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """drope-eval with a realism metric reports the references on the same scenes, the gap closed
    between them, both minADEs, and caches the references' per-scenario scores."""
    cfg = compose_cfg("train", two_steps_with_last_checkpoint(data_root, tmp_path / "ckpt"))
    train(cfg)
    cache = tmp_path / "reference.json"
    realism = [
        "model.realism={_target_:drope_traj.metrics.SimAgentsRealism,num_rollouts:2}",
        f"model.reference_cache={cache}",
    ]
    ecfg = compose_cfg(
        "eval",
        [
            *tiny(data_root),
            *realism,
            f"ckpt_path={tmp_path / 'ckpt' / 'last.ckpt'}",
            "num_pictures=0",
            "gif=false",
        ],
    )
    m = evaluate(ecfg)
    for key in (
        "metametric",
        "simulated_collision_rate",
        "simulated_offroad_rate",
        "kinematic_metrics",
    ):
        model, cv, logged = m[f"test/{key}"], m[f"test/cv/{key}"], m[f"test/log/{key}"]
        if abs(logged - cv) > 1e-9:
            assert m[f"test/gap_closed/{key}"] == pytest.approx((model - cv) / (logged - cv))
    assert m["test/log/min_average_displacement_error"] == pytest.approx(0.0, abs=1e-4)
    assert m["test/wosac_minADE"] == m["test/min_average_displacement_error"] > 0
    assert m["test/agent_minADE"] > 0 and m["test/cv_agent_minADE"] > 0
    assert m["test/log/metametric"] > m["test/cv/metametric"]
    table = (Path(ecfg.paths.output_dir) / "metrics.md").read_text()
    assert "const. velocity" in table and "gap closed" in table
    with open(Path(ecfg.paths.output_dir) / "per_scenario.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and len({r["scenario_id"] for r in rows}) == 4  # 4 test scenes
    for key in (
        "metametric",
        "cv_metametric",
        "log_metametric",
        "kinematic_metrics",
        "min_average_displacement_error",
    ):
        mean = sum(float(r[key]) for r in rows) / len(rows)
        assert mean == pytest.approx(m[f"test/{key.replace('_metametric', '/metametric')}"])
    stored = json.loads(cache.read_text())["scores"]
    assert len(stored) == 2 * 4 and {k.split("|")[0][:3] for k in stored} == {
        "cv-",
        "log",
    }  # 4 test scenes

    # A second evaluation reads the references from the cache (poisoned here to prove it).
    poisoned = {k: [0.5] * len(v) for k, v in stored.items()}
    cache.write_text(json.dumps({"scores": poisoned}))
    again = evaluate(
        compose_cfg(
            "eval",
            [
                *tiny(data_root),
                *realism,
                f"ckpt_path={tmp_path / 'ckpt' / 'last.ckpt'}",
                "num_pictures=0",
                "gif=false",
                f"hydra.run.dir={tmp_path / 'again'}",
            ],
        )
    )
    assert again["test/cv/metametric"] == pytest.approx(0.5) and again[
        "test/log/metametric"
    ] == pytest.approx(0.5)
    assert again["test/metametric"] == pytest.approx(m["test/metametric"])


def test_eval_from_shards_alone_scores_as_the_raw_tfrecords_do(
    compose_cfg, data_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Preprocess, move the shard folder, delete the raw TFRecord: drope-eval still scores, and
    every realism number (model, constant velocity, log) equals the metric computed on the raw
    scenarios."""

    import drope_traj.model.evaluation as evaluation
    from drope_traj.metrics import SimAgentsRealism
    from drope_traj.womd import iter_records_with_offsets, protos, scenario_to_arrays
    from drope_traj.womd.rollouts import logged_rollouts

    split = make_split(tmp_path / "made", "test", 4, tiny_space())
    raw = tmp_path / "made" / "test_raw" / "test.tfrecord"
    scenarios = [
        scenario_to_arrays(protos.Scenario.FromString(p))
        for _, _, p in iter_records_with_offsets(raw)
    ]
    moved = tmp_path / "elsewhere" / "test"
    shutil.move(str(split), moved)
    shutil.rmtree(raw.parent)
    assert not raw.exists() and not split.exists()

    cfg = compose_cfg("train", two_steps_with_last_checkpoint(data_root, tmp_path / "ckpt"))
    train(cfg)
    calls: list = []  # to_scenario_rollouts per batch: model, then constant velocity

    def recording(*args, **kwargs):
        calls.append(out := convert(*args, **kwargs))
        return out

    convert = evaluation.to_scenario_rollouts
    monkeypatch.setattr(evaluation, "to_scenario_rollouts", recording)
    realism = [
        "model.realism={_target_:drope_traj.metrics.SimAgentsRealism,num_rollouts:2}",
        f"model.reference_cache={tmp_path / 'reference.json'}",
    ]
    submission = (
        "submission={_target_:drope_traj.womd.submission.SubmissionMetadata,account_name:a@b.c,"
        "unique_method_name:t,authors:[a],affiliation:x,uses_lidar_data:false,uses_camera_data:false,"
        "uses_public_model_pretraining:false,num_model_parameters:1K,"
        "acknowledge_complies_with_closed_loop_requirement:true}"
    )
    ecfg = compose_cfg(
        "eval",
        [
            *tiny(data_root),
            f"data.test_dir={moved}",
            *realism,
            submission,
            f"ckpt_path={tmp_path / 'ckpt' / 'last.ckpt'}",
            "num_pictures=0",
            "gif=false",
        ],
    )
    m = evaluate(ecfg)
    assert len(calls) == 2 * 2  # 2 test batches of 2 scenes
    assert (
        Path(ecfg.paths.output_dir) / "submission" / "submission.tar.gz"
    ).is_file()  # validated against the logs

    by_id = {sc.scenario_id: sc for sc in scenarios}
    refs = {name: SimAgentsRealism(num_rollouts=2) for name in ("", "cv/", "log/")}
    for i, rollouts in enumerate(calls):
        logged = [by_id[r.scenario_id] for r in rollouts]
        if i % 2 == 0:
            refs[""].update(logged, rollouts)
            refs["log/"].update(logged, [logged_rollouts(sc, 2) for sc in logged])
        else:
            refs["cv/"].update(logged, [r.repeat(2) for r in rollouts])
    for prefix, ref in refs.items():
        expected = {k: float(v) for k, v in ref.compute().items()}
        assert int(ref.num_scenarios) == 4
        for key, value in expected.items():
            assert m[f"test/{prefix}{key}"] == pytest.approx(value, rel=1e-6, abs=1e-7), (
                f"{prefix}{key}"
            )
    assert m["test/metametric"] > 0
