"""Issue 15 item 2: a non-finite loss or gradient never reaches the weights, nor a checkpoint."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from drope_traj.apps.train import train
from drope_traj.model.nonfinite import NonFiniteError
from tests.reliability import poison
from tests.tiny_run import tiny_train


def _all_finite(ckpt: Path) -> bool:
    state = torch.load(ckpt, weights_only=True)["state_dict"]
    return all(bool(torch.isfinite(v).all()) for v in state.values() if v.is_floating_point())


def _common(root: Path, out: Path, max_steps: int) -> list[str]:
    return [
        *tiny_train(root),
        f"trainer.max_steps={max_steps}",
        f"+callbacks.ckpt.dirpath={out}",
        "+callbacks.ckpt.every_n_train_steps=1",
        "+callbacks.ckpt.save_top_k=-1",
        "+callbacks.poison._target_=tests.reliability.poison.Poison",
    ]


@pytest.mark.parametrize("kind", ["loss", "grad"])
def test_fail_names_the_step_and_scenarios_and_writes_no_poisoned_checkpoint(
    compose_cfg, tiny_root: Path, tmp_path: Path, kind: str
) -> None:
    out = tmp_path / "ckpt"
    cfg = compose_cfg("train", [*_common(tiny_root, out, 4), f"+callbacks.poison.{kind}_steps=[2]"])
    with pytest.raises(NonFiniteError) as err:
        train(cfg)
    msg = str(err.value)
    assert "\n" not in msg and "step 2" in msg and "tiny" in msg, msg  # scenario ids are tinyNNNNN
    assert ("loss" in msg) if kind == "loss" else ("gradient of" in msg), msg
    assert poison.CHANGED == {0: True, 1: True}
    ckpts = list(out.glob("*.ckpt"))
    assert ckpts and all(_all_finite(c) for c in ckpts)


def test_skip_leaves_weights_alone_counts_and_goes_on(
    compose_cfg, tiny_root: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ckpt"
    metrics = train(
        compose_cfg(
            "train",
            [
                *_common(tiny_root, out, 4),
                "model.on_nonfinite=skip",
                "+callbacks.poison.loss_steps=[1]",
                "+callbacks.poison.grad_steps=[3]",
            ],
        )
    )
    assert poison.CHANGED == {0: True, 1: False, 2: True, 3: False}
    assert metrics["train/skipped_steps"] == 2
    state = torch.load(out / "last.ckpt", weights_only=True)
    assert state["global_step"] == 4 and state["nonfinite_skipped_steps"] == 2
    assert _all_finite(out / "last.ckpt")


def test_a_checkpoint_with_non_finite_parameters_is_refused(tmp_path: Path) -> None:
    from drope_traj.model.module import DRoPETrajModule

    module = DRoPETrajModule.__new__(DRoPETrajModule)
    torch.nn.Module.__init__(module)
    ckpt = {
        "state_dict": {"net.w": torch.tensor([1.0, float("nan")]), "net.i": torch.tensor([1])},
        "global_step": 7,
    }
    with pytest.raises(NonFiniteError, match="step 7: parameter net.w is not finite"):
        DRoPETrajModule.on_save_checkpoint(module, ckpt)
