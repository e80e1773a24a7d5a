"""Training callbacks on tiny runs: the EMA callback's checkpoints, the periodic heap trim."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from drope_traj.apps.eval import evaluate
from drope_traj.apps.train import train
from tests.tiny_run import tiny, two_steps_with_last_checkpoint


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


def test_release_free_memory_trims_every_n_optimiser_steps(monkeypatch) -> None:
    from types import SimpleNamespace

    from drope_traj.model import callbacks

    calls = []
    monkeypatch.setattr(callbacks, "release_free_memory", lambda: calls.append(1) or True)
    cb = callbacks.ReleaseFreeMemory(every_n_steps=20)
    for step in range(1, 61):
        cb.on_train_batch_end(SimpleNamespace(global_step=step), None, None, None, step)
    assert len(calls) == cb.trims == 3  # steps 20, 40, 60
    off = callbacks.ReleaseFreeMemory(every_n_steps=0)
    off.on_train_batch_end(SimpleNamespace(global_step=20), None, None, None, 0)
    assert off.trims == 0
