"""A 2-D world of wall segments: the simulator's ground truth.

World file format (YAML, metres, the world frame is REP-103: x forward/east, y left/north)::

    name: my-corridor            # optional; defaults to the file's stem
    segments:                    # required, non-empty: one wall segment per entry
      - [0.0, -1.35, 14.8, -1.35]    # [x0, y0, x1, y1], four finite numbers, x0,y0 != x1,y1
      - [0.0,  1.35, 14.8,  1.35]

Nothing else is allowed at the top level (a typo must not be ignored silently). Walls are infinitely
thin and two-sided; a solid object is drawn as its outline. The same format is read by the C++ robot
server's simulated plant, so keep it to these two keys.

A Recording made by the simulator carries ``metadata["world"] = World.to_metadata()``
(``{"name": ..., "segments": [[x0, y0, x1, y1], ...]}``) so the truth can be rebuilt from the file.

Two services for the rest of the project:

- ``World.cast(origins, angles, max_range_m)``: vectorised ray casting (first wall hit, its
  incidence angle and which segment);
- ``World.raster(cell_size_m, margin_m)``: the ground-truth occupancy raster on the grid's global
  lattice: cell (i, j) covers x in [i*c, (i+1)*c), y in [j*c, (j+1)*c); the array is (ny, nx) with
  row = y index (row 0 = lowest y) and element [0, 0] is global cell ``offset = (i0, j0)``.
  A cell is occupied when a wall segment passes through its interior or along it (exact traversal,
  not sampling).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sonarslam.errors import SonarslamError


class WorldError(SonarslamError):
    """A bad world file or world description; the message names the source, the entry and the rule."""


# Rays whose hit lies closer than this to their origin are ignored: a multipath ray starts on the wall it
# was reflected by and must not hit that wall again at distance ~1e-16.
_MIN_HIT_M = 1e-6
# Rays are cast against segments in chunks so that a (chunk x segments) temporary stays around 4 M entries.
_PAIRS_PER_CHUNK = 4_000_000


@dataclass(frozen=True)
class World:
    """Wall segments ``(K, 4)`` [x0, y0, x1, y1] in metres, and a name."""

    segments: np.ndarray
    name: str = "world"

    def __post_init__(self) -> None:
        seg = np.asarray(self.segments, dtype=float)
        if seg.ndim != 2 or seg.shape[1] != 4:
            raise WorldError(f"world {self.name!r}: segments must have shape (K, 4), got {seg.shape}")
        if len(seg) == 0:
            raise WorldError(f"world {self.name!r}: a world needs at least one segment")
        if not np.all(np.isfinite(seg)):
            bad = int(np.flatnonzero(~np.isfinite(seg).all(axis=1))[0])
            raise WorldError(f"world {self.name!r}: segments[{bad}] = {seg[bad].tolist()} must be finite")
        length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
        if np.any(length <= 0):
            bad = int(np.flatnonzero(length <= 0)[0])
            raise WorldError(f"world {self.name!r}: segments[{bad}] = {seg[bad].tolist()} has zero length")
        seg.setflags(write=False)
        object.__setattr__(self, "segments", seg)

    # --- construction and I/O --------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Any, source: str = "world") -> "World":
        """Build from the world-file mapping; errors name ``source`` and the offending entry."""
        if not isinstance(d, dict):
            raise WorldError(f"{source}: the top level must be a mapping with 'segments', "
                             f"got {type(d).__name__}")
        unknown = set(d) - {"name", "segments"}
        if unknown:
            raise WorldError(f"{source}: unknown top-level keys {sorted(map(str, unknown))} "
                             f"(allowed: name, segments)")
        if "segments" not in d:
            raise WorldError(f"{source}: missing 'segments' (a list of [x0, y0, x1, y1])")
        segs = d["segments"]
        if not isinstance(segs, list) or not segs:
            raise WorldError(f"{source}: 'segments' must be a non-empty list of [x0, y0, x1, y1]")
        rows = []
        for k, s in enumerate(segs):
            if not isinstance(s, (list, tuple)) or len(s) != 4:
                raise WorldError(f"{source}: segments[{k}] = {s!r} must be a list of 4 numbers "
                                 f"[x0, y0, x1, y1]")
            try:
                row = [float(v) for v in s]
            except (TypeError, ValueError):
                raise WorldError(f"{source}: segments[{k}] = {s!r}: every entry must be a number") from None
            if isinstance(s[0], bool) or any(isinstance(v, bool) for v in s):
                raise WorldError(f"{source}: segments[{k}] = {s!r}: every entry must be a number")
            if not all(np.isfinite(row)):
                raise WorldError(f"{source}: segments[{k}] = {s!r}: coordinates must be finite")
            if row[0] == row[2] and row[1] == row[3]:
                raise WorldError(f"{source}: segments[{k}] = {s!r} has zero length")
            rows.append(row)
        name = d.get("name", Path(source).stem if source != "world" else "world")
        if not isinstance(name, str) or not name:
            raise WorldError(f"{source}: 'name' must be a non-empty string, got {name!r}")
        return cls(np.array(rows, dtype=float), name)

    @classmethod
    def load(cls, path: str | Path) -> "World":
        """Read a world YAML file (see the module docstring)."""
        from sonarslam.pipeline.yaml_file import load_yaml_file
        p = Path(path)
        d = load_yaml_file(p, "world file", WorldError)
        return cls.from_dict(d, str(p))

    def to_dict(self) -> dict[str, Any]:
        """The world-file mapping (plain floats, so it serialises to YAML and JSON)."""
        return {"name": self.name, "segments": [[float(v) for v in row] for row in self.segments]}

    def to_yaml(self) -> str:
        """World-file text, one segment per line."""
        lines = [f"name: {json.dumps(self.name)}", "segments:"]   # a JSON string is a valid YAML scalar
        lines += [f"  - [{', '.join(repr(float(v)) for v in row)}]" for row in self.segments]
        return "\n".join(lines) + "\n"

    def to_metadata(self) -> dict[str, Any]:
        """The dict stored in ``Recording.metadata["world"]``."""
        return self.to_dict()

    @classmethod
    def from_metadata(cls, meta: Any, source: str = "metadata['world']") -> "World":
        """Inverse of ``to_metadata`` (accepts the world-file mapping, e.g. decoded from JSON)."""
        return cls.from_dict(meta, source)

    # --- geometry ---------------------------------------------------------------------------------
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of all segment end points."""
        s = self.segments
        xs, ys = s[:, [0, 2]], s[:, [1, 3]]
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())

    def cast(self, origins: np.ndarray, angles: np.ndarray, max_range_m: float | np.ndarray = np.inf
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First wall hit of each ray.

        origins (N, 2) [m], angles (N,) [rad, world frame]; ``max_range_m`` scalar or (N,): hits farther
        away count as no hit. Returns ``range_m`` (N,) (inf = no hit), ``incidence_rad`` (N,) the angle
        between the ray and the wall's normal at the hit, in [0, pi/2] (NaN = no hit), and
        ``segment_index`` (N,) int64 (-1 = no hit).
        """
        origins = np.asarray(origins, dtype=float).reshape(-1, 2)
        angles = np.asarray(angles, dtype=float).reshape(-1)
        n = len(origins)
        if len(angles) != n:
            raise WorldError(f"cast: {n} origins but {len(angles)} angles")
        max_r = np.broadcast_to(np.asarray(max_range_m, dtype=float), (n,))
        out_r = np.full(n, np.inf)
        out_inc = np.full(n, np.nan)
        out_k = np.full(n, -1, dtype=np.int64)
        if n == 0:
            return out_r, out_inc, out_k
        seg = self.segments
        p = seg[:, :2]
        e = seg[:, 2:] - seg[:, :2]
        e_len = np.hypot(e[:, 0], e[:, 1])
        seg_lo = np.minimum(seg[:, :2], seg[:, 2:])
        seg_hi = np.maximum(seg[:, :2], seg[:, 2:])
        chunk = max(1, _PAIRS_PER_CHUNK // len(seg))
        for a in range(0, n, chunk):
            b = min(n, a + chunk)
            o = origins[a:b]
            mr = max_r[a:b]
            # Cull segments outside the box the chunk's rays can reach (chunks of time-ordered readings
            # are spatially local, so this keeps a handful of the world's segments).
            reach = float(np.max(mr)) if np.all(np.isfinite(mr)) else np.inf
            if np.isfinite(reach):
                lo = o.min(axis=0) - reach
                hi = o.max(axis=0) + reach
                keep = np.flatnonzero(np.all(seg_hi >= lo, axis=1) & np.all(seg_lo <= hi, axis=1))
            else:
                keep = np.arange(len(seg))
            if len(keep) == 0:
                continue
            d = np.stack([np.cos(angles[a:b]), np.sin(angles[a:b])], axis=1)
            pk, ek = p[keep], e[keep]
            # o + t d = p + u e  ->  t = cross(p - o, e) / cross(d, e), u = cross(p - o, d) / cross(d, e)
            w0 = pk[None, :, 0] - o[:, None, 0]
            w1 = pk[None, :, 1] - o[:, None, 1]
            den = d[:, None, 0] * ek[None, :, 1] - d[:, None, 1] * ek[None, :, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (w0 * ek[None, :, 1] - w1 * ek[None, :, 0]) / den
                u = (w0 * d[:, None, 1] - w1 * d[:, None, 0]) / den
            ok = (den != 0) & (t > _MIN_HIT_M) & (u >= 0.0) & (u <= 1.0) & (t <= mr[:, None])
            t = np.where(ok, t, np.inf)
            best = np.argmin(t, axis=1)
            rows = np.arange(b - a)
            tb = t[rows, best]
            hit = np.isfinite(tb)
            out_r[a:b] = tb
            kb = keep[best]
            out_k[a:b] = np.where(hit, kb, -1)
            # |cross(d, e)| / |e| = |sin(angle between ray and wall)| = cos(incidence)
            cos_inc = np.abs(den[rows, best]) / e_len[kb]
            out_inc[a:b] = np.where(hit, np.arccos(np.clip(cos_inc, 0.0, 1.0)), np.nan)
        return out_r, out_inc, out_k

    def raster(self, cell_size_m: float, margin_m: float = 0.0) -> tuple[np.ndarray, tuple[int, int]]:
        """Ground-truth occupancy on the global lattice of ``cell_size_m``.

        Returns ``occupied`` (ny, nx) bool and ``offset`` (i0, j0), the global index of element [0, 0]
        (see the module docstring). The array covers the world's bounds grown by ``margin_m``.
        """
        c = float(cell_size_m)
        if not (np.isfinite(c) and c > 0):
            raise WorldError(f"raster: cell_size_m must be positive and finite, got {cell_size_m}")
        if not (np.isfinite(margin_m) and margin_m >= 0):
            raise WorldError(f"raster: margin_m must be >= 0 and finite, got {margin_m}")
        xmin, ymin, xmax, ymax = self.bounds()
        i0 = int(np.floor((xmin - margin_m) / c))
        j0 = int(np.floor((ymin - margin_m) / c))
        i1 = int(np.floor((xmax + margin_m) / c))
        j1 = int(np.floor((ymax + margin_m) / c))
        occ = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=bool)
        for x0, y0, x1, y1 in self.segments:
            # Parameters where the segment crosses grid lines; between two consecutive crossings the
            # segment stays inside one cell, which the midpoint identifies exactly.
            ts = [np.array([0.0, 1.0])]
            for q0, q1 in ((x0, x1), (y0, y1)):
                if q1 != q0:
                    k_lo, k_hi = np.floor(min(q0, q1) / c), np.floor(max(q0, q1) / c)
                    lines = np.arange(k_lo + 1, k_hi + 1) * c
                    ts.append((lines - q0) / (q1 - q0))
            t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
            tm = np.concatenate([(t[:-1] + t[1:]) / 2, [0.0, 1.0]])
            xs = x0 + tm * (x1 - x0)
            ys = y0 + tm * (y1 - y0)
            ii = np.floor(xs / c).astype(np.int64) - i0
            jj = np.floor(ys / c).astype(np.int64) - j0
            occ[jj, ii] = True
        return occ, (i0, j0)

