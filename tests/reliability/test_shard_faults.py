"""Issue 34 items 3 and 9 (shards): a member's bytes are checked against the CRC-32 that
preprocessing wrote (a flipped bit in a position array or in the ``log.npz`` training never
decodes), an ``.npy`` header claiming a huge shape is refused before numpy allocates, a payload
written wrong is found when the split is opened, and a shard of absurd values is warned about
once. Through ``drope-train``'s entry point: one line naming shard, scene and member, exit 65."""

from __future__ import annotations

import io
import json
import logging
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest

from drope_traj.apps import train as train_app
from drope_traj.core.errors import EXIT_DATA
from drope_traj.data import dataset as dataset_module
from drope_traj.data.dataset import SceneStream
from drope_traj.data.shards import SUMS, _crc, iter_samples, read_manifest, read_shard, write_shard
from tests.reliability.test_one_line_errors import _run
from tests.tiny_run import tiny_train


def _copy(tiny_root: Path, tmp_path: Path) -> tuple[Path, Path]:
    root = tmp_path / "train"
    shutil.copytree(tiny_root / "train", root)
    return root, root / read_manifest(str(root))["shards"][0]["name"]


def _rewrite(shard: Path, edit, resign: bool) -> None:
    """``shard`` with ``edit(key, suffix, data) -> data`` applied to every member; with
    ``resign`` the scene's checksums are recomputed (a writer's bug, not damage)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for sample in list(iter_samples(str(shard))):
            key = sample.pop("__key__")
            members = {suffix: edit(key, suffix, data) for suffix, data in sample.items()}
            if resign:
                members[SUMS] = json.dumps(
                    {k: _crc(v) for k, v in members.items() if k != SUMS}
                ).encode()
            for suffix, data in members.items():
                info = tarfile.TarInfo(f"{key}.{suffix}")
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
    shard.write_bytes(buf.getvalue())


def _train(root: Path, tmp_path: Path, monkeypatch, capsys) -> tuple[int, str]:
    args = [
        *tiny_train(root.parent),
        f"data.train_dir={root}",
        "trainer.max_steps=2",
        f"hydra.run.dir={tmp_path}/h",
        f"+callbacks.ckpt.dirpath={tmp_path}/ck",
    ]
    return _run(train_app, args, monkeypatch, capsys)


@pytest.fixture
def split(tiny_root: Path, tmp_path: Path) -> tuple[Path, Path]:
    root, shard = _copy(tiny_root, tmp_path)
    for name in ("val", "test"):
        shutil.copytree(tiny_root / name, tmp_path / name)
    return root, shard


def _check_refused(code: int, err: str, shard: Path, *names: str, tmp_path: Path) -> None:
    assert len(err.splitlines()) == 1 and err.startswith("drope-train: error: "), err
    assert code == EXIT_DATA and "Traceback" not in err
    assert shard.name in err and all(n in err for n in names), err
    assert not (tmp_path / "ck").exists() or not list((tmp_path / "ck").glob("*.ckpt"))


def test_a_flipped_bit_in_a_position_array_fails_its_checksum(
    split, tmp_path, monkeypatch, capsys
) -> None:
    root, shard = split

    def flip(key, suffix, data):
        if key == "000001" and suffix == "agent_pos.npy":
            data = bytearray(data)
            data[-3] ^= 0x10  # a valid float still: the schema alone would pass it
            data = bytes(data)
        return data

    _rewrite(shard, flip, resign=False)
    code, err = _train(root, tmp_path, monkeypatch, capsys)
    _check_refused(
        code, err, shard, "'000001'", "'agent_pos.npy'", "fails its checksum", tmp_path=tmp_path
    )


def test_a_damaged_log_payload_fails_training_though_training_never_decodes_it(
    split, tmp_path, monkeypatch, capsys
) -> None:
    root, shard = split
    last = f"{read_manifest(str(root))['shards'][0]['scenes'] - 1:06d}"

    def flip(key, suffix, data):
        if key == last and suffix == "log.npz":
            data = bytearray(data)
            data[len(data) // 2] ^= 0xFF
            data = bytes(data)
        return data

    _rewrite(shard, flip, resign=False)
    code, err = _train(root, tmp_path, monkeypatch, capsys)
    _check_refused(code, err, shard, f"'{last}'", "'log.npz'", "checksum", tmp_path=tmp_path)


def test_a_log_payload_written_wrong_is_found_when_the_split_is_opened(
    split, tmp_path, monkeypatch, capsys
) -> None:
    root, shard = split

    def garbage(key, suffix, data):
        return b"PK\x03\x04 not a zip" if (key, suffix) == ("000000", "log.npz") else data

    _rewrite(shard, garbage, resign=True)  # consistent checksums: only decoding finds it
    opened = []
    monkeypatch.setattr(
        dataset_module.SceneIterator, "_load_window", lambda self: opened.append(1) or []
    )
    code, err = _train(root, tmp_path, monkeypatch, capsys)
    _check_refused(code, err, shard, "'000000'", "log.npz", tmp_path=tmp_path)
    assert opened == []  # refused at set-up, before any batch was read


@pytest.mark.parametrize("resign", [False, True])
def test_an_npy_header_claiming_a_huge_shape_names_the_member(
    split, tmp_path, monkeypatch, capsys, resign: bool
) -> None:
    """numpy allocates the shape a header claims before reading (a ``MemoryError`` traceback);
    the header is now checked against the member's size first. Unsigned, the checksum speaks."""
    root, shard = split

    def huge(key, suffix, data):
        if key == "000001" and suffix == "agent_heading.npy":
            header = np.lib.format.header_data_from_array_1_0(np.zeros((2, 2), np.float32))
            header["shape"] = (1 << 40, 1 << 20)
            out = io.BytesIO()
            np.lib.format.write_array_header_1_0(out, header)
            return out.getvalue() + b"\x00" * 16
        return data

    _rewrite(shard, huge, resign=resign)
    code, err = _train(root, tmp_path, monkeypatch, capsys)
    what = "its header claims shape (1099511627776, 1048576)" if resign else "checksum"
    _check_refused(code, err, shard, "'000001'", "agent_heading", what, tmp_path=tmp_path)


@pytest.mark.parametrize("fault", ["no_valid_agent", "positions_1e30"])
def test_a_shard_of_absurd_values_is_warned_about_once(split, tmp_path, caplog, fault: str) -> None:
    root, shard = split
    scenes = list(read_shard(str(shard)))
    for scene in scenes:
        if fault == "no_valid_agent":
            scene["agent_valid"][:] = False
            scene["agent_sim_mask"][:] = False
            scene["agent_eval_mask"][:] = False
            scene["action"][:] = -1
        else:
            scene["agent_pos"][:] = np.float32(1e30)
    write_shard(shard, scenes)
    dataset_module._WARNED.discard(str(shard))
    with caplog.at_level(logging.WARNING, logger="drope_traj.data.dataset"):
        for _ in range(2):  # two epochs, one warning
            for _batch in SceneStream(str(root), batch_size=2, groups=("model",)):
                pass
    lines = [r.getMessage() for r in caplog.records if str(shard) in r.getMessage()]
    assert len(lines) == 1, lines
    assert ("valid agent" if fault == "no_valid_agent" else "outside the scene's map") in lines[0]
