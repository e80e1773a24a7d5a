"""What the benchmarks share: atomic table / figure writers and the memory trackers."""

from __future__ import annotations

from pathlib import Path

import torch

from drope_traj.bench import common
from drope_traj.core.fileio import write_csv


def test_csv_keeps_the_csv_dialect_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    write_csv(path, [{"a": 1, "b": None}, {"a": "x,y", "b": 2.5}], ["a", "b"])
    assert path.read_bytes() == b'a,b\r\n1,\r\n"x,y",2.5\r\n'
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_figure_is_rendered_in_its_suffix_format(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    common.save_figure(fig, tmp_path / "f.png", dpi=50)
    common.save_figure(fig, tmp_path / "f.svg")
    plt.close(fig)
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in (tmp_path / "f.svg").read_bytes()[:500]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png", "f.svg"]


def test_live_bytes_counts_a_known_allocation_once_and_frees_it() -> None:
    with common.LiveBytes() as live:
        x = torch.empty(1000, dtype=torch.float32)  # 4000 bytes
        y = x.view(10, 100)  # same storage: not counted again
        del x, y
        z = torch.empty(500, dtype=torch.float64)  # 4000 bytes, after the first is freed
    assert live.peak == 4000
    assert live.current == 4000
    del z


def test_saved_bytes_counts_each_saved_storage_once_and_leaves_out_existing_ones() -> None:
    x = torch.randn(1000, requires_grad=True)  # 4000 bytes, exists before the pass
    for keep in (True, False):
        with common.saved_bytes(x, keep=keep) as saved:
            y = x.exp()  # saves its result y
            z = y * y  # saves y twice: one storage
            w = x.sin()  # saves x: existing
            (z + w).sum().backward()
        assert sum(saved.values()) == 4000, keep
