"""Keep large CPU tensors in malloc's heap instead of a fresh ``mmap`` per allocation.

glibc's malloc serves every block above its mmap threshold (at most 32 MiB, adapted at run time)
with its own ``mmap`` and returns it to the kernel on free. A closed-loop rollout of 8 scenes x 32
rollouts allocates logits, distance matrices and attention scores of tens to hundreds of MiB at
every step, so each step paid the kernel's page faults again: on 2 cores, a quarter of a
32-rollout evaluation's CPU time was spent in the kernel (``results/eval_time.md``). PyTorch's
CPU tuning guide points at jemalloc or tcmalloc for this; they need a system package and
``LD_PRELOAD``, whereas two ``mallopt`` calls give the same reuse with glibc alone. Freed memory
is kept for reuse rather than returned: a 32-rollout evaluation peaked 2 % higher (2.61 against
2.55 GB).

Nothing happens off glibc, when ``DROPE_TRAJ_MALLOC=system`` is set, or when the user already
tunes malloc through its own ``MALLOC_*_`` environment variables.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

#: ``mallopt`` parameters (glibc's ``malloc.h``).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
#: The largest value ``mallopt`` takes (a C int): blocks up to 2 GiB come from the heap.
_HEAP_UP_TO = 2**31 - 1

_USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")


def keep_large_blocks_in_heap() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (and the workers it forks).

    Returns whether malloc was tuned. Call it once at start-up, before large tensors exist; it
    is safe to call again.
    """
    if not _tuned():
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and other C libraries have no mallopt
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, _HEAP_UP_TO)) and bool(
        mallopt(M_TRIM_THRESHOLD, _HEAP_UP_TO)
    )


def release_free_memory() -> bool:
    """Hand the heap's free pages back to the kernel (glibc's ``malloc_trim(0)``).

    With large blocks kept in the heap, a job whose block sizes change from step to step (RPE's
    edge lists follow each batch's real edges) fragments it: freed holes too small for the next
    step's tensors stay resident while the heap grows. An RPE training job of the paper table
    reached 15.7 GB of RSS by step 104, and climbing, for a live peak of 4.4 GiB. Trimming every
    few steps (``model.callbacks.ReleaseFreeMemory``) bounds RSS and costs the page faults of
    the freed pages when they are used again.
    Returns whether malloc was asked (glibc only; nothing when malloc was left alone).
    """
    if not _tuned():
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    libc.malloc_trim.argtypes, libc.malloc_trim.restype = (ctypes.c_size_t,), ctypes.c_int
    libc.malloc_trim(0)
    return True


def _tuned() -> bool:
    """Whether :func:`keep_large_blocks_in_heap` would tune (and so has tuned) this process."""
    if not sys.platform.startswith("linux") or os.environ.get("DROPE_TRAJ_MALLOC") == "system":
        return False
    return not any(name in os.environ for name in _USER_SETTINGS)
