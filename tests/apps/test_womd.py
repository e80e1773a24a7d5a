"""``drope-womd inspect`` / ``render``: output, JSON, globs, damaged files and exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from drope_traj.apps.womd import main


def _damage(src: Path, dst: Path, offset: int) -> Path:
    data = bytearray(src.read_bytes())
    data[offset] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def test_inspect_real_file_text(scenario_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["inspect", str(scenario_path)]) == 0
    out = capsys.readouterr().out
    assert "637f20cafde22ff8" in out
    assert "timestamps          91" in out and "current_time_index  10" in out
    assert "83: vehicle 70, pedestrian 10, cyclist 3" in out
    assert (
        "301: lane 199, road_line 59, road_edge 28, stop_sign 8, crosswalk 4, speed_bump 3" in out
    )
    assert "sdc_track_index     82 (id 2406)" in out
    assert "tracks_to_predict   3: 72 (id 2320, level_1)" in out


def test_inspect_real_file_json(scenario_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["inspect", str(scenario_path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (info,) = doc["scenarios"]
    assert info["scenario_id"] == "637f20cafde22ff8"
    assert (info["num_timestamps"], info["current_time_index"]) == (91, 10)
    assert info["num_tracks"] == 83 and info["num_map_features"] == 301
    assert info["sdc_track_index"] == 82 and len(info["tracks_to_predict"]) == 3
    assert info["map_features_by_kind"] == {
        "lane": 199,
        "road_line": 59,
        "road_edge": 28,
        "stop_sign": 8,
        "crosswalk": 4,
        "speed_bump": 3,
    }
    assert info["tracks_by_type"] == {"vehicle": 70, "pedestrian": 10, "cyclist": 3}
    assert doc["skipped"] == 0


def test_inspect_glob_of_synthetic_files(
    synthetic_file: Path, capsys: pytest.CaptureFixture
) -> None:
    copy = synthetic_file.with_name("synthetic-2.tfrecord")
    copy.write_bytes(synthetic_file.read_bytes())
    assert main(["inspect", str(synthetic_file.parent / "synthetic*.tfrecord"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [s["scenario_id"] for s in doc["scenarios"]] == ["syn0", "syn1", "syn2"] * 2
    assert [s["record_index"] for s in doc["scenarios"]] == [0, 1, 2] * 2
    assert all(s["num_timestamps"] == 91 and s["num_tracks"] == 5 for s in doc["scenarios"])


def test_corrupt_file_gives_one_line_error(
    synthetic_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    first_len = int.from_bytes(synthetic_file.read_bytes()[:8], "little")
    second = first_len + 16
    bad = _damage(synthetic_file, tmp_path / "bad.tfrecord", second + 40)
    assert main(["inspect", str(bad)]) == 65  # EX_DATAERR
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0] == (
        f"drope-womd: error: {bad}: record 1 at byte offset {second}: "
        "payload CRC mismatch (corrupt payload)"
    )


def test_skip_corrupt_counts_and_reports(
    synthetic_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = _damage(synthetic_file, tmp_path / "bad.tfrecord", 3)  # first record's length field
    assert main(["inspect", str(bad), "--skip-corrupt", "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert [s["scenario_id"] for s in doc["scenarios"]] == ["syn1", "syn2"]
    assert doc["skipped"] == 1 and "length CRC mismatch" in doc["errors"][0]
    assert "skipped 1 damaged record(s) (2 good)" in captured.err


def test_truncated_file_exit_code_via_subprocess(scenario_path: Path, tmp_path: Path) -> None:
    bad = tmp_path / "truncated.tfrecord"
    bad.write_bytes(scenario_path.read_bytes()[:500_000])
    proc = subprocess.run(
        [sys.executable, "-m", "drope_traj.apps.womd", "inspect", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 65
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert f"{bad}: record 0 at byte offset 0: truncated record" in lines[0]


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["inspect", str(tmp_path / "nope.tfrecord")]) == 64  # EX_USAGE
    assert "no such file" in capsys.readouterr().err


def _is_png(path: Path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_real_scenario(scenario_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "scene.png"
    assert main(["render", str(scenario_path), "-o", str(out), "--dpi", "60"]) == 0
    assert _is_png(out) and out.stat().st_size > 20_000


def test_render_synthetic_index_and_bad_index(
    synthetic_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "syn.png"
    assert (
        main(
            [
                "render",
                str(synthetic_file),
                "--index",
                "2",
                "--step",
                "0",
                "-o",
                str(out),
                "--dpi",
                "50",
            ]
        )
        == 0
    )
    assert _is_png(out) and "scenario syn2" in capsys.readouterr().out
    assert main(["render", str(synthetic_file), "--index", "7", "-o", str(out)]) == 65
    assert "no scenario with index 7 (the file holds 3)" in capsys.readouterr().err
    assert main(["render", str(synthetic_file), "--step", "500", "-o", str(out)]) == 65
    assert "step 500 outside 0..90" in capsys.readouterr().err
