"""The pose graph of a run in g2o's 2-D text format (OUT/graph.g2o): ``g2o_text`` writes it,
``parse_g2o`` reads it back (VERTEX_SE2 / EDGE_SE2 with the upper triangle of the information matrix).
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np


def g2o_text(poses: np.ndarray, edges: Iterable[tuple[int, int, Sequence[float], np.ndarray]],
             fixed: Sequence[int] = ()) -> str:
    """g2o 2-D pose graph: ``VERTEX_SE2 id x y theta``, ``EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33``.

    No ``FIX`` lines by default: GTSAM's ``readG2o`` stops reading at one (g2o itself fixes vertex 0
    when nothing is fixed).
    """
    lines = [f"VERTEX_SE2 {k} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f}" for k, p in enumerate(poses)]
    for k in fixed:
        lines.append(f"FIX {k}")
    for i, j, d, info in edges:
        info = np.asarray(info, dtype=float)
        if info.shape != (3, 3):
            raise ValueError(f"edge {i}-{j}: information matrix must be 3x3, got {info.shape}")
        up = [info[0, 0], info[0, 1], info[0, 2], info[1, 1], info[1, 2], info[2, 2]]
        lines.append(f"EDGE_SE2 {i} {j} {d[0]:.9f} {d[1]:.9f} {d[2]:.9f} " + " ".join(f"{v:.9g}" for v in up))
    return "\n".join(lines) + "\n"


def parse_g2o(text: str, source: str = "g2o") -> tuple[np.ndarray, list[tuple[int, int, np.ndarray, np.ndarray]]]:
    """(poses (N, 3), edges) of a 2-D g2o file; errors name the line."""
    verts: dict[int, tuple[float, float, float]] = {}
    edges = []
    for n, line in enumerate(text.splitlines(), 1):
        f = line.split()
        if not f or f[0].startswith("#") or f[0] == "FIX":
            continue
        try:
            if f[0] == "VERTEX_SE2":
                if len(f) != 5:
                    raise ValueError(f"VERTEX_SE2 needs 4 values, got {len(f) - 1}")
                verts[int(f[1])] = (float(f[2]), float(f[3]), float(f[4]))
            elif f[0] == "EDGE_SE2":
                if len(f) != 12:
                    raise ValueError(f"EDGE_SE2 needs 11 values, got {len(f) - 1}")
                v = [float(x) for x in f[3:]]
                info = np.array([[v[3], v[4], v[5]], [v[4], v[6], v[7]], [v[5], v[7], v[8]]])
                edges.append((int(f[1]), int(f[2]), np.array(v[:3]), info))
            else:
                raise ValueError(f"unknown record {f[0]!r}")
        except ValueError as e:
            raise ValueError(f"line {n} of {source}: {e}") from None
    ids = sorted(verts)
    if ids != list(range(len(ids))):
        raise ValueError(f"{source}: vertex ids must be 0..N-1")
    return np.array([verts[k] for k in ids]).reshape(-1, 3), edges
