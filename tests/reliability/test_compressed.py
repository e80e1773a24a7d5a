"""Issue 15 item 4: a damaged compressed TFRecord degrades like a plain one.

The records before the damage are kept; reading without ``skip_corrupt`` yields them and then
raises one ``TFRecordError`` naming file, record and offset; preprocessing (which always skips)
goes on and its manifest counts the loss and where it happened.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drope_traj.data.shards import read_manifest
from drope_traj.data.writing import preprocess
from drope_traj.womd import arrays_to_scenario, write_records
from drope_traj.womd.tfrecord import ReadStats, TFRecordError, iter_records
from tests.factories import make_scenario, small_config, small_space

N = 6


def _payloads() -> list[bytes]:
    return [
        arrays_to_scenario(make_scenario(i, scenario_id=f"s{i}")).SerializeToString()
        for i in range(N)
    ]


def _damaged(tmp_path: Path, compression: str, damage: str) -> tuple[Path, list[bytes]]:
    payloads = _payloads()
    path = tmp_path / "raw" / f"a.tfrecord.{compression}"
    path.parent.mkdir()
    write_records(path, payloads, compression=compression)
    data = bytearray(path.read_bytes())
    if damage == "cut70":
        data = data[: int(len(data) * 0.7)]
    else:  # flip the bytes of a span at 70 %: the deflate stream (or its CRC) breaks there
        at = int(len(data) * 0.7)
        data[at : at + 64] = bytes(b ^ 0xFF for b in data[at : at + 64])
    path.write_bytes(bytes(data))
    return path, payloads


@pytest.mark.parametrize("compression", ["gzip", "zlib"])
@pytest.mark.parametrize("damage", ["cut70", "flip70"])
def test_reader_keeps_records_before_the_damage(
    tmp_path: Path, compression: str, damage: str
) -> None:
    path, payloads = _damaged(tmp_path, compression, damage)
    mode = "zlib" if compression == "zlib" else "auto"
    got = []
    with pytest.raises(
        TFRecordError, match=r"a\.tfrecord.*record \d+ at uncompressed byte offset \d+"
    ) as info:
        for payload in iter_records(path, compression=mode):
            got.append(payload)
    assert 1 <= len(got) < N and got == payloads[: len(got)]
    assert info.value.record_index == len(got)
    stats = ReadStats()
    assert list(iter_records(path, compression=mode, skip_corrupt=True, stats=stats)) == got
    assert stats.records == len(got) and stats.skipped >= 1
    if damage == "cut70":  # a cut is one loss: the rest of the stream
        assert stats.skipped == 1 and "the rest of the file cannot be read" in stats.errors[0]


def test_preprocess_keeps_what_a_cut_gzip_holds(tmp_path: Path) -> None:
    path, _ = _damaged(tmp_path, "gzip", "cut70")
    readable = sum(1 for _ in iter_records(path, skip_corrupt=True))
    manifest = preprocess(
        str(path), tmp_path / "out", small_space(), small_config(), scenes_per_shard=4
    )
    assert manifest["num_scenes"] == readable >= 1
    assert manifest["num_skipped"] == 1
    (lost,) = manifest["skipped"]
    assert (
        lost["source"] == str(path.resolve())
        and f"record {readable} at uncompressed byte offset" in lost["reason"]
    )
    assert read_manifest(str(tmp_path / "out"))["num_scenes"] == readable
    errors = json.loads((tmp_path / "out" / f"{path.name}-read-errors.json").read_text())
    assert len(errors["errors"]) == 1
