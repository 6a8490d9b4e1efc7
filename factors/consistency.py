"""Selecting a mutually consistent set of loop candidates: pairwise consistency maximisation (PCM).

After Mangelson, Dominic, Eustice and Vasudevan, "Pairwise Consistent Measurement Set Maximization
for Robust Multi-robot Map Merging" (ICRA 2018), for one robot whose nodes are tied by odometry.

Conventions (those of GTSAM's BetweenFactorPose2 and ``registration.to_between_covariance``): a loop
candidate from node i to node j measures ``z = i_T_j`` (node j's pose in node i's frame, (3,)
[x m, y m, yaw rad]) with covariance ``C`` (3, 3) of a right perturbation, ``z Exp(xi)``, xi ~ N(0, C).

Two candidates (i1 -> j1, z1) and (i2 -> j2, z2) are pairwise consistent when the cycle

    E = z1^-1 (+) T(i1 -> i2) (+) z2 (+) T(j2 -> j1)

(T from the current estimate of the nodes) is near the identity: d^2 = Log(E)^T S^-1 Log(E) <=
``chi2_threshold`` (3 dof; 11.345 is the 0.99 quantile), S the first-order covariance of E from C1, C2
and the odometry between the nodes (``OdometryChain``), computed exactly also when the two odometry
stretches overlap (steps walked twice in opposite directions cancel). The selected set is the largest
group of candidates consistent with each other (a maximum clique of the consistency graph); a false
loop that aliases one corridor door for the next cannot agree with the true loops around it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sonarslam.errors import SonarslamError

# 0.99 quantile of the chi-square distribution with 3 degrees of freedom.
CHI2_3DOF_99 = 11.344866730144373


class ConsistencyError(SonarslamError):
    """Bad input to the consistency check (shapes, non-finite values, node indices out of range)."""


# --- SE(2) on (..., 3) arrays -------------------------------------------------------------------------
def _wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1],
                     _wrap(a[..., 2] + b[..., 2])], axis=-1)


def _inverse(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], _wrap(-a[..., 2])], axis=-1)


def adjoint(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) adjoint of SE(2) poses for tangent vectors (x, y, yaw): T Exp(xi) T^-1 = Exp(Ad(T) xi)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.zeros(a.shape[:-1] + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = c, -s, a[..., 1]
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = s, c, -a[..., 0]
    out[..., 2, 2] = 1.0
    return out


def logmap(a: np.ndarray) -> np.ndarray:
    """(..., 3) tangent vector of SE(2) poses (GTSAM's Pose2::Logmap): (V(yaw)^-1 t, yaw)."""
    a = np.asarray(a, dtype=float)
    th = _wrap(a[..., 2])
    small = np.abs(th) < 1e-9
    ths = np.where(small, 1.0, th)
    sa = np.where(small, 1.0 - th * th / 6.0, np.sin(ths) / ths)        # sin(th) / th
    sb = np.where(small, th / 2.0, (1.0 - np.cos(ths)) / ths)           # (1 - cos(th)) / th
    den = sa * sa + sb * sb
    x = (sa * a[..., 0] + sb * a[..., 1]) / den
    y = (-sb * a[..., 0] + sa * a[..., 1]) / den
    return np.stack([x, y, th], axis=-1)


def _sym(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + np.swapaxes(m, -1, -2))


def _sandwich(a: np.ndarray, m: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """a m b^T for stacks of 3x3 matrices (b = a by default)."""
    return a @ m @ np.swapaxes(a if b is None else b, -1, -2)


# --- odometry between nodes ---------------------------------------------------------------------------
@dataclass(frozen=True)
class OdometryChain:
    """Node poses and the noise of each odometry step, for relative poses between any two nodes.

    ``poses`` (N, 3): the current estimate of every node in one frame (the graph's estimate, or the
    odometry poses before any loop is applied). ``step_covariances`` (N, 3, 3): entry n > 0 is the
    covariance of the step from node n-1 to node n (right perturbation, i.e. in node n's frame, as
    ``OdometryNoise.covariance`` gives it); entry 0 is ignored.

    The covariance of the chain a -> b is Ad(X_b)^-1 [sum over steps k in (a, b] of
    Ad(X_k) Sigma_k Ad(X_k)^T] Ad(X_b)^-T: heading noise early in the chain becomes lateral error later
    (lever arm). The sum is kept as a prefix sum, so any pair costs O(1).
    """

    poses: np.ndarray
    step_covariances: np.ndarray
    prefix: np.ndarray = field(init=False, repr=False)   # (N, 3, 3) world-frame sums over steps 1..n

    def __post_init__(self) -> None:
        p = np.asarray(self.poses, dtype=float)
        c = np.asarray(self.step_covariances, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ConsistencyError(f"poses must be a non-empty (N, 3) array, got shape {p.shape}")
        if c.shape != (len(p), 3, 3):
            raise ConsistencyError(f"step_covariances must have shape ({len(p)}, 3, 3), got {c.shape}")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(c[1:]))):
            raise ConsistencyError("poses and step_covariances must be finite")
        ad = adjoint(p)
        world = _sandwich(ad, c)
        world[0] = 0.0
        prefix = np.cumsum(world, axis=0)
        for name, v in (("poses", p), ("step_covariances", c), ("prefix", prefix)):
            v = np.ascontiguousarray(v)
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @classmethod
    def from_noise(cls, poses: np.ndarray, noise, step_distance_m: np.ndarray | None = None,
                   step_rotation_rad: np.ndarray | None = None) -> "OdometryChain":
        """Step covariances ``noise.covariance(distance_m, rotation_rad)`` (an ``OdometryNoise``) of each
        step; distance and rotation per step (N,) default to those between consecutive ``poses`` (pass
        the odometry's own path length and summed |heading change| between nodes where known)."""
        p = np.asarray(poses, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ConsistencyError(f"poses must be a non-empty (N, 3) array, got shape {p.shape}")
        if step_distance_m is None:
            step_distance_m = np.r_[0.0, np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))]
        if step_rotation_rad is None:
            step_rotation_rad = np.r_[0.0, np.abs(_wrap(np.diff(p[:, 2])))]
        d = np.asarray(step_distance_m, dtype=float)
        r = np.asarray(step_rotation_rad, dtype=float)
        if d.shape != (len(p),) or r.shape != (len(p),):
            raise ConsistencyError(f"step_distance_m and step_rotation_rad must have shape ({len(p)},)")
        cov = np.zeros((len(p), 3, 3))
        for n in range(1, len(p)):
            cov[n] = noise.covariance(float(d[n]), float(r[n]))
        return cls(p, cov)

    def __len__(self) -> int:
        return len(self.poses)

    def _interval(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Sum of the world-frame step terms over steps in (lo, hi] (zero where hi <= lo)."""
        out = self.prefix[np.maximum(hi, lo)] - self.prefix[lo]
        return out

    def relative(self, a, b) -> tuple[np.ndarray, np.ndarray]:
        """Pose of node b in node a's frame (..., 3) and its covariance (..., 3, 3) (right perturbation,
        node b's frame), for node indices ``a``, ``b`` (broadcastable int arrays)."""
        a, b = np.broadcast_arrays(np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64))
        self._check_nodes(a, b)
        pose = _compose(_inverse(self.poses[a]), self.poses[b])
        inv_b = adjoint(_inverse(self.poses[b]))
        cov = _sandwich(inv_b, self._interval(np.minimum(a, b), np.maximum(a, b)))
        return pose, _sym(cov)

    def _check_nodes(self, *idx: np.ndarray) -> None:
        for v in idx:
            if v.size and (v.min() < 0 or v.max() >= len(self.poses)):
                raise ConsistencyError(f"node indices must be in [0, {len(self.poses) - 1}], "
                                       f"got {int(v.min())}..{int(v.max())}")


