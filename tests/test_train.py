"""The train / eval apps end to end on tiny shards: every variant runs, sweeps, resumes, scores."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from unittest.mock import patch

import hydra
import lightning as L
import pytest
import torch
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from drope_traj.apps.eval import evaluate
from drope_traj.apps.train import label_weights_from_shards, train
from drope_traj.core.errors import UsageError
from drope_traj.core.paths import CONF_DIR, PROJECT_ROOT
from tests.model.scenarios import TINY_ACTION_SPACE, make_split, read_record

VARIANTS = ["head_by_head", "intra_head", "rpe", "rope_only", "scene_centric"]


@pytest.fixture(scope="module")
def data_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 train, 4 val and 4 test scenes labelled with the tiny action space."""
    node = OmegaConf.merge(
        OmegaConf.load(CONF_DIR / "action_space" / "default.yaml"),
        OmegaConf.from_dotlist([o.removeprefix("data.action_space.") for o in TINY_ACTION_SPACE]),
    )
    space = hydra.utils.instantiate(node)
    root = tmp_path_factory.mktemp("tiny_data")
    for split, n in (("train", 12), ("val", 4), ("test", 4)):
        make_split(root, split, n, space)
    return root


def two_steps_with_last_checkpoint(root: Path, ckpt_dir: Path) -> list[str]:
    """Overrides of a 2-step tiny run that leaves ``ckpt_dir/last.ckpt`` (and no validation)."""
    return [
        *tiny(root),
        "trainer.max_steps=2",
        "trainer.limit_val_batches=0",
        "callbacks=none",
        "+callbacks.ckpt._target_=lightning.pytorch.callbacks.ModelCheckpoint",
        f"+callbacks.ckpt.dirpath={ckpt_dir}",
        "+callbacks.ckpt.save_last=true",
    ]


def tiny(root: Path) -> list[str]:
    return [
        f"data.train_dir={root / 'train'}",
        f"data.val_dir={root / 'val'}",
        f"data.test_dir={root / 'test'}",
        "data.num_workers=0",
        "data.batch_size=2",
        "data.eval_batch_size=2",
        *TINY_ACTION_SPACE,
        "model.net.dim=32",
        "model.net.num_layers=1",
        "model.num_eval_rollouts=2",
        "model.val_rollout_batches=1",
        "logger=csv",
        "trainer=cpu",
        "extras.print_config=false",
        "trainer.log_every_n_steps=1",
    ]


@pytest.mark.parametrize("variant", VARIANTS)
def test_fast_dev_run_every_variant(compose_cfg, data_root: Path, variant: str) -> None:
    cfg = compose_cfg(
        "train",
        [*tiny(data_root), f"model={variant}", "trainer.fast_dev_run=true", "callbacks=none"],
    )
    metrics = train(cfg)
    assert math.isfinite(metrics["train/loss"]) and math.isfinite(metrics["val/agent_minADE"])
    assert "val/cv_agent_minADE" in metrics


def test_fit_writes_checkpoints_metrics_pictures_then_eval_scores_it(
    compose_cfg, data_root: Path
) -> None:
    cfg = compose_cfg("train", [*tiny(data_root), "trainer.max_epochs=1"])
    out = Path(cfg.paths.output_dir)
    metrics = train(cfg)
    assert {"val/agent_minADE", "val/cv_agent_minADE", "val/loss"} <= set(
        json.loads((out / "metrics.json").read_text())
    )
    assert metrics["val/agent_minADE"] > 0
    assert (out / "checkpoints" / "last.ckpt").is_file()
    assert list((out / "rollouts").glob("val_*.png"))
    assert (out / "csv" / "version_0" / "metrics.csv").is_file()

    ecfg = compose_cfg(
        "eval",
        [
            *tiny(data_root),
            f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}",
            "num_pictures=1",
            "gif=false",
        ],
    )
    scores = evaluate(ecfg)
    assert scores["test/agent_minADE"] > 0 and scores["test/cv_agent_minADE"] > 0
    eout = Path(ecfg.paths.output_dir)
    assert "test/cv_agent_minADE" in (eout / "metrics.md").read_text()
    assert list((eout / "rollouts").glob("test_*.png"))


