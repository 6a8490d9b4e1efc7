"""Kuemmerle et al. 2009 relation files and the relation error of an estimated trajectory.

A relation file (``intel.relations``, ``aces.relations``, ``fr079.relations`` of the Freiburg SLAM
benchmark) has one relation per line, 8 whitespace-separated numbers::

    t1 t2 dx dy dz droll dpitch dyaw

the pose at stamp t2 expressed in the frame of the pose at stamp t1 (metres, radians, seconds). In 2-D
only dx, dy and dyaw are used; dz, droll and dpitch are kept (they are 0 in every Freiburg file).
Blank lines and ``#`` comments are skipped. Rules (a broken one raises ``RelationsError`` naming the file,
the line and the rule): exactly 8 columns, every field a finite number, t1 != t2. The relations need not
be sorted and t2 may precede t1 (intel.relations has 6 such lines): a relation is a pair of poses, not a
step in time.

The metric (Kuemmerle 2009, eq. 2 with unit weights): for every relation, the error
``delta_ij^-1 (x_i^-1 x_j)`` between the reference relative motion and the estimated one, where the
estimate's poses at t1 and t2 are looked up by linear interpolation of the estimate (``poses_at``);
reported as mean +- std of the translational norm [m] and of the absolute rotation [deg]. Relations with a
stamp outside the estimate's time span are not scored and are counted (``n_outside``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarslam.pipeline.formats import is_number

from sonarslam.factors.se2 import between, interpolate_poses, wrap_angle
from sonarslam.errors import PATH_ERRORS, SonarslamError, path_error_text


class RelationsError(SonarslamError):
    """A malformed relation file or an estimate the relations cannot be looked up in."""


@dataclass(frozen=True)
class Relations:
    """The relations of one file: stamps (K,), motions (K, 3) [dx m, dy m, dyaw rad], the source."""
    t1: np.ndarray
    t2: np.ndarray
    motion: np.ndarray
    source: str
    # dz [m], droll [rad], dpitch [rad] per relation (K, 3): unused in 2-D, kept for completeness
    out_of_plane: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t1)


def parse_relations(text: str, source: str = "relations") -> Relations:
    """Parse the text of a relation file; ``source`` names it in error messages."""
    rows: list[list[float]] = []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        f = s.split()
        if len(f) != 8:
            raise RelationsError(f"line {n} of {source}: a relation needs 8 columns "
                                 f"(t1 t2 dx dy dz droll dpitch dyaw), got {len(f)}: {line.strip()!r}")
        try:
            v = [float(x) for x in f]
        except ValueError:
            bad = next(x for x in f if not is_number(x))
            raise RelationsError(f"line {n} of {source}: {bad!r} is not a number") from None
        names = ("t1", "t2", "dx", "dy", "dz", "droll", "dpitch", "dyaw")
        for name, x in zip(names, v):
            if not math.isfinite(x):
                raise RelationsError(f"line {n} of {source}: {name} = {x} is not finite")
        if v[0] == v[1]:
            raise RelationsError(f"line {n} of {source}: t1 = t2 = {v[0]:.6f}; a relation needs two "
                                 f"different stamps")
        rows.append(v)
    if not rows:
        raise RelationsError(f"{source}: no relations (empty file)")
    a = np.array(rows, dtype=float)
    return Relations(a[:, 0], a[:, 1], a[:, [2, 3, 7]], source, a[:, [4, 5, 6]])



def load_relations(path: str | Path) -> Relations:
    """Read and parse a relation file."""
    p = Path(path)
    if not p.exists():
        raise RelationsError(f"relation file {p} does not exist")
    try:
        text = p.read_text(encoding="utf-8")
    except PATH_ERRORS as e:
        raise RelationsError(f"relation file {p}: {path_error_text(e)}") from None
    except UnicodeDecodeError as e:
        raise RelationsError(f"relation file {p} is not text: {e}") from None
    return parse_relations(text, str(p))


def _check_estimate(t_est: np.ndarray, poses_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_est, dtype=float).reshape(-1)
    p = np.asarray(poses_est, dtype=float)
    if p.shape != (len(t), 3):
        raise RelationsError(f"estimate: poses must have shape ({len(t)}, 3) to match the stamps, got {p.shape}")
    if len(t) < 2:
        raise RelationsError(f"estimate: need at least 2 poses to interpolate, got {len(t)}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        k = int(np.flatnonzero(~(np.isfinite(t) & np.all(np.isfinite(p), axis=1)))[0])
        raise RelationsError(f"estimate: pose {k} (t = {t[k]}) is not finite")
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.flatnonzero(d <= 0)[0]) + 1
        raise RelationsError(f"estimate: stamps must strictly increase for the lookup, but stamp {k} "
                             f"({t[k]:.6f}) follows {t[k - 1]:.6f}")
    return t, p


def poses_at(t_query: np.ndarray, t_est: np.ndarray, poses_est: np.ndarray) -> np.ndarray:
    """The estimate's poses at ``t_query`` (K,) by linear interpolation (x, y, and the yaw unwrapped along
    the estimate, ``factors.se2.interpolate_poses``).

    The estimate's stamps must strictly increase; a query outside [t_est[0], t_est[-1]] is an error
    (callers mask those first, see ``inside``): extrapolating a trajectory would invent poses.
    """
    t, p = _check_estimate(t_est, poses_est)
    q = np.asarray(t_query, dtype=float).reshape(-1)
    out = (q < t[0]) | (q > t[-1])
    if np.any(out):
        k = int(np.flatnonzero(out)[0])
        raise RelationsError(f"query stamp {q[k]:.6f} is outside the estimate's span "
                             f"[{t[0]:.6f}, {t[-1]:.6f}]")
    return interpolate_poses(q, t, p)


def inside(rel: Relations, t_est: np.ndarray) -> np.ndarray:
    """(K,) bool: both stamps of the relation inside the estimate's time span."""
    t = np.asarray(t_est, dtype=float).reshape(-1)
    lo, hi = t[0], t[-1]
    return (rel.t1 >= lo) & (rel.t1 <= hi) & (rel.t2 >= lo) & (rel.t2 <= hi)


