"""A virtual sonar ring from laser scans: what each sonar of a ring would have read.

For every scan and every sensor of the ring, the virtual reading is the distance from the sensor to the
nearest laser return that lies inside the sensor's cone (|bearing off the acoustic axis| <= beam half
angle, seen from the sensor's own position), or NaN (no echo) when no return lies inside the cone within
the sensor's maximum range. The cone is evaluated in the robot frame: returns are first moved from the
laser frame into the robot frame with the laser's mounting pose (``laser_pose`` [x m, y m, yaw rad] in
base_link), so a laser mounted 0.04 m forward (fr079) is handled exactly.

What counts as a laser return: a finite range with ``laser_range_min_m <= r < laser_range_max_m``
(sensor_msgs/LaserScan: values outside [range_min, range_max] are invalid; the SICK scanners of the
Freiburg logs report 81.9 m for "no return", so the callers pass 80 m). A beam with no return says
"nothing along this ray"; a NaN/too-short beam says nothing at all. A cone with no return but with an
invalid (NaN or too short) beam inside it is not a "no echo": that reading is rejected and counted
(``cone_invalid_laser``), because claiming free space would be a lie.

Laser field of view: a sonar whose cone is partly outside the laser's field of view (the +-90 deg side
sonars of ``pioneer-front8`` against a 180 deg laser) only sees the covered part; its coverage fraction is
reported by ``cone_coverage``. A sensor with zero coverage would produce only false "no echo" readings, so
``laser_to_readings`` drops its readings and counts them (``outside_laser_fov``).
"""
from __future__ import annotations

import numpy as np

from .recording import Ring
from sonarslam.factors.se2 import wrap_angle

# Scans processed per batch: bounds the (batch, beams, sensors) temporaries to a few tens of MB.
_SCAN_CHUNK = 1024


def _nearest_in_cones_numpy(rx: np.ndarray, ry: np.ndarray, valid: np.ndarray, sens: np.ndarray,
                            half: np.ndarray, rmax: np.ndarray) -> np.ndarray:
    """(n, S) distance from each sensor to the nearest valid return (robot frame, ``rx``, ``ry`` (n, B))
    inside its cone and range, inf where none: every (scan, beam, sensor) at once."""
    dx = rx[..., None] - sens[:, 0]
    dy = ry[..., None] - sens[:, 1]
    dist = np.hypot(dx, dy)
    off = np.abs(wrap_angle(np.arctan2(dy, dx) - sens[:, 2]))
    inside = valid[..., None] & (off <= half) & (dist <= rmax)
    return np.where(inside, dist, np.inf).min(axis=1)


try:                                   # compiled where numba is installed (its own module: see there)
    from ._virtual_ring_numba import nearest_in_cones as _nearest_in_cones
except ImportError:                    # pragma: no cover - exercised where numba is absent
    _nearest_in_cones = _nearest_in_cones_numpy