# --- the checks ---------------------------------------------------------------------------------------
def _check_candidates(i, j, z, cov, chain: OdometryChain):
    if not isinstance(chain, OdometryChain):
        raise ConsistencyError(f"chain must be an OdometryChain, got {type(chain).__name__}")
    i = np.asarray(i)
    j = np.asarray(j)
    if i.ndim != 1 or j.shape != i.shape or not (np.issubdtype(i.dtype, np.integer) or i.size == 0) \
            or not (np.issubdtype(j.dtype, np.integer) or j.size == 0):
        raise ConsistencyError(f"i and j must be equal-length 1-D integer arrays, got {i.shape} {i.dtype}, "
                               f"{j.shape} {j.dtype}")
    i = i.astype(np.int64)
    j = j.astype(np.int64)
    k = len(i)
    z = np.asarray(z, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if k == 0 and z.size == 0 and cov.size == 0:
        z, cov = z.reshape(0, 3), cov.reshape(0, 3, 3)
    if z.shape != (k, 3) or cov.shape != (k, 3, 3):
        raise ConsistencyError(f"z must be ({k}, 3) and cov ({k}, 3, 3), got {z.shape} and {cov.shape}")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(cov))):
        raise ConsistencyError("z and cov must be finite")
    chain._check_nodes(i, j)
    return i, j, z, cov