@dataclass(frozen=True)
class RelationErrors:
    """Per-relation errors of one estimate (only the relations inside its span) and their summary."""
    index: np.ndarray          # (M,) index into the file's relations of each scored relation
    trans_m: np.ndarray        # (M,) translational error [m]
    rot_deg: np.ndarray        # (M,) absolute rotational error [deg]
    n_total: int               # relations in the file
    source: str

    @property
    def n(self) -> int:
        return len(self.index)

    @property
    def n_outside(self) -> int:
        return self.n_total - self.n

    def summary(self) -> dict:
        """mean +- std (population std, as Kuemmerle's tool) of both errors, and the counts."""
        if self.n == 0:
            nan = float("nan")
            return {"trans_mean_m": nan, "trans_std_m": nan, "rot_mean_deg": nan, "rot_std_deg": nan,
                    "n": 0, "n_outside": self.n_outside}
        return {"trans_mean_m": float(self.trans_m.mean()), "trans_std_m": float(self.trans_m.std()),
                "rot_mean_deg": float(self.rot_deg.mean()), "rot_std_deg": float(self.rot_deg.std()),
                "n": self.n, "n_outside": self.n_outside}

    def as_dict(self) -> dict:
        return {**self.summary(), "source": self.source}


def relation_errors(rel: Relations, t_est: np.ndarray, poses_est: np.ndarray) -> RelationErrors:
    """Score an estimated trajectory (stamps (N,), poses (N, 3)) against the relations."""
    t, p = _check_estimate(t_est, poses_est)
    ok = inside(rel, t)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return RelationErrors(idx, np.zeros(0), np.zeros(0), len(rel), rel.source)
    a = poses_at(rel.t1[idx], t, p)
    b = poses_at(rel.t2[idx], t, p)
    err = between(rel.motion[idx], between(a, b))
    return RelationErrors(idx, np.hypot(err[:, 0], err[:, 1]), np.degrees(np.abs(wrap_angle(err[:, 2]))),
                          len(rel), rel.source)


__all__ = ["RelationErrors", "Relations", "RelationsError", "inside", "load_relations", "parse_relations",
           "poses_at", "relation_errors"]
