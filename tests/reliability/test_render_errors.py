"""Issue 15 item 8: ``drope-womd render`` names the file, scenario, track and step of a field it
cannot draw (NaN), and says so when an index is out of range instead of drawing silently."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from drope_traj.apps.womd import main
from drope_traj.core.errors import EXIT_DATA
from drope_traj.womd import arrays_to_scenario, write_records
from tests.factories import make_scenario


def _file(tmp_path: Path, **changes) -> Path:
    arrays = dataclasses.replace(make_scenario(3, scenario_id="bad"), **changes)
    path = tmp_path / "one.tfrecord"
    write_records(path, [arrays_to_scenario(arrays).SerializeToString()])
    return path


def _nan_at(field: str, track: int, step: int) -> dict:
    base = make_scenario(3, scenario_id="bad")
    values = getattr(base, field).copy()
    values[track, step] = np.nan
    valid = base.valid.copy()
    valid[track, step] = True
    return {field: values, "valid": valid}


@pytest.mark.parametrize("field", ["x", "y", "heading", "length"])
def test_nan_state_is_named(tmp_path: Path, capsys, field: str) -> None:
    path = _file(tmp_path, **_nan_at(field, 2, 7))
    assert main(["render", str(path), "-o", str(tmp_path / "p.png")]) == EXIT_DATA
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(path) in err and "record 0" in err and "scenario bad" in err
    assert f"{field} is nan" in err and "track 2" in err and "step 7" in err
    assert not (tmp_path / "p.png").exists()


def test_nan_map_point_is_named(tmp_path: Path, capsys) -> None:
    points = make_scenario(3, scenario_id="bad").map_points.copy()
    points[4, 1] = np.inf
    path = _file(tmp_path, map_points=points)
    assert main(["render", str(path), "-o", str(tmp_path / "p.png")]) == EXIT_DATA
    err = capsys.readouterr().err
    assert "map point" in err and "point 4" in err and "scenario bad" in err


def test_out_of_range_sdc_and_predict_warn(tmp_path: Path, capsys) -> None:
    base = make_scenario(3, scenario_id="bad")
    path = _file(
        tmp_path,
        sdc_index=base.num_objects + 5,
        tracks_to_predict=np.array([1, 99], np.int64),
        predict_difficulty=np.array([1, 1], np.int8),
    )
    assert main(["render", str(path), "-o", str(tmp_path / "p.png")]) == 0
    err = capsys.readouterr().err
    assert f"sdc_track_index {base.num_objects + 5} is outside the {base.num_objects} tracks" in err
    assert "tracks_to_predict [99]" in err and str(path) in err
    assert (tmp_path / "p.png").is_file()


def test_step_out_of_range_is_one_line(tmp_path: Path, capsys) -> None:
    path = _file(tmp_path)
    assert main(["render", str(path), "--step", "500", "-o", str(tmp_path / "p.png")]) == EXIT_DATA
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "step 500 outside" in err and "scenario bad" in err
