"""Loop precision / recall and per-submap yaw error of a graph back-end run, against a relations reference.

Diagnostics only: the reference (``evaluation.reference``) is solved from the log's relation file.

Input contract (the graph back-end's extras, ``summary.json["backend_details"]``; a dict under
``summary.json["backend"]`` is read the same way):

- ``anchor_t``: (M,) submap anchor stamps [s]; ``anchor_poses``: (M, 3) optimised anchors [x m, y m, yaw rad];
- ``anchor_end_t`` (optional): (M,) stamp of each submap's last reading [s]; default: the next anchor's stamp;
- ``anchor_odom`` (optional): (M, 3) the raw odometry at each anchor;
- ``loops`` (optional): one entry per loop factor the back-end built,
  ``{"i": int, "j": int (submap indices, j > i), "t_i": float, "t_j": float (anchor stamps, = anchor_t[i],
  anchor_t[j]), "measured": [x, y, yaw] (anchor j in anchor i's frame), "accepted": bool (kept in the final
  solution), "weight": float}``.

Definitions (parameters in ``LoopCriteria``, defaults stated there):

- a loop is *true* when its measured relative pose agrees with the reference's relative pose between the
  two anchor stamps within ``true_xy_m`` (0.3 m, translational norm of ref^-1 measured) and ``true_yaw_rad``
  (5 deg); a loop whose stamps the reference cannot compare (outside its coverage, or in two relation
  components of an unbridged reference) is *unscored* and left out of precision;
- precision = true accepted / scored accepted;
- a submap pair (i, j), i < j, *overlaps* when the reference anchors are within ``overlap_xy_m`` (3 m) and
  ``overlap_yaw_rad`` (30 deg) of each other and the reference path from the end of submap i (``anchor_end_t``
  or the next anchor) to anchor j is at least ``min_separation_m`` (8 m, GraphConfig.loop_min_separation_m's
  default): the pairs a loop search should find. recall = overlapping pairs with at least one true accepted
  loop / overlapping pairs. True accepted loops between pairs that do not overlap are counted beside it, and
  the recall with any relative heading (``recall_any_heading``: revisits in the opposite direction count).
- reach (where the back-end lists its loop queries, ``loop_reach``: ``{"k": query submap, "targets": [old
  submaps searched], "relative": [[x, y, yaw] the running estimate of anchor k in each target's frame],
  "window_xy_m", "window_yaw_rad": the search half-widths, one number or one per target}``): an overlapping
  pair (i, k) was *searched* when query k listed i among its targets, and *in reach* when, besides, the
  reference's relative pose lies inside the window about the running estimate (each translation axis in
  i's frame, and the yaw); ``recall_in_reach`` = query submaps k with a true accepted loop (to any earlier
  submap) / query submaps with at least one overlapping pair in reach (``queries_in_reach``; per query, as
  a search that matches against a local map of all its targets makes one loop).
  The pairs out of reach are the revisits the search could not find whatever it matched (the running
  estimate too far off); those in reach and not found, the ones the matcher or the selection lost.
- per-submap yaw error: |relative yaw between consecutive anchors, estimate minus reference| [deg], median
  and 90th percentile, for the optimised anchors and for the raw odometry (``anchor_odom``, or the
  reference's odometry at the anchor stamps when it was given the log).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any, Optional

import numpy as np

from sonarslam.factors.se2 import between, interpolate_poses, wrap_angle

from .reference import Reference
from sonarslam.errors import SonarslamError


class LoopsError(SonarslamError):
    """A summary whose back-end extras break the contract in the module docstring."""


@dataclass(frozen=True)
class LoopCriteria:
    true_xy_m: float = 0.3
    true_yaw_rad: float = math.radians(5.0)
    overlap_xy_m: float = 3.0
    overlap_yaw_rad: float = math.radians(30.0)
    min_separation_m: float = 8.0


LOOP_KEYS = ("i", "j", "t_i", "t_j", "measured", "accepted", "weight")


def backend_details(summary: dict, source: str = "summary.json") -> dict:
    """The back-end's extras of a run summary (``backend_details``, or ``backend`` when it is a dict)."""
    d = summary.get("backend_details")
    if d is None and isinstance(summary.get("backend"), dict):
        d = summary["backend"]
    if not isinstance(d, dict):
        raise LoopsError(f"{source}: no backend_details (a summary of the graph back-end has them)")
    return d


