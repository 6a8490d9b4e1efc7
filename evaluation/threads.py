"""One thread-count setting for the numeric libraries, the same in every runner.

A float sum split over a different number of BLAS / OpenMP threads can round differently, so the local
suite runner (forked workers) and the Ray runner (fresh worker processes) pin the same counts:
``THREAD_ENV`` goes into every Ray worker's environment (``runtime_env``), and ``pin_threads()`` sets it
in this process for the forked workers. An environment variable reaches a library only if it is set before
the library starts its thread pool: where OpenBLAS is already loaded, ``pin_threads`` also sets its
count through its C API, which is what the variable would have done.
"""
from __future__ import annotations

import ctypes
import os
import sys

# One thread each: a suite runs one job per core, so more threads per job would only oversubscribe.
THREAD_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "SONARSLAM_FUSION_THREADS": "1",     # gridmap.fusion's compiled kernel
    "SONARSLAM_GRAPH_PROCESSES": "1",    # graph heading auto: its two runs one after the other, not forked
}

# set-threads entry points of the OpenBLAS builds numpy / scipy ship (scipy-openblas, 64-bit ints) or link
_OPENBLAS_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                     "openblas_set_num_threads64_", "openblas_set_num_threads")


def pin_threads() -> list[str]:
    """Set ``THREAD_ENV`` in this process (values already set by the user are kept) and, where OpenBLAS
    is already loaded, its thread count. Returns what was pinned, for a log line."""
    done = []
    for k, v in THREAD_ENV.items():
        os.environ.setdefault(k, v)
        done.append(f"{k}={os.environ[k]}")
    if "numpy" in sys.modules:
        n = int(os.environ["OPENBLAS_NUM_THREADS"])
        for lib in _loaded_openblas():
            for name in _OPENBLAS_SETTERS:
                fn = getattr(lib, name, None)
                if fn is not None:
                    fn.argtypes = [ctypes.c_int]
                    fn(n)
                    done.append(f"{name}({n})")
                    break
    return done


def _loaded_openblas() -> list[ctypes.CDLL]:
    """The OpenBLAS shared objects mapped into this process (Linux: /proc/self/maps)."""
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if "openblas" in line.lower() and ".so" in line}
    except OSError:
        return []
    out = []
    for p in sorted(paths):
        try:
            out.append(ctypes.CDLL(p))
        except OSError:
            continue
    return out
