"""Compile options of the numba kernels (one place for every module that compiles some).

``JIT``: a kernel called from Python: the GIL released so that batches run on every core,
cached on disk, no fast-math (the kernels must compute what the numpy reference computes),
numpy's error model (a division by zero gives inf / nan as numpy does, not an exception).

``HELPER``: a per-vertex function called from kernels. Compiled without numba's reference
counting, since the count updates on every array passed to a helper cost more than most
helpers' own work (a light selection is a few comparisons); a helper therefore allocates
nothing: its work arrays come from the kernel that calls it.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
import numpy as np

from .io import cache_root

JIT = dict(nogil=True, cache=True, fastmath=False, error_model="numpy")
HELPER = dict(JIT, _nrt=False)


def _kernel_cache_dir() -> Path:
    """Where numba keeps the compiled kernels: ``<cache_root>/numba/<digest>``, the digest of
    every baker source file's size and modification time. numba checks only the file that
    defines a kernel, not the files of the helpers it compiled in (a kernel in fast_path.py
    calling a BSDF of materials.py kept the old BSDF after an edit of materials.py); a folder
    per state of the package cannot serve stale code."""
    h = hashlib.sha1()
    for f in sorted(Path(__file__).parent.rglob("*.py")):
        st = f.stat()
        h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    return cache_root() / "numba" / h.hexdigest()[:16]


if not os.environ.get("NUMBA_CACHE_DIR"):  # a user's own choice stands
    numba.config.CACHE_DIR = str(_kernel_cache_dir())


def f64(a, shape=None) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (reshaped to ``shape`` if given): what kernels read."""
    a = np.asarray(a, np.float64)
    return np.ascontiguousarray(a.reshape(shape) if shape else a)


def i64(a) -> np.ndarray:
    """``a`` as a C-contiguous int64 array."""
    return np.ascontiguousarray(np.asarray(a, np.int64))
