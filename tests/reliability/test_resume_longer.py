"""Issue 15 item 7: a finished run resumed with a larger ``max_steps`` trains on to the new end."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from drope_traj.apps.train import train
from tests.tiny_run import tiny_train


def _lrs(ckpt: Path) -> tuple[int, int, float]:
    state = torch.load(ckpt, weights_only=True)
    sched = state["lr_schedulers"][0]
    return state["global_step"], sched["total_steps"], sched["_last_lr"][0]


def test_resume_with_larger_max_steps_continues_to_the_new_end(
    compose_cfg, tiny_root: Path, tmp_path: Path
) -> None:
    common = tiny_train(tiny_root)
    short = tmp_path / "short"
    train(
        compose_cfg("train", [*common, "trainer.max_steps=4", f"+callbacks.ckpt.dirpath={short}"])
    )
    step, total, _ = _lrs(short / "last.ckpt")
    assert (step, total) == (4, 4)

    longer = tmp_path / "longer"
    metrics = train(
        compose_cfg(
            "train",
            [
                *common,
                "trainer.max_steps=6",
                f"ckpt_path={short / 'last.ckpt'}",
                f"+callbacks.ckpt.dirpath={longer}",
            ],
        )
    )
    assert math.isfinite(metrics["train/loss"])
    step, total, lr_final = _lrs(longer / "last.ckpt")
    assert (step, total) == (6, 6), "the schedule must have been rebuilt for the new total"

    # the resumed schedule ends where a run planned with 6 steps from the start ends
    straight = tmp_path / "straight"
    train(
        compose_cfg(
            "train", [*common, "trainer.max_steps=6", f"+callbacks.ckpt.dirpath={straight}"]
        )
    )
    assert _lrs(straight / "last.ckpt")[1:] == (total, lr_final)


def test_resume_with_same_max_steps_keeps_the_restored_scheduler(
    compose_cfg, tiny_root: Path, tmp_path: Path
) -> None:
    """A mid-run resume (same max_steps) must not touch the scheduler: straight == stop + resume."""
    common = [*tiny_train(tiny_root), "trainer.max_steps=4"]
    a, b = tmp_path / "a", tmp_path / "b"
    train(
        compose_cfg(
            "train",
            [
                *common,
                f"+callbacks.ckpt.dirpath={a}",
                "+callbacks.ckpt.every_n_train_steps=2",
                "+callbacks.ckpt.save_top_k=-1",
            ],
        )
    )
    [mid] = a.glob("*step=2.ckpt")
    train(compose_cfg("train", [*common, f"ckpt_path='{mid}'", f"+callbacks.ckpt.dirpath={b}"]))
    sa, sb = (
        torch.load(a / "last.ckpt", weights_only=True),
        torch.load(b / "last.ckpt", weights_only=True),
    )
    assert sa["lr_schedulers"] == sb["lr_schedulers"]
    for k, v in sa["state_dict"].items():
        assert torch.equal(v, sb["state_dict"][k]), k
