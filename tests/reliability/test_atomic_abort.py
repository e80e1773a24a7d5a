"""Issue 34 item 7: ``AtomicFile.abort()`` closed (so flushed, and failed again on a full disk)
before it unlinked, leaving ``.NAME.<hash>.tmp`` behind on every attempt; ``drope-womd render``
on a full disk showed it. The temporary now goes whatever closing does."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from drope_traj.apps.womd import main as womd_main
from drope_traj.core.errors import EXIT_IO
from drope_traj.core.fileio import AtomicFile, temp_glob
from drope_traj.womd import arrays_to_scenario, render, write_records
from tests.factories import make_scenario


class _FullDisk:
    """A file object whose flush (and so close) fails as on a full disk."""

    def __init__(self, real) -> None:
        self.real, self.closed = real, False

    def write(self, data: bytes) -> int:
        return len(data)

    def flush(self) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    def fileno(self) -> int:
        return self.real.fileno()

    def close(self) -> None:
        self.real.close()
        self.closed = True
        self.flush()


def test_abort_unlinks_the_temporary_when_close_fails(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    fh = AtomicFile(target)
    fh.file = _FullDisk(fh.file)
    fh.file.write(b"x" * 100)
    fh.abort()
    assert list(tmp_path.iterdir()) == []


def test_commit_on_a_full_disk_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    fh = AtomicFile(target)
    fh.file = _FullDisk(fh.file)
    with pytest.raises(OSError, match="No space"):
        fh.commit()
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]
    assert target.read_bytes() == b"old"


def test_render_on_a_full_disk_is_74_naming_the_folder_and_leaves_no_temporary(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    record = tmp_path / "one.tfrecord"
    write_records(record, [arrays_to_scenario(make_scenario(3)).SerializeToString()])
    out = tmp_path / "pictures"
    out.mkdir()

    class FullDiskFile(AtomicFile):
        def __init__(self, path) -> None:
            super().__init__(path)
            self.file = _FullDisk(self.file)

    monkeypatch.setattr(render, "AtomicFile", FullDiskFile)
    for _ in range(2):  # every attempt used to leave one more
        assert womd_main(["render", str(record), "-o", str(out / "p.png")]) == EXIT_IO
        [line] = capsys.readouterr().err.splitlines()
        assert line == (
            f"drope-womd: error: No space left on device (errno 28) while writing "
            f"{out / 'p.png'} (under {out})"
        )
    assert list(out.iterdir()) == [] and not list(out.glob(temp_glob()))