def test_resume_continues_at_saved_step_with_same_data_order(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """6 batches per epoch; stop after 3, resume from the mid-epoch checkpoint, compare with a
    straight run."""
    common = [
        *tiny(data_root),
        "trainer.max_epochs=1",
        "trainer.limit_val_batches=0",
        "model.scheduler=null",
        "callbacks=none",
        "+callbacks.ckpt._target_=lightning.pytorch.callbacks.ModelCheckpoint",
        "+callbacks.ckpt.save_last=true",
        "+callbacks.ckpt.every_n_train_steps=3",
        "+callbacks.ckpt.save_top_k=-1",
        "+callbacks.record._target_=tests.model.scenarios.RecordScenarios",
    ]
    straight = tmp_path / "straight.jsonl"
    train(
        compose_cfg(
            "train",
            [
                *common,
                f"+callbacks.record.path={straight}",
                f"+callbacks.ckpt.dirpath={tmp_path / 'a'}",
            ],
        )
    )
    first = tmp_path / "first.jsonl"
    train(
        compose_cfg(
            "train",
            [
                *common,
                f"+callbacks.record.path={first}",
                "trainer.max_steps=3",
                f"+callbacks.ckpt.dirpath={tmp_path / 'b'}",
            ],
        )
    )
    resumed = tmp_path / "resumed.jsonl"
    train(
        compose_cfg(
            "train",
            [
                *common,
                f"+callbacks.record.path={resumed}",
                f"ckpt_path={tmp_path / 'b' / 'last.ckpt'}",
                f"+callbacks.ckpt.dirpath={tmp_path / 'c'}",
            ],
        )
    )
    full, head, tail = read_record(straight), read_record(first), read_record(resumed)
    assert sorted(full) == list(range(6)) and sorted(head) == [0, 1, 2]
    assert min(tail) == 3, "the resumed run must start at the saved global step"
    assert {**head, **tail} == full, "resumed run must see the remaining scenes in the same order"


def _check_sweep(sweep: Path) -> None:
    runs = sorted(p.parent for p in sweep.glob("*/metrics.json"))
    assert len(runs) == 2, list(sweep.iterdir())
    chosen = {OmegaConf.load(r / ".hydra" / "hydra.yaml").hydra.runtime.choices.model for r in runs}
    assert chosen == {"rpe", "head_by_head"}
    for run in runs:
        assert "val/agent_minADE" in json.loads((run / "metrics.json").read_text())
        assert (run / "csv" / "version_0" / "metrics.csv").is_file()


def test_two_job_multirun_in_process(
    data_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``-m model=rpe,head_by_head`` through the real ``@hydra.main`` entry (basic launcher)."""
    from hydra.core.global_hydra import GlobalHydra

    from drope_traj.apps.train import main

    sweep = tmp_path / "sweep"
    monkeypatch.setenv("PROJECT_ROOT", str(tmp_path))
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "drope-train",
            "-m",
            "model=rpe,head_by_head",
            *tiny(data_root),
            "trainer.max_epochs=1",
            "trainer.limit_train_batches=2",
            "trainer.limit_val_batches=1",
            "callbacks=none",
            f"hydra.sweep.dir={sweep}",
        ],
    )
    GlobalHydra.instance().clear()
    main()
    GlobalHydra.instance().clear()
    _check_sweep(sweep)


@pytest.mark.slow
def test_two_job_multirun_gives_two_run_dirs_with_metrics(data_root: Path, tmp_path: Path) -> None:
    """The same sweep as a user types it, in a fresh interpreter."""
    sweep = tmp_path / "sweep"
    cmd = [
        sys.executable,
        "-m",
        "drope_traj.apps.train",
        "-m",
        "model=rpe,head_by_head",
        *tiny(data_root),
        "trainer.max_epochs=1",
        "trainer.limit_train_batches=2",
        "trainer.limit_val_batches=1",
        "callbacks=none",
        f"hydra.sweep.dir={sweep}",
    ]
    env = {**os.environ, "PROJECT_ROOT": str(tmp_path)}
    proc = subprocess.run(
        cmd, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_sweep(sweep)


def test_ddp_sim_two_processes(compose_cfg, data_root: Path) -> None:
    """trainer=ddp_sim: 2 gloo processes split the shards, metrics are reduced across them."""
    cfg = compose_cfg(
        "train",
        [
            *tiny(data_root),
            "trainer=ddp_sim",
            "trainer.max_epochs=1",
            "trainer.limit_train_batches=2",
            "callbacks=none",
        ],
    )
    metrics = train(cfg)
    assert math.isfinite(metrics["val/agent_minADE"]) and math.isfinite(
        metrics["val/cv_agent_minADE"]
    )


def test_train_step_bench_times_each_variant_on_the_shards(data_root: Path, tmp_path: Path) -> None:
    from drope_traj.bench.cli import main as bench_main

    out = tmp_path / "bench"
    argv = [
        "train-step",
        "--variants",
        "head_by_head",
        "rpe",
        "--repeats",
        "1",
        "--out",
        str(out),
        "--overrides",
        *[o for o in tiny(data_root) if not o.startswith(("logger", "trainer", "extras"))],
    ]
    assert bench_main(argv) == 0
    report = json.loads((out / "train_step.json").read_text())
    assert [r["variant"] for r in report["rows"]] == ["head_by_head", "rpe"]
    assert all(
        r["step_s"] > 0 and r["batch_scenes"] == 2 and r["parameters"] > 0 for r in report["rows"]
    )
    assert "| `rpe` |" in (out / "train_step.md").read_text()
    # --batches: one step on each of the first batches, with the padding they carry
    argv = [*argv[:1], "--variants", "head_by_head", "--batches", "2", *argv[6:]]
    assert bench_main([*argv, "--name", "spread"]) == 0
    row = json.loads((out / "spread.json").read_text())["rows"][0]
    assert row["batches"] == 2 and len(row["times_s"]) == 2 and 0 < row["agent_fill"] <= 1
    assert row["scene_s"] == pytest.approx(sum(row["times_s"]) / 4)
    assert "agent slots filled" in (out / "spread.md").read_text()


def test_collision_bench_counts_model_cv_and_log_on_the_same_pairs(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    from drope_traj.bench.cli import main as bench_main

    ckpt_dir = tmp_path / "ckpt"
    train(compose_cfg("train", two_steps_with_last_checkpoint(data_root, ckpt_dir)))
    GlobalHydra.instance().clear()  # the suite composes its own config, as from the shell
    out = tmp_path / "bench"
    overrides = [o for o in tiny(data_root) if not o.startswith(("logger", "trainer", "extras"))]
    argv = ["collisions", "--ckpt", str(ckpt_dir / "last.ckpt"), "--split", "test"]
    argv += ["--batches", "2", "--rollouts", "2", "--out", str(out), "--overrides", *overrides]
    assert bench_main(argv) == 0
    report = json.loads((out / "collisions.json").read_text())
    counts = report["counts"]
    assert counts["model"]["pairs"] == counts["cv"]["pairs"] == 2 * counts["log"]["pairs"] > 0
    first = report["rows"][0]
    assert first["kind"] == "all" and 0.0 <= first["model_rate"] <= 1.0
    # the kinds split the collisions without a remainder
    for src in ("model", "cv", "log"):
        kinds = sum(r[f"{src}_rate"] for r in report["rows"][1:])
        assert kinds == pytest.approx(first[f"{src}_rate"])
    assert "| rear end |" in (out / "collisions.md").read_text()
    assert (out / "collisions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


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

    node = OmegaConf.merge(
        OmegaConf.load(CONF_DIR / "action_space" / "default.yaml"),
        OmegaConf.from_dotlist([o.removeprefix("data.action_space.") for o in TINY_ACTION_SPACE]),
    )
    split = make_split(tmp_path / "made", "test", 4, hydra.utils.instantiate(node))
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


@pytest.mark.parametrize(
    "experiment", sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))
)
def test_every_experiment_runs_with_fast_dev_run(
    compose_cfg, data_root: Path, experiment: str
) -> None:
    """Each experiment file trains and validates one batch (on the tiny data), not only composes."""
    # init_from (the closed-loop fine-tuning) names a run of this machine: start from fresh weights
    cfg = compose_cfg(
        "train",
        [
            f"experiment={experiment}",
            *tiny(data_root),
            "trainer.fast_dev_run=true",
            "logger=csv",
            "test=false",
            "init_from=null",
        ],
    )
    metrics = train(cfg)
    assert math.isfinite(metrics["train/loss"])
    if cfg.model.closed_loop is not None:
        assert math.isfinite(metrics["train/closed_loop_drift"])


def test_closed_loop_fine_tuning_starts_from_the_weights_of_a_teacher_forced_run(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    ckpt = [
        "callbacks.step_checkpoints=null",
        "logger=csv",
        "test=false",
        "trainer.val_check_interval=2",
        "trainer.limit_val_batches=1",
    ]
    first = compose_cfg(
        "train", ["experiment=converge", *tiny(data_root), "trainer.max_steps=2", *ckpt]
    )
    train(first)
    start = tmp_path / "tf.ckpt"  # both runs write into the fixture's one output folder
    shutil.copy(tmp_path / "output" / "checkpoints" / "last.ckpt", start)
    weights = torch.load(start, weights_only=True)["state_dict"]
    seen: dict = {}

    class Probe(L.Callback):
        def on_train_start(self, trainer, pl_module) -> None:
            seen.update({k: v.clone() for k, v in pl_module.state_dict().items()})

    second = compose_cfg(
        "train",
        [
            "experiment=converge_closed_loop",
            *tiny(data_root),
            "trainer.max_steps=2",
            f"init_from={start}",
            *ckpt,
        ],
    )
    with patch.object(L.Trainer, "__init__", _with_callback(Probe())):
        metrics = train(second)
    assert seen.keys() == weights.keys() and all(torch.equal(seen[k], weights[k]) for k in weights)
    assert math.isfinite(metrics["train/closed_loop_drift"])
    with pytest.raises(UsageError, match="either ckpt_path .* or init_from"):
        train(
            compose_cfg(
                "train",
                [
                    "experiment=converge_closed_loop",
                    *tiny(data_root),
                    f"init_from={start}",
                    f"ckpt_path={start}",
                ],
            )
        )
    with pytest.raises(UsageError, match="init_from=.*no such file"):
        train(
            compose_cfg(
                "train",
                [
                    "experiment=converge_closed_loop",
                    *tiny(data_root),
                    f"init_from={tmp_path / 'missing.ckpt'}",
                ],
            )
        )


def test_checkpoint_records_attention_radii_and_refuses_other_ones(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """Radii live in no weight: a checkpoint states them and eval / resume refuse a config that
    differs instead of silently computing something else."""
    ckpt_dir = tmp_path / "ck"
    radius = ["model.net.a2a_radius=40", "model.net.a2m_radius=30", "model.net.m2m_radius=null"]
    train(compose_cfg("train", [*two_steps_with_last_checkpoint(data_root, ckpt_dir), *radius]))
    last = ckpt_dir / "last.ckpt"
    saved = torch.load(last, weights_only=True)["attention_radii"]
    assert saved == {"a2a_radius": 40.0, "a2m_radius": 30.0, "m2m_radius": None}
    eval_args = [*tiny(data_root), f"ckpt_path={last}", "num_pictures=0", "gif=false"]
    with pytest.raises(UsageError, match=r"model\.net\.a2a_radius=40.0 but the config has 50\.0"):
        evaluate(compose_cfg("eval", eval_args))
    scores = evaluate(compose_cfg("eval", [*eval_args, *radius, "trainer.limit_test_batches=1"]))
    assert math.isfinite(scores["test/agent_minADE"])
    resume = [*two_steps_with_last_checkpoint(data_root, ckpt_dir), "trainer.max_steps=3"]
    with pytest.raises(UsageError, match=r"pass model\.net\.a2a_radius=40.0"):
        train(compose_cfg("train", [*resume, f"ckpt_path={last}"]))


def test_checkpoint_records_map_anchor_and_refuses_the_other_setting(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """A checkpoint trained without the map-anchor features (the paper's network, and every
    checkpoint from before they existed) is refused by the default config, naming the override."""
    ckpt_dir = tmp_path / "ck"
    without = "model.net.map_anchor=false"
    train(compose_cfg("train", [*two_steps_with_last_checkpoint(data_root, ckpt_dir), without]))
    last = ckpt_dir / "last.ckpt"
    assert torch.load(last, weights_only=True)["map_anchor"] is False
    eval_args = [*tiny(data_root), f"ckpt_path={last}", "num_pictures=0", "gif=false"]
    with pytest.raises(UsageError, match=r"pass model\.net\.map_anchor=false"):
        evaluate(compose_cfg("eval", eval_args))
    args = [*eval_args, without, "trainer.limit_test_batches=1"]
    assert math.isfinite(evaluate(compose_cfg("eval", args))["test/agent_minADE"])


def test_training_labels_must_weigh_errors_as_the_shards_labeller_did(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """Recovery relabels with its own copy of the labeller's weights: a copy that differs from
    the shards' manifest is refused before training, naming the override."""
    recovery = (
        "model.recovery={_target_: drope_traj.model.recovery.HeadingRecovery,"
        "probability: 0.25,heading_weight: 1.0}"
    )
    args = [*two_steps_with_last_checkpoint(data_root, tmp_path / "ck"), recovery]
    with pytest.raises(UsageError, match=r"pass model\.recovery\.heading_weight=10\.0"):
        train(compose_cfg("train", args))


def test_training_labels_take_the_shards_labeller_weights_when_left_out(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """The labeller's weights have one home, the preprocessing config in the manifest: recovery
    and closed-loop training that leave them out get the manifest's values."""
    root = tmp_path / "data"
    for split in ("train", "val", "test"):
        shutil.copytree(data_root / split, root / split)
    manifest_path = root / "train" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["config"]["scene"]["heading_weight"] = 1.0  # as `scene.heading_weight=1` writes it
    manifest_path.write_text(json.dumps(manifest))
    parts = [
        "model.recovery={_target_: drope_traj.model.recovery.HeadingRecovery,probability: 0.25}",
        "model.closed_loop={_target_: drope_traj.model.closed_loop.ClosedLoopTraining,top_k: 3}",
    ]
    cfg = compose_cfg("train", [*two_steps_with_last_checkpoint(root, tmp_path / "ck"), *parts])
    label_weights_from_shards(cfg, hydra.utils.instantiate(cfg.data))
    for part in ("recovery", "closed_loop"):
        built = hydra.utils.instantiate(cfg.model[part])
        assert (built.heading_weight, built.speed_weight) == (1.0, 0.01)
    cfg.model.recovery.heading_weight = 10.0  # set by hand, against the manifest
    with pytest.raises(UsageError, match=r"pass model\.recovery\.heading_weight=1\.0 or leave"):
        label_weights_from_shards(cfg, hydra.utils.instantiate(cfg.data))


@pytest.mark.parametrize("switch", ["neighbour_anchor", "lane_error"])
def test_checkpoint_records_an_anchor_switch_and_refuses_the_other_setting(
    compose_cfg, data_root: Path, tmp_path: Path, switch: str
) -> None:
    ckpt_dir = tmp_path / "ck"
    on = f"model.net.{switch}=true"
    train(compose_cfg("train", [*two_steps_with_last_checkpoint(data_root, ckpt_dir), on]))
    last = ckpt_dir / "last.ckpt"
    saved = torch.load(last, weights_only=True)
    assert saved[switch] is True and saved["map_anchor"] is True
    eval_args = [*tiny(data_root), f"ckpt_path={last}", "num_pictures=0", "gif=false"]
    with pytest.raises(UsageError, match=rf"pass model\.net\.{switch}=true"):
        evaluate(compose_cfg("eval", eval_args))
    args = [*eval_args, on, "trainer.limit_test_batches=1"]
    assert math.isfinite(evaluate(compose_cfg("eval", args))["test/agent_minADE"])


def _with_callback(callback):
    """A ``Trainer.__init__`` that appends ``callback`` to the configured ones."""
    init = L.Trainer.__init__

    def patched(self, *args, callbacks=None, **kwargs):
        init(self, *args, callbacks=[*(callbacks or []), callback], **kwargs)

    return patched


def test_ema_callback_saves_the_averaged_weights_and_eval_scores_them(
    compose_cfg, data_root: Path, tmp_path: Path
) -> None:
    """``callbacks=[...,ema]``: last.ckpt's state_dict is the moving average (what drope-eval and
    init_from load), the raw weights ride along for resuming. With decay 1 the average never moves
    from its first value, the weights after step 1, so it must equal a 1-step run's weights."""

    def run(steps: int, ckpt_dir: Path, *extra: str, ema: bool = True) -> dict:
        args = two_steps_with_last_checkpoint(data_root, ckpt_dir)
        if ema:
            args = ["callbacks=[none,ema]" if a == "callbacks=none" else a for a in args]
            args.append("callbacks.ema.decay=1.0")
        args += [f"trainer.max_steps={steps}", "model.scheduler=null", *extra]
        train(compose_cfg("train", args))
        return torch.load(ckpt_dir / "last.ckpt", weights_only=True)

    one_step = run(1, tmp_path / "one", ema=False)["state_dict"]
    averaged = run(3, tmp_path / "ema")
    assert averaged["state_dict"].keys() == one_step.keys()
    for name, value in one_step.items():
        assert torch.equal(averaged["state_dict"][name], value), name
    raw = averaged["current_model_state"]
    assert any(not torch.equal(raw[k], v) for k, v in one_step.items()), "3 steps moved nothing"

    last = tmp_path / "ema" / "last.ckpt"
    eval_args = [*tiny(data_root), f"ckpt_path={last}", "num_pictures=0", "gif=false"]
    scores = evaluate(compose_cfg("eval", [*eval_args, "trainer.limit_test_batches=1"]))
    assert math.isfinite(scores["test/agent_minADE"])
    resumed = run(4, tmp_path / "ema", f"ckpt_path={last}")
    assert resumed["global_step"] == 4
    for name, value in one_step.items():  # the average resumed where it was, not from the raw ones
        assert torch.equal(resumed["state_dict"][name], value), name
