"""What a checkpoint records of the settings no weight holds (attention radii, anchor switches),
and eval / resume refusing a config that differs (through the apps, on tiny runs)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from drope_traj.apps.eval import evaluate
from drope_traj.apps.train import train
from drope_traj.core.errors import UsageError
from tests.tiny_run import tiny, two_steps_with_last_checkpoint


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