def _array(d: dict, key: str, source: str, cols: Optional[int], n: Optional[int] = None) -> np.ndarray:
    try:
        a = np.asarray(d[key], dtype=float)
    except (TypeError, ValueError):
        raise LoopsError(f"{source}: backend_details.{key} must be numbers") from None
    want = (n,) if cols is None else (n, cols)
    if a.ndim != len(want) or (cols is not None and a.shape[1] != cols) or (n is not None and len(a) != n):
        shape = "(M,)" if cols is None else f"(M, {cols})"
        raise LoopsError(f"{source}: backend_details.{key} must have shape {shape}"
                         + (f" with M = {n} (len(anchor_t))" if n is not None else "") + f", got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise LoopsError(f"{source}: backend_details.{key} has non-finite values")
    return a


@dataclass(frozen=True)
class Anchors:
    t: np.ndarray               # (M,)
    poses: np.ndarray           # (M, 3)
    end_t: np.ndarray           # (M,)
    odom: Optional[np.ndarray]  # (M, 3) or None


def read_anchors(details: dict, source: str = "summary.json") -> Anchors:
    """Anchor stamps, poses, extents and odometry of the back-end extras, checked against the contract."""
    for k in ("anchor_t", "anchor_poses"):
        if k not in details:
            raise LoopsError(f"{source}: backend_details has no {k} (the graph back-end writes it)")
    t = _array(details, "anchor_t", source, None)
    m = len(t)
    if m < 2:
        raise LoopsError(f"{source}: backend_details.anchor_t needs at least 2 anchors, got {m}")
    if np.any(np.diff(t) <= 0):
        raise LoopsError(f"{source}: backend_details.anchor_t must strictly increase")
    poses = _array(details, "anchor_poses", source, 3, m)
    end_t = (_array(details, "anchor_end_t", source, None, m) if "anchor_end_t" in details
             else np.r_[t[1:], t[-1]])
    odom = _array(details, "anchor_odom", source, 3, m) if "anchor_odom" in details else None
    return Anchors(t, poses, end_t, odom)


def read_loops(details: dict, anchors: Anchors, source: str = "summary.json") -> list[dict]:
    """The loops of the back-end extras, each checked against the contract (keys, j > i, stamps)."""
    loops = details.get("loops")
    if not isinstance(loops, list):
        raise LoopsError(f"{source}: backend_details.loops must be a list of loop entries")
    out = []
    m = len(anchors.t)
    for n, lp in enumerate(loops):
        where = f"{source}: backend_details.loops[{n}]"
        if not isinstance(lp, dict):
            raise LoopsError(f"{where} must be an object with keys {', '.join(LOOP_KEYS)}")
        missing = [k for k in LOOP_KEYS if k not in lp]
        if missing:
            raise LoopsError(f"{where} has no {', '.join(missing)} (needs {', '.join(LOOP_KEYS)})")
        try:
            i, j = int(lp["i"]), int(lp["j"])
            ti, tj, w = float(lp["t_i"]), float(lp["t_j"]), float(lp["weight"])
            z = np.asarray(lp["measured"], dtype=float)
        except (TypeError, ValueError):
            raise LoopsError(f"{where}: i, j must be integers and t_i, t_j, weight, measured numbers") from None
        if not isinstance(lp["accepted"], bool):
            raise LoopsError(f"{where}: accepted must be true or false, got {lp['accepted']!r}")
        if z.shape != (3,) or not np.all(np.isfinite(z)):
            raise LoopsError(f"{where}: measured must be 3 finite numbers [x, y, yaw], got {lp['measured']!r}")
        if not (0 <= i < j < m):
            raise LoopsError(f"{where}: needs 0 <= i < j < {m} (number of anchors), got i = {i}, j = {j}")
        for name, k, tk in (("t_i", i, ti), ("t_j", j, tj)):
            if abs(tk - anchors.t[k]) > 1e-6:
                raise LoopsError(f"{where}: {name} = {tk:.6f} is not anchor_t[{k}] = {anchors.t[k]:.6f}")
        out.append({"i": i, "j": j, "t_i": ti, "t_j": tj, "measured": z, "accepted": lp["accepted"],
                    "weight": w})
    return out


def _ratio(a: int, b: int) -> float:
    return a / b if b else float("nan")


def overlapping_pairs(anchors: Anchors, ref: Reference, criteria: LoopCriteria) -> np.ndarray:
    """(P, 2) submap pairs (i, j), i < j, that overlap by the reference (module docstring)."""
    m = len(anchors.t)
    rp = ref.poses_at(anchors.t)
    comp = ref.component_at(anchors.t)
    path_start = ref.path_at(anchors.t)
    path_end = ref.path_at(anchors.end_t)
    i, j = np.triu_indices(m, k=1)
    ok = (comp[i] >= 0) & (comp[j] >= 0) & (ref.bridged | (comp[i] == comp[j]))
    i, j = i[ok], j[ok]
    d = np.hypot(rp[j, 0] - rp[i, 0], rp[j, 1] - rp[i, 1])
    dyaw = np.abs(wrap_angle(rp[j, 2] - rp[i, 2]))
    sep = path_start[j] - path_end[i]
    keep = (d <= criteria.overlap_xy_m) & (dyaw <= criteria.overlap_yaw_rad) & (sep >= criteria.min_separation_m)
    return np.c_[i[keep], j[keep]].astype(int)


def score_loops(details: dict, ref: Reference, criteria: LoopCriteria = LoopCriteria(),
                source: str = "summary.json") -> dict[str, Any]:
    """Precision, recall and per-loop errors of the back-end's loops (module docstring)."""
    anchors = read_anchors(details, source)
    loops = read_loops(details, anchors, source)
    ti = np.array([lp["t_i"] for lp in loops], dtype=float)
    tj = np.array([lp["t_j"] for lp in loops], dtype=float)
    rel = ref.relative(ti, tj) if loops else np.zeros((0, 3))
    scored = np.all(np.isfinite(rel), axis=1)
    per_loop = []
    err_xy = np.full(len(loops), np.nan)
    err_yaw = np.full(len(loops), np.nan)
    for n, lp in enumerate(loops):
        entry = {"i": lp["i"], "j": lp["j"], "accepted": lp["accepted"], "weight": lp["weight"],
                 "scored": bool(scored[n]), "true": None, "error_xy_m": None, "error_yaw_deg": None}
        if scored[n]:
            e = between(rel[n], lp["measured"])
            err_xy[n], err_yaw[n] = math.hypot(e[0], e[1]), abs(float(wrap_angle(e[2])))
            entry.update(true=bool(err_xy[n] <= criteria.true_xy_m and err_yaw[n] <= criteria.true_yaw_rad),
                         error_xy_m=float(err_xy[n]), error_yaw_deg=math.degrees(err_yaw[n]))
        per_loop.append(entry)
    acc = np.array([lp["accepted"] for lp in loops], dtype=bool)
    true = np.array([bool(e["true"]) for e in per_loop], dtype=bool)
    pair_set = {(int(a), int(b)) for a, b in overlapping_pairs(anchors, ref, criteria)}
    any_heading = replace(criteria, overlap_yaw_rad=math.pi)
    pair_set_any = {(int(a), int(b)) for a, b in overlapping_pairs(anchors, ref, any_heading)}
    found = {(lp["i"], lp["j"]) for lp, t, a in zip(loops, true, acc) if t and a}
    reach = reach_of_pairs(details.get("loop_reach"), pair_set, ref, anchors, source)
    n_acc_scored = int(np.sum(acc & scored))
    n_true_acc = int(np.sum(acc & true))
    acc_err = err_xy[acc & scored]
    return {
        "loops": len(loops), "accepted": int(acc.sum()), "scored": int(scored.sum()),
        "unscored": int(len(loops) - scored.sum()),
        "accepted_scored": n_acc_scored, "true_accepted": n_true_acc,
        "false_accepted": n_acc_scored - n_true_acc,
        "true_rejected": int(np.sum(~acc & true)), "false_rejected": int(np.sum(~acc & scored & ~true)),
        "precision": _ratio(n_true_acc, n_acc_scored),
        "overlapping_pairs": len(pair_set), "overlapping_pairs_found": len(found & pair_set),
        "recall": _ratio(len(found & pair_set), len(pair_set)),
        "true_accepted_pairs_not_overlapping": len(found - pair_set),
        # the same recall with any relative heading (a corridor driven back the other way)
        "overlapping_pairs_any_heading": len(pair_set_any),
        "recall_any_heading": _ratio(len(found & pair_set_any), len(pair_set_any)),
        "accepted_error_xy_m_median": float(np.median(acc_err)) if len(acc_err) else float("nan"),
        **({} if reach is None else {
            "overlapping_pairs_searched": len(reach[0]), "overlapping_pairs_in_reach": len(reach[1]),
            "queries_in_reach": len({k for _, k in reach[1]}),
            "recall_in_reach": _ratio(len({k for _, k in reach[1]} & {k for _, k in found}),
                                      len({k for _, k in reach[1]}))}),
        "criteria": {**asdict(criteria), "true_yaw_deg": math.degrees(criteria.true_yaw_rad),
                     "overlap_yaw_deg": math.degrees(criteria.overlap_yaw_rad)},
        "per_loop": per_loop,
    }


def reach_of_pairs(entries: Optional[list], pairs: set, ref: Reference, anchors: Anchors,
                   source: str = "summary.json") -> Optional[tuple[set, set]]:
    """(searched, in reach): the overlapping ``pairs`` some loop query searched, and those whose reference
    relative pose lay inside its window (module docstring); None when the run lists no ``loop_reach``."""
    if entries is None:
        return None
    if not isinstance(entries, list):
        raise LoopsError(f"{source}: backend_details.loop_reach must be a list of query entries")
    m = len(anchors.t)
    rp = ref.poses_at(anchors.t)
    searched, inside = set(), set()
    for n, e in enumerate(entries):
        where = f"{source}: backend_details.loop_reach[{n}]"
        try:
            k = int(e["k"])
            tg = np.asarray(e["targets"], dtype=int).reshape(-1)
            rel = np.asarray(e["relative"], dtype=float).reshape(len(tg), 3)
            wxy = np.broadcast_to(np.asarray(e["window_xy_m"], dtype=float), tg.shape)
            wyaw = np.broadcast_to(np.asarray(e["window_yaw_rad"], dtype=float), tg.shape)
        except (KeyError, TypeError, ValueError) as exc:
            raise LoopsError(f"{where} must hold k, targets, relative (one [x, y, yaw] per target), window_xy_m "
                             f"and window_yaw_rad (one or one per target): {exc}") from None
        if not 0 <= k < m or np.any((tg < 0) | (tg >= k)):
            raise LoopsError(f"{where}: k must be an anchor index and every target an earlier one (k = {k}, "
                             f"{m} anchors)")
        for q in np.flatnonzero([(int(i), k) in pairs for i in tg]):
            i = int(tg[q])
            searched.add((i, k))
            r = between(rp[i], rp[k])
            if (np.all(np.isfinite(r)) and abs(r[0] - rel[q, 0]) <= wxy[q] and abs(r[1] - rel[q, 1]) <= wxy[q]
                    and abs(float(wrap_angle(r[2] - rel[q, 2]))) <= wyaw[q]):
                inside.add((i, k))
    return searched, inside


def _yaw_stats(est_dyaw: np.ndarray, ref_dyaw: np.ndarray) -> dict:
    e = np.degrees(np.abs(wrap_angle(est_dyaw - ref_dyaw)))
    if len(e) == 0:
        return {"median_deg": float("nan"), "p90_deg": float("nan"), "n": 0}
    return {"median_deg": float(np.median(e)), "p90_deg": float(np.percentile(e, 90)), "n": int(len(e))}


def submap_yaw_errors(details: dict, ref: Reference, source: str = "summary.json") -> dict[str, Any]:
    """Error of the relative yaw between consecutive anchors, optimised and raw odometry vs the reference."""
    a = read_anchors(details, source)
    rel = ref.relative(a.t[:-1], a.t[1:])
    ok = np.all(np.isfinite(rel), axis=1)
    k = np.flatnonzero(ok)
    ref_dyaw = rel[k, 2]
    out: dict[str, Any] = {
        "pairs": int(len(a.t) - 1), "pairs_scored": int(len(k)),
        "optimised": _yaw_stats(a.poses[k + 1, 2] - a.poses[k, 2], ref_dyaw),
    }
    odom, odom_from = a.odom, "anchor_odom"
    if odom is None and ref.odom_t is not None:
        odom, odom_from = interpolate_poses(a.t, ref.odom_t, ref.odom_pose), "the log's odometry (despiked)"
    if odom is not None:
        out["odometry"] = _yaw_stats(odom[k + 1, 2] - odom[k, 2], ref_dyaw)
        out["odometry_from"] = odom_from
    return out


__all__ = ["Anchors", "LoopCriteria", "LoopsError", "backend_details", "overlapping_pairs", "read_anchors",
           "read_loops", "score_loops", "submap_yaw_errors"]
