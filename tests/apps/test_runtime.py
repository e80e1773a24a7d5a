"""What the apps' shared helpers promise beyond error lines: the data apps start without
Lightning, and the rank-zero helpers still write on rank 0 only."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from drope_traj.apps.runtime import write_metrics


def test_the_data_apps_start_without_lightning() -> None:
    """``drope-generate`` and ``drope-preprocess`` import the shared helpers but not Lightning
    (3-5 s of every start, three starts per quickstart); generation needs no torch either."""
    probe = (
        "import sys, drope_traj.apps.generate, drope_traj.apps.preprocess\n"
        "print(sorted(m for m in ('lightning', 'lightning.pytorch') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"
    torch_probe = "import sys, drope_traj.apps.generate; print('torch' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", torch_probe], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize("rank", [0, 1])
def test_rank_zero_helpers_write_on_rank_zero_only(
    rank: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from lightning.pytorch.utilities import rank_zero_only

    monkeypatch.setattr(rank_zero_only, "rank", rank)
    path = tmp_path / "metrics.json"
    write_metrics({"test/metametric": 0.5}, path)
    if rank == 0:
        assert json.loads(path.read_text()) == {"test/metametric": 0.5}
    else:
        assert not path.exists()
