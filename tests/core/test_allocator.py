"""drope_traj.core.allocator: large tensors reuse malloc's heap, not a fresh mmap each time."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from drope_traj.core.allocator import keep_large_blocks_in_heap, release_free_memory

GLIBC = sys.platform.startswith("linux") and os.confstr("CS_GNU_LIBC_VERSION") is not None

# Allocates, touches and frees a 64 MiB tensor 20 times after 10 of warm-up (the heap grows over
# the first few); prints the minor page faults those 20 cost.
_FAULTS = """
import resource, sys, torch
from drope_traj.core.allocator import keep_large_blocks_in_heap
print(keep_large_blocks_in_heap(), file=sys.stderr)
for _ in range(10):
    torch.ones(16 * 2**20)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    torch.ones(16 * 2**20)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


# Frees 24 blocks of 32 MiB that sit between small live tensors (holes in the middle of the heap,
# as batches of changing sizes leave them), then trims; prints the resident MiB before and after.
_HOLES = """
import os, torch
from drope_traj.core.allocator import keep_large_blocks_in_heap, release_free_memory
def resident_mib():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
keep_large_blocks_in_heap()
big, small = [], []
for _ in range(24):
    big.append(torch.ones(8 * 2**20))
    small.append(torch.ones(1024))
del big
before = resident_mib()
release_free_memory()
print(before, resident_mib())
"""


def _run(script: str, **env: str) -> tuple[str, str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    clean.pop("DROPE_TRAJ_MALLOC", None)
    out = subprocess.run(
        [sys.executable, "-c", script], env=clean | env, capture_output=True, text=True, check=True
    )
    return out.stdout, out.stderr.strip()


def _faults(**env: str) -> tuple[int, str]:
    stdout, stderr = _run(_FAULTS, **env)
    return int(stdout), stderr


@pytest.mark.skipif(not GLIBC, reason="mallopt is glibc's")
def test_large_blocks_are_reused_instead_of_faulted_in_again() -> None:
    tuned, was_tuned = _faults()
    untuned, was_not = _faults(DROPE_TRAJ_MALLOC="system")
    assert (was_tuned, was_not) == ("True", "False")
    pages = 20 * 64 * 2**20 // os.sysconf("SC_PAGE_SIZE")  # every page of every block
    assert untuned > pages // 2  # each fresh mmap faults its pages in again
    assert tuned < pages // 20  # the heap block is reused


def test_the_users_own_malloc_settings_win(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "65536")
    assert keep_large_blocks_in_heap() is False
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_")
    monkeypatch.setenv("DROPE_TRAJ_MALLOC", "system")
    assert keep_large_blocks_in_heap() is False


@pytest.mark.skipif(not GLIBC, reason="malloc_trim is glibc's")
def test_freed_holes_stay_resident_until_trimmed() -> None:
    """The training loop's periodic trim (model.callbacks.ReleaseFreeMemory) is what bounds RSS
    when the heap keeps large blocks: freed blocks between live ones are not returned otherwise."""
    before, after = map(float, _run(_HOLES)[0].split())
    assert before - after > 0.75 * 24 * 32  # the freed blocks' pages went back to the kernel


def test_nothing_is_trimmed_when_malloc_is_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DROPE_TRAJ_MALLOC", "system")
    assert release_free_memory() is False
