"""The virtual ring's compiled kernel (``virtual_ring._nearest_in_cones``), in a module of its own: numba
compiles a function from its bytecode, and the fuzzing harness (fuzz/run.py) instruments the bytecode of the
readers it covers, so the kernel stays outside what it instruments."""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def nearest_in_cones(rx: np.ndarray, ry: np.ndarray, valid: np.ndarray, sens: np.ndarray,
                     half: np.ndarray, rmax: np.ndarray) -> np.ndarray:
    """``virtual_ring._nearest_in_cones_numpy`` scan by scan and sensor by sensor (the same hypot, arctan2
    and wrap): no (n, B, S) temporaries, and no bearing where the distance rules the return out."""
    n, nb = rx.shape
    ns = sens.shape[0]
    out = np.full((n, ns), np.inf)
    two_pi = 2.0 * np.pi
    for i in range(n):
        for k in range(ns):
            best = np.inf
            for j in range(nb):
                if not valid[i, j]:
                    continue
                dx = rx[i, j] - sens[k, 0]
                dy = ry[i, j] - sens[k, 1]
                dist = np.hypot(dx, dy)
                if dist > rmax[k] or dist >= best:         # (the bearing only where it can matter)
                    continue
                if abs((np.arctan2(dy, dx) - sens[k, 2] + np.pi) % two_pi - np.pi) <= half[k]:
                    best = dist
            out[i, k] = best
    return out