def virtual_ranges(ranges_m: np.ndarray, beam_angles_rad: np.ndarray, laser_pose: np.ndarray, ring: Ring,
                   laser_range_min_m: float = 0.0, laser_range_max_m: float = np.inf
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Virtual sonar ranges of every scan.

    ranges_m: (N, B) laser ranges [m] (NaN allowed); beam_angles_rad: (B,) or (N, B) beam angles in the
    laser frame [rad]; laser_pose: (3,) laser pose in the robot frame.
    Returns ``(ranges (N, S), invalid (N, S) bool)``: ranges [m] from each sensor's origin, NaN = no echo
    (no return inside the cone within the sensor's max range); ``invalid`` marks cones that hold no return
    but at least one invalid beam (their range is NaN too; callers must not read them as no echo).
    """
    ranges_m = np.asarray(ranges_m, dtype=float)
    if ranges_m.ndim != 2:
        raise ValueError(f"ranges_m must be (scans, beams), got shape {ranges_m.shape}")
    n, b = ranges_m.shape
    angles = np.asarray(beam_angles_rad, dtype=float)
    if angles.shape not in ((b,), (n, b)):
        raise ValueError(f"beam_angles_rad must be ({b},) or ({n}, {b}), got {angles.shape}")
    laser_pose = np.asarray(laser_pose, dtype=float).reshape(3)
    sens = ring.poses()                                     # (S, 3) in the robot frame
    half = ring.beam_half_angles()
    rmax = ring.max_ranges()
    out = np.full((n, len(ring)), np.nan)
    invalid_out = np.zeros((n, len(ring)), dtype=bool)
    for a in range(0, n, _SCAN_CHUNK):
        z = ranges_m[a:a + _SCAN_CHUNK]                     # (n', B)
        ang = angles if angles.ndim == 1 else angles[a:a + _SCAN_CHUNK]
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(z) & (z >= laser_range_min_m) & (z < laser_range_max_m)
            invalid_beam = ~np.isfinite(z) | (z < laser_range_min_m)
        # Return points in the laser frame, then in the robot frame.
        zc = np.where(valid, z, 0.0)
        lx, ly = zc * np.cos(ang), zc * np.sin(ang)
        c, s = np.cos(laser_pose[2]), np.sin(laser_pose[2])
        rx = laser_pose[0] + c * lx - s * ly                # (n', B)
        ry = laser_pose[1] + s * lx + c * ly
        nearest = _nearest_in_cones(rx, ry, valid, sens, half, rmax)   # (n', S)
        got = np.isfinite(nearest)
        out[a:a + _SCAN_CHUNK][got] = nearest[got]
        # A cone holding an invalid beam: the beam's ray (from the laser, up to the sensor's max range)
        # passes through the cone. Only the (few) invalid beams are tested, on 8 points along the ray.
        sc, bc = np.nonzero(invalid_beam)
        if len(sc):
            ab = ang[bc] if ang.ndim == 1 else ang[sc, bc]
            bad = np.zeros_like(got)
            for k in range(len(ring)):
                d = np.linspace(0.05, 1.0, 8) * rmax[k]                         # (8,)
                lxk = d[None, :] * np.cos(ab)[:, None]
                lyk = d[None, :] * np.sin(ab)[:, None]
                px = laser_pose[0] + c * lxk - s * lyk - sens[k, 0]
                py = laser_pose[1] + s * lxk + c * lyk - sens[k, 1]
                hit = ((np.abs(wrap_angle(np.arctan2(py, px) - sens[k, 2])) <= half[k])
                       & (np.hypot(px, py) <= rmax[k])).any(axis=1)
                bad[sc[hit], k] = True
            invalid_out[a:a + _SCAN_CHUNK] = bad & ~got
    return out, invalid_out


def cone_coverage(ring: Ring, laser_pose: np.ndarray, angle_min_rad: float, angle_max_rad: float,
                  samples: int = 41) -> np.ndarray:
    """(S,) fraction of each sensor's cone (at half and full max range) inside the laser's field of view.

    The cone is sampled on ``samples`` rays at two distances; a sample is covered when its bearing seen
    from the laser lies in [angle_min_rad, angle_max_rad].
    """
    laser_pose = np.asarray(laser_pose, dtype=float).reshape(3)
    frac = np.zeros(len(ring))
    for k, sn in enumerate(ring.sensors):
        a = sn.yaw_rad + np.linspace(-sn.beam_half_angle_rad, sn.beam_half_angle_rad, samples)
        d = np.array([0.5, 1.0])[:, None] * sn.max_range_m
        px, py = sn.x_m + d * np.cos(a) - laser_pose[0], sn.y_m + d * np.sin(a) - laser_pose[1]
        c, s = np.cos(-laser_pose[2]), np.sin(-laser_pose[2])
        qx, qy = c * px - s * py, s * px + c * py          # sample points in the laser frame
        bearing = np.arctan2(qy, qx)
        # Allow half a degree of slack: a scan reaching +-90 deg covers a cone edge at exactly +-90 deg.
        slack = np.radians(0.5)
        frac[k] = float(np.mean((bearing >= angle_min_rad - slack) & (bearing <= angle_max_rad + slack)))
    return frac


def laser_to_readings(scan_t: np.ndarray, ranges_m: np.ndarray, beam_angles_rad: np.ndarray,
                      laser_pose: np.ndarray, ring: Ring, laser_range_min_m: float = 0.0,
                      laser_range_max_m: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                   dict[str, int], dict]:
    """Recording range arrays from laser scans through a virtual ring.

    Every sensor fires at every scan time (stamp = scan stamp). Returns
    ``(range_t, range_sensor, range_m, rejected counts, notes)``; ``notes`` holds the per-sensor cone
    coverage and the laser pose used (for ``Recording.metadata``).
    """
    scan_t = np.asarray(scan_t, dtype=float)
    ranges_m = np.asarray(ranges_m, dtype=float)
    angles = np.asarray(beam_angles_rad, dtype=float)
    v, bad = virtual_ranges(ranges_m, angles, laser_pose, ring, laser_range_min_m, laser_range_max_m)
    amin = float(np.nanmin(angles)) if angles.size else 0.0
    amax = float(np.nanmax(angles)) if angles.size else 0.0
    cov = cone_coverage(ring, laser_pose, amin, amax)
    n, s = v.shape
    t = np.repeat(scan_t, s)
    sensor = np.tile(np.arange(s), n)
    r = v.reshape(-1)
    keep = ~bad.reshape(-1)
    rejected: dict[str, int] = {}
    nbad = int((~keep).sum())
    if nbad:
        rejected["cone_invalid_laser"] = nbad
    blind = cov[sensor] == 0.0
    nblind = int((blind & keep).sum())
    if nblind:
        rejected["outside_laser_fov"] = nblind
    keep &= ~blind
    notes = {"virtual_ring": ring.name, "laser_pose_in_base_link": [float(x) for x in np.ravel(laser_pose)],
             "laser_fov_rad": [amin, amax],
             "cone_coverage_by_sensor": [round(float(x), 3) for x in cov]}
    return t[keep], sensor[keep], r[keep], rejected, notes
