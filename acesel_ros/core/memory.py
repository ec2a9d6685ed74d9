"""Giving freed memory back to the operating system.

Dropping the last reference to a model frees its tensors, but glibc keeps freed heap pages in
its per-thread arenas; a node whose transitions run on executor pool threads then grows by
about one model per arena over repeated configure/cleanup cycles although nothing is alive
(measured with `python -m acesel_lab.diagnostics.node_lifecycle_rss`). `malloc_trim(0)` hands
the free pages back.

`gc.collect()` holds the GIL for as long as it walks every object (70-85 ms in a process with
torch and a site loaded, 186 000 objects), so a thread that runs beside queries (the cell
loader) trims without collecting: a cell's localizer holds no reference cycle, so dropping it
frees it at once.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import sys
from typing import Optional

_libc: Optional[ctypes.CDLL] = None


def release_memory(collect: bool = True) -> bool:
    """Collect garbage (`collect`), empty torch's CUDA cache if torch is loaded, and trim the C
    heap. True if the heap was trimmed (glibc only; elsewhere a no-op)."""
    global _libc
    if collect:
        gc.collect()
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        torch.cuda.empty_cache()
    if not sys.platform.startswith("linux"):
        return False
    if _libc is None:
        try:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        except OSError:
            return False
    trim = getattr(_libc, "malloc_trim", None)
    return bool(trim(0)) if trim is not None else False