def _mahalanobis2(e: np.ndarray, s: np.ndarray) -> np.ndarray:
    s = _sym(s)
    try:
        sol = np.linalg.solve(s, e[..., None])[..., 0]
    except np.linalg.LinAlgError as exc:
        raise ConsistencyError("a cycle covariance is singular: give every candidate a positive-definite "
                               "covariance") from exc
    return np.einsum("...i,...i->...", e, sol)


def odometry_consistency(i, j, z, cov, chain: OdometryChain) -> np.ndarray:
    """(K,) squared Mahalanobis distance of each candidate from the odometry chain between its nodes:
    Log(z^-1 T(i -> j)) with covariance Ad(E^-1) C Ad(E^-1)^T + cov(T(i -> j)). Judges a lone loop
    (3 dof: compare with ``CHI2_3DOF_99``); permissive after long stretches, as odometry is."""
    i, j, z, cov = _check_candidates(i, j, z, cov, chain)
    if len(i) == 0:
        return np.zeros(0)
    t, ct = chain.relative(i, j)
    e = _compose(_inverse(z), t)
    a = adjoint(_inverse(e))
    return _mahalanobis2(logmap(e), _sandwich(a, cov) + ct)


def pairwise_consistency(i, j, z, cov, chain: OdometryChain, known: np.ndarray | None = None) -> np.ndarray:
    """(K, K) symmetric squared Mahalanobis distances of every pair's cycle (diagonal 0); see the module
    docstring. Vectorised over pairs; (p, q) is computed with p < q as candidates 1 and 2.

    ``known`` (K0, K0), K0 <= K: the distances of the first K0 candidates from an earlier call, reused
    (only pairs with a candidate >= K0 are computed). Valid while those candidates and the poses and step
    covariances of their nodes are unchanged, e.g. a chain over odometry anchors that only grows.
    """
    i, j, z, cov = _check_candidates(i, j, z, cov, chain)
    k = len(i)
    out = np.zeros((k, k))
    k0 = 0
    if known is not None:
        known = np.asarray(known, dtype=float)
        k0 = known.shape[0] if known.ndim == 2 else -1
        if known.shape != (k0, k0) or k0 > k or not np.all(np.isfinite(known)):
            raise ConsistencyError(f"known must be a finite (K0, K0) array with K0 <= {k}, got shape {known.shape}")
        out[:k0, :k0] = known
    if k < 2:
        return out
    p, q = np.triu_indices(k, 1)
    new = q >= k0
    p, q = p[new], q[new]
    if len(p) == 0:
        return out
    i1, j1, z1, c1 = i[p], j[p], z[p], cov[p]
    i2, j2, z2, c2 = i[q], j[q], z[q], cov[q]
    x = chain.poses
    t12 = _compose(_inverse(x[i1]), x[i2])
    t21 = _compose(_inverse(x[j2]), x[j1])
    cyc = _compose(_compose(_compose(_inverse(z1), t12), z2), t21)
    # measurements
    s = _sandwich(adjoint(_inverse(cyc)), c1) + _sandwich(adjoint(_inverse(t21)), c2)
    # odometry: chain i1 -> i2 enters through P = Ad(X_i2 z2 T21)^-1, chain j2 -> j1 through
    # Q = Ad(X_j1)^-1; steps in both stretches are correlated (the same noise) with sign s12 * s21
    pm = adjoint(_inverse(_compose(_compose(x[i2], z2), t21)))
    qm = adjoint(_inverse(x[j1]))
    lo12, hi12 = np.minimum(i1, i2), np.maximum(i1, i2)
    lo21, hi21 = np.minimum(j1, j2), np.maximum(j1, j2)
    s12 = np.sign(i2 - i1)
    s21 = np.sign(j1 - j2)
    m12 = chain._interval(lo12, hi12)
    m21 = chain._interval(lo21, hi21)
    lo_b, hi_b = np.maximum(lo12, lo21), np.minimum(hi12, hi21)
    mb = chain._interval(lo_b, hi_b) * (s12 * s21)[:, None, None]
    cross = _sandwich(pm, mb, qm)
    s = s + _sandwich(pm, m12) + _sandwich(qm, m21) + cross + np.swapaxes(cross, -1, -2)
    d2 = _mahalanobis2(logmap(cyc), s)
    out[p, q] = d2
    out[q, p] = d2
    return out


