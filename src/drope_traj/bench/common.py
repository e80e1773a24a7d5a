"""What the benchmarks share: who ran them, how their tables are written, how memory is counted.

Every table and figure goes through :mod:`drope_traj.core.fileio`'s atomic writers, so a benchmark
killed mid-write leaves the previous file in ``results/``, never half of one. The memory
trackers live here so that the attention and whole-model suites count bytes the same way.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import platform
import shlex
import sys
import time
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves

from drope_traj.core.fileio import atomic_write_bytes, atomic_write_text, write_csv

__all__ = [
    "VARIANT_ORDER",
    "LiveBytes",
    "cpu_models",
    "emit_report",
    "machine",
    "machine_line",
    "run_meta",
    "save_figure",
    "saved_bytes",
    "storage_ids",
    "write_dataclass_csv",
    "write_json_and_csv",
]

#: The attention variants in the paper's row order: the tables of ``drope_traj.analysis`` list
#: these first, then whatever else ran; ``drope-bench train-step`` times these by default.
VARIANT_ORDER = ("rpe", "intra_head", "head_by_head", "rope_only", "scene_centric")


# --- who ran it ---------------------------------------------------------------------------------


def cpu_models() -> list[str]:
    """The ``model name`` of every logical CPU in ``/proc/cpuinfo`` (empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    return [
        line.split(":", 1)[1].strip() for line in text.splitlines() if line.startswith("model name")
    ]


def machine() -> dict[str, str]:
    """What ran the benchmark: platform, CPU model and count, Python, torch and its threads."""
    names = cpu_models()
    return {
        "platform": platform.platform(),
        "cpu": f"{names[0]} ({len(names)} logical CPUs visible)" if names else platform.processor(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": str(torch.get_num_threads()),
    }


def machine_line(device: str = "cpu") -> str:
    """What ran the benchmark, in one line: the GPU's name, or the CPU model, cores and torch
    threads."""
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(0)
    names = cpu_models()
    model = names[0] if names else platform.processor()
    return f"{model}, {os.cpu_count()} cores, torch threads {torch.get_num_threads()}"


def run_meta(suite: str, started: float, method: str) -> dict[str, Any]:
    """The head of a suite's JSON: command line, date, wall seconds since ``started``
    (``time.perf_counter``), machine and method."""
    return {
        "command": f"drope-bench {suite} " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "wall_seconds": round(time.perf_counter() - started, 1),
        "machine": machine(),
        "method": method,
    }


# --- tables and figures -------------------------------------------------------------------------


def emit_report(text: str, out: Path | None) -> None:
    """Print a Markdown report and, with ``out``, write it to ``<out>.md`` atomically."""
    print(text)
    if out is not None:
        atomic_write_text(out.with_suffix(".md"), text)


def write_dataclass_csv(path: Path, rows: Sequence[Any], row_type: type) -> None:
    """Dataclass rows as CSV, one column per field of ``row_type``."""
    write_csv(path, (asdict(r) for r in rows), [f.name for f in fields(row_type)])


def write_json_and_csv(
    stem: Path, payload: Mapping[str, Any], rows: Sequence[Any], row_type: type, end: str = ""
) -> None:
    """A suite's two tables: ``<stem>.json`` (``payload``, indented, then ``end``) and
    ``<stem>.csv`` (dataclass ``rows``), creating the folder."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(stem.with_suffix(".json"), json.dumps(payload, indent=1) + end)
    write_dataclass_csv(stem.with_suffix(".csv"), rows, row_type)


def save_figure(fig: Any, path: Path, **savefig: Any) -> None:
    """Render a matplotlib figure in the format its suffix names and write it atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip("."), **savefig)
    atomic_write_bytes(path, buf.getvalue())


# --- memory -------------------------------------------------------------------------------------


class LiveBytes(TorchDispatchMode):
    """Peak bytes of live tensor storages created inside the context.

    Each new storage an op returns is counted once, when first seen, and subtracted when its
    last reference dies (``weakref.finalize`` on the storage object, which torch keeps unique per
    storage). An output that shares the storage of one of the op's inputs (a view, an in-place
    result) is not new; if that storage was never counted it existed before the context
    (parameters, inputs) and stays out, which is what "memory of the pass" means here.
    """

    def __init__(self) -> None:
        super().__init__()
        self.current = 0
        self.peak = 0
        self._seen: set[int] = set()

    def _release(self, key: int, nbytes: int) -> None:
        self._seen.discard(key)
        self.current -= nbytes

    def _track(self, t: torch.Tensor, input_keys: set[int]) -> None:
        storage = t.untyped_storage()
        key = id(storage)
        if key in self._seen or key in input_keys:
            return  # already counted, or a view / in-place result of a storage from before the pass
        nbytes = storage.nbytes()
        self._seen.add(key)
        self.current += nbytes
        self.peak = max(self.peak, self.current)
        weakref.finalize(storage, self._release, key, nbytes)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # torch protocol
        kwargs = kwargs or {}
        input_keys = {
            id(x.untyped_storage())
            for x in tree_leaves((args, kwargs))
            if isinstance(x, torch.Tensor)
        }
        out = func(*args, **kwargs)
        for leaf in tree_leaves(out):
            if isinstance(leaf, torch.Tensor):
                self._track(leaf, input_keys)
        return out


def storage_ids(*tensors: torch.Tensor) -> set[int]:
    """Identities of the tensors' storages, for :func:`saved_bytes` to leave out."""
    return {id(t.untyped_storage()) for t in tensors}


@contextlib.contextmanager
def saved_bytes(*existing: torch.Tensor, keep: bool = True) -> Iterator[dict[int, int]]:
    """Bytes of distinct storages autograd saves for backward, keyed by storage identity.

    Args:
        existing: tensors whose storages exist before the pass and are left out (parameters,
            inputs).
        keep: hold every saved storage until the context exits, so that no id is reused while
            counting. That also keeps them alive through backward, which a peak tracker running
            alongside sees: the whole-model suite's figures were measured with it, the attention
            suite's (MemTracker) without.
    """
    before = storage_ids(*existing)
    saved: dict[int, int] = {}
    kept: list[torch.UntypedStorage] = []

    def pack(t: torch.Tensor) -> torch.Tensor:
        storage = t.untyped_storage()
        key = id(storage)
        if key not in before and key not in saved:
            saved[key] = storage.nbytes()
            if keep:
                kept.append(storage)
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        yield saved
