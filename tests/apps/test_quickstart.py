"""The quickstart chain (``python -m drope_traj.apps.quickstart``): what each step is handed."""

from __future__ import annotations

from pathlib import Path

import pytest

from drope_traj.apps import quickstart
from drope_traj.core.paths import PROJECT_ROOT


def test_every_step_reads_and_writes_the_same_folders_wherever_it_is_started(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Steps run in the project root: relative folders must not resolve against the caller's
    directory for some steps and the root for others (generated there, trained from here)."""
    calls: list[tuple[str, list[str]]] = []
    monkeypatch.setattr(quickstart, "_run", lambda step, module, ov: calls.append((step, ov)))
    together: list[Path] = []

    def run_together(steps: list[quickstart.Step], log_dir: Path) -> None:
        calls.extend((step, ov) for step, _, ov in steps)
        together.append(log_dir)

    monkeypatch.setattr(quickstart, "_run_together", run_together)
    read: list[Path] = []
    monkeypatch.setattr(quickstart, "summary", lambda path: read.append(path) or "")
    monkeypatch.chdir(tmp_path)  # not the project root
    assert quickstart.main(["--data-dir", "some/data", "--out", "some/run", "model=rpe"]) == 0

    data, run = PROJECT_ROOT / "some" / "data", PROJECT_ROOT / "some" / "run"
    values = {step: dict(o.split("=", 1) for o in ov if "=" in o) for step, ov in calls}
    assert values["generate"]["output_dir"] == str(data / "generated")
    assert values["preprocess train"]["input"] == f"{data / 'generated' / 'train'}/*.tfrecord*"
    assert values["preprocess test"]["output_dir"] == str(data / "processed" / "test")
    for step in ("train", "closed-loop eval"):
        assert values[step]["paths.data_dir"] == str(data) and values[step]["model"] == "rpe"
    assert values["train"]["hydra.run.dir"] == str(run / "train")
    assert values["closed-loop eval"]["ckpt_path"] == str(run / "train/checkpoints/last.ckpt")
    assert values["closed-loop eval"]["hydra.run.dir"] == str(run / "eval")
    assert read == [run / "eval" / "metrics.json"]
    assert together == [run / "preprocess"]  # the three splits at once, logs beside the run


def test_steps_run_together_report_each_outcome_and_fail_naming_the_failed_step(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Side-by-side steps write their own logs; a failure names the step and shows its log's end."""
    ok = ("ok step", "json.tool", ["--help"])  # any module that exits 0 and prints
    bad = ("bad step", "drope_traj.no_such_module", [])
    quickstart._run_together([ok], tmp_path)
    assert (tmp_path / "ok_step.log").read_text().strip()
    with pytest.raises(SystemExit, match="'bad step'"):
        quickstart._run_together([ok, bad], tmp_path)
    out = capsys.readouterr().out
    assert "=== bad step: failed with exit code 1" in out
    assert "No module named drope_traj.no_such_module" in out


def test_stage_times_are_printed_at_the_end_after_a_failed_stage_too(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each stage's wall time and the total close the output, also when a stage fails."""

    def fake_run(step: str, module: str, overrides: list[str]) -> None:
        quickstart.TIMES.append((step, 61.0))
        if step == "train":
            raise SystemExit("quickstart: step 'train' failed with exit code 1")

    monkeypatch.setattr(quickstart, "_run", fake_run)
    monkeypatch.setattr(
        quickstart, "_run_together", lambda steps, log_dir: quickstart.TIMES.append(("pre", 5.0))
    )
    with pytest.raises(SystemExit, match="'train' failed"):
        quickstart.main([])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-4:-1] == [
        "quickstart: generate  01:01",
        "quickstart: pre       00:05",
        "quickstart: train     01:01",
    ]
    assert lines[-1].startswith("quickstart: total     00:")
    assert quickstart.stage_times([("generate", 58.0), ("train", 510.0)], 600.0).splitlines()[
        1:
    ] == [
        "quickstart: generate  00:58",
        "quickstart: train     08:30",
        "quickstart: total     10:00",
    ]