# --- maximum clique -----------------------------------------------------------------------------------
def _bits(x: int):
    while x:
        low = x & -x
        yield low.bit_length() - 1
        x ^= low


def _greedy_colouring_bound(nbr: list[int], k: int) -> int:
    """Colours of a greedy colouring (largest degree first): an upper bound on the clique size."""
    order = sorted(range(k), key=lambda v: (-nbr[v].bit_count(), v))
    colour = {}
    for v in order:
        used = {colour[u] for u in _bits(nbr[v]) if u in colour}
        c = 0
        while c in used:
            c += 1
        colour[v] = c
    return (max(colour.values()) + 1) if colour else 0


def max_clique(adjacency: np.ndarray, weights: np.ndarray | None = None,
               max_calls: int = 200_000) -> tuple[np.ndarray, bool, int]:
    """A maximum clique of the graph ``adjacency`` (K, K) bool (symmetric; the diagonal is ignored).

    Among maximum cliques the one with the smallest sum of ``weights`` (K, K) over its pairs wins
    (e.g. the cycles' d^2: the most mutually consistent group), then the lexicographically smallest
    sorted index list. Exact (Bron-Kerbosch with Tomita pivots, branches that cannot reach the best
    size pruned) unless more than ``max_calls`` recursive calls are needed; then the best clique found
    so far (at least a greedy one) is returned. Returns (sorted int64 indices, exact, upper bound on the
    maximum clique size: the clique's size when exact, else a greedy colouring's colour count).
    """
    a = np.asarray(adjacency, dtype=bool)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ConsistencyError(f"adjacency must be a square (K, K) array, got shape {a.shape}")
    if not np.array_equal(a, a.T):
        raise ConsistencyError("adjacency must be symmetric")
    k = a.shape[0]
    w = np.zeros((k, k)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (k, k) or not np.all(np.isfinite(w)):
        raise ConsistencyError(f"weights must be a finite ({k}, {k}) array")
    if k == 0:
        return np.zeros(0, dtype=np.int64), True, 0
    nbr = []
    for v in range(k):
        row = a[v].copy()
        row[v] = False
        nbr.append(int(sum(1 << int(u) for u in np.flatnonzero(row))))

    def rank(clique: tuple[int, ...]):
        idx = np.array(clique, dtype=np.int64)
        tw = float(w[np.ix_(idx, idx)][np.triu_indices(len(idx), 1)].sum()) if len(idx) > 1 else 0.0
        return (-len(clique), tw, clique)

    # greedy seed from the 16 best-connected vertices: repeatedly add the candidate with most
    # neighbours among the remaining candidates
    best = None
    for start in sorted(range(k), key=lambda v: (-nbr[v].bit_count(), v))[:16]:
        r, p = [start], nbr[start]
        while p:
            v = max(_bits(p), key=lambda u: ((nbr[u] & p).bit_count(), -u))
            r.append(v)
            p &= nbr[v]
        c = tuple(sorted(r))
        if best is None or rank(c) < rank(best):
            best = c
    best_rank = rank(best)
    calls = 0
    exhausted = False

    def expand(r: list[int], p: int, x: int) -> None:
        nonlocal best, best_rank, calls, exhausted
        calls += 1
        if calls > max_calls:
            exhausted = True
            return
        if p == 0:
            if x == 0 and len(r) >= len(best):
                c = tuple(sorted(r))
                rc = rank(c)
                if rc < best_rank:
                    best, best_rank = c, rc
            return
        if len(r) + p.bit_count() < len(best):
            return
        px = p | x
        u = max(_bits(px), key=lambda v: ((p & nbr[v]).bit_count(), -v))
        for v in _bits(p & ~nbr[u]):
            if exhausted or len(r) + p.bit_count() < len(best):
                return
            expand(r + [v], p & nbr[v], x & nbr[v])
            p &= ~(1 << v)
            x |= 1 << v

    expand([], (1 << k) - 1, 0)
    exact = not exhausted
    bound = len(best) if exact else _greedy_colouring_bound(nbr, k)
    return np.array(best, dtype=np.int64), exact, int(bound)


@dataclass(frozen=True)
class ConsistentSet:
    """The selected loop candidates and what the selection saw."""

    indices: np.ndarray        # (M,) int64 sorted: candidates kept
    distances: np.ndarray      # (K, K) d^2 of every pair's cycle (diagonal 0)
    adjacency: np.ndarray      # (K, K) bool: d^2 <= threshold (diagonal False)
    odometry_d2: np.ndarray    # (K,) each candidate against the odometry between its nodes
    exact: bool                # the clique is a maximum clique (search finished within max_calls)
    upper_bound: int           # no consistent set (among the candidates eligible) is larger


def select_consistent(i, j, z, cov, chain: OdometryChain, chi2_threshold: float = CHI2_3DOF_99,
                      odometry_threshold: float | None = None, max_calls: int = 200_000,
                      known_distances: np.ndarray | None = None) -> ConsistentSet:
    """PCM: the largest set of loop candidates pairwise consistent with each other.

    ``i``, ``j`` (K,) node indices into ``chain``; ``z`` (K, 3) = i_T_j; ``cov`` (K, 3, 3) right-
    perturbation covariances; ``chain``: ``OdometryChain`` of the current estimate. Pairs with cycle
    d^2 <= ``chi2_threshold`` are consistent. ``odometry_threshold`` (e.g. ``CHI2_3DOF_99``) also drops
    every candidate whose own d^2 against odometry exceeds it before the clique (None: PCM as
    published, a lone candidate is always kept). Ties between equally large sets: smallest summed
    pairwise d^2, then smallest indices (``max_clique``). ``known_distances``: the ``distances`` of an
    earlier result over the first K0 candidates, reused (see ``pairwise_consistency``'s ``known``).
    """
    if not (np.isfinite(chi2_threshold) and chi2_threshold > 0):
        raise ConsistencyError(f"chi2_threshold must be > 0, got {chi2_threshold}")
    if odometry_threshold is not None and not (np.isfinite(odometry_threshold) and odometry_threshold > 0):
        raise ConsistencyError(f"odometry_threshold must be None or > 0, got {odometry_threshold}")
    d2 = pairwise_consistency(i, j, z, cov, chain, known=known_distances)
    od = odometry_consistency(i, j, z, cov, chain)
    k = len(od)
    adj = d2 <= chi2_threshold
    np.fill_diagonal(adj, False)
    eligible = np.ones(k, bool) if odometry_threshold is None else od <= odometry_threshold
    sub = np.flatnonzero(eligible)
    idx, exact, bound = max_clique(adj[np.ix_(sub, sub)], d2[np.ix_(sub, sub)], max_calls)
    return ConsistentSet(sub[idx], d2, adj, od, exact, bound)
