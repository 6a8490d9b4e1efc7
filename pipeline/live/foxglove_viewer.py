"""The live map served to Foxglove over its WebSocket protocol, by the Foxglove SDK (``foxglove-sdk``).

Topics (JSON-encoded Foxglove schemas but ``/map``, stamped with the input's log time; frames REP-105:
``map`` -> ``odom`` -> ``base_link`` -> ``sonar_<i>``):

- ``/map_grid`` foxglove.Grid: float32 ``occupancy_probability`` per cell (row 0 = lowest y), the
  submaps composed at their current anchors (``compose``) after each submap, at most every
  ``map_interval_s``; at the end the final render (the map.pgm / map.yaml of the output);
- ``/map`` nav_msgs/msg/OccupancyGrid, CDR (schema encoding ``ros2msg``, result.mcap's ``/map``): the same map
  as each ``/map_grid`` message, same log time and origin, 100 where p > grid.occupied_prob, 0 where
  p < grid.free_prob, -1 otherwise; the last one is map.pgm;
- ``/trajectory`` foxglove.PosesInFrame: the corrected trajectory (odometry through the anchors' estimate);
- ``/pose`` foxglove.PoseInFrame: the current corrected pose;
- ``/tf`` foxglove.FrameTransforms: map -> odom (the correction), odom -> base_link (odometry),
  base_link -> sonar_<i> (the ring);
- ``/sonar/points`` foxglove.PointCloud: the echoes of the readings received since the last one, frame odom;
- ``/loops`` foxglove.SceneUpdate: each loop closure as a line between its anchors, green while the
  robust kernel keeps it (weight >= loops.accept_weight), red when it switched it off;
- ``/status`` sonarslam.LiveStatus: ``session.status_of``.

The same topic names and grid field as result.mcap's ``/map``, ``/map_grid`` and ``/pose``, so one layout
(docs/foxglove/live-layout.json) shows both.
"""
from __future__ import annotations

import base64
import threading
import time
from typing import Optional

import numpy as np

from ..backends.graph import correct_poses
from ..mcap_io import typestore
from ..recording import Ring
from ..result_mcap import OCCUPANCY_GRID, occupancy_grid_msg
from ..run import output_grid
from sonarslam.factors.se2 import compose, inverse
from .compose import SubmapComposer
from .mapper import LiveMapper, SubmapEvent

# The trajectory message carries at most this many poses (evenly spaced in the odometry samples).
MAX_TRAJECTORY_POSES = 2000
# LINE_LIST in foxglove.LinePrimitive's type enumeration
LINE_LIST = 2
FLOAT32 = 7        # foxglove.PackedElementField.NumericType


def _obj(title: Optional[str] = None, **props) -> dict:
    d = {"type": "object", "properties": props}
    if title:
        d["title"] = title
    return d


_NUM = {"type": "number"}
_TIME = _obj(sec={"type": "integer"}, nsec={"type": "integer"})
_VEC3 = _obj(x=_NUM, y=_NUM, z=_NUM)
_QUAT = _obj(x=_NUM, y=_NUM, z=_NUM, w=_NUM)
_POSE = _obj(position=_VEC3, orientation=_QUAT)
_BYTES = {"type": "string", "contentEncoding": "base64"}
_FIELDS = {"type": "array", "items": _obj(name={"type": "string"}, offset={"type": "integer"},
                                         type={"type": "integer"})}
_STR = {"type": "string"}
SCHEMAS = {
    "grid": _obj("foxglove.Grid", timestamp=_TIME, frame_id=_STR, pose=_POSE, column_count={"type": "integer"},
                 cell_size=_obj(x=_NUM, y=_NUM), row_stride={"type": "integer"}, cell_stride={"type": "integer"},
                 fields=_FIELDS, data=_BYTES),
    "poses": _obj("foxglove.PosesInFrame", timestamp=_TIME, frame_id=_STR, poses={"type": "array", "items": _POSE}),
    "pose": _obj("foxglove.PoseInFrame", timestamp=_TIME, frame_id=_STR, pose=_POSE),
    "tf": _obj("foxglove.FrameTransforms", transforms={"type": "array", "items": _obj(
        timestamp=_TIME, parent_frame_id=_STR, child_frame_id=_STR, translation=_VEC3, rotation=_QUAT)}),
    "points": _obj("foxglove.PointCloud", timestamp=_TIME, frame_id=_STR, pose=_POSE,
                   point_stride={"type": "integer"}, fields=_FIELDS, data=_BYTES),
    "scene": _obj("foxglove.SceneUpdate", deletions={"type": "array"}, entities={"type": "array", "items": _obj(
        timestamp=_TIME, frame_id=_STR, id=_STR, lifetime=_TIME, frame_locked={"type": "boolean"},
        lines={"type": "array"})}),
    "status": _obj("sonarslam.LiveStatus"),
}
TOPICS = {"grid": "/map_grid", "poses": "/trajectory", "pose": "/pose", "tf": "/tf", "points": "/sonar/points",
          "scene": "/loops", "status": "/status", "occupancy": "/map"}
CDR_TOPICS = {"occupancy": OCCUPANCY_GRID}     # the channels of TOPICS sent as ROS 2 messages, by type


def _time(t: float) -> dict:
    ns = int(round(max(t, 0.0) * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(x: float, y: float, yaw: float) -> dict:
    return {"position": {"x": float(x), "y": float(y), "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": float(np.sin(yaw / 2)), "w": float(np.cos(yaw / 2))}}


def _transform(t: float, parent: str, child: str, p) -> dict:
    q = _pose(*p)
    return {"timestamp": _time(t), "parent_frame_id": parent, "child_frame_id": child,
            "translation": q["position"], "rotation": q["orientation"]}


def grid_message(t: float, probability: np.ndarray, origin_xy, cell_size_m: float) -> dict:
    """foxglove.Grid of a (ny, nx) probability array, row 0 = lowest y, cell (0, 0)'s corner at origin_xy."""
    prob = np.ascontiguousarray(probability, dtype="<f4")
    ny, nx = prob.shape
    return {"timestamp": _time(t), "frame_id": "map", "pose": _pose(origin_xy[0], origin_xy[1], 0.0),
            "column_count": int(nx), "cell_size": {"x": float(cell_size_m), "y": float(cell_size_m)},
            "row_stride": 4 * int(nx), "cell_stride": 4,
            "fields": [{"name": "occupancy_probability", "offset": 0, "type": FLOAT32}],
            "data": base64.b64encode(prob.tobytes()).decode("ascii")}


def trinary(probability: np.ndarray, occupied_prob: float, free_prob: float) -> np.ndarray:
    """int8 100 where p > occupied_prob, 0 where p < free_prob, -1 otherwise (``OccupancyGrid.thresholded``'s
    rule, on the probability a Grid message carries)."""
    out = np.full(probability.shape, -1, dtype=np.int8)
    out[probability > occupied_prob] = 100
    out[probability < free_prob] = 0
    return out


def occupancy_cdr(t: float, trinary_map: np.ndarray, origin_xy, cell_size_m: float) -> bytes:
    """CDR bytes of the nav_msgs/msg/OccupancyGrid of an int8 (ny, nx) 100 / 0 / -1 map (row 0 = lowest y)."""
    msg = occupancy_grid_msg(trinary_map, origin_xy, cell_size_m, int(round(max(t, 0.0) * 1e9)))
    return bytes(typestore().serialize_cdr(msg, OCCUPANCY_GRID))


def _channel(foxglove, key: str, context):
    """The SDK channel of ``TOPICS[key]``: a JSON schema, or a ROS 2 message definition with CDR messages."""
    if key not in CDR_TOPICS:
        return foxglove.Channel(TOPICS[key], schema=SCHEMAS[key], context=context)
    name = CDR_TOPICS[key]
    text = typestore().generate_msgdef(name, ros_version=2)[0]      # as _RosMcapWriter's schema records
    return foxglove.Channel(TOPICS[key], message_encoding="cdr", context=context,
                            schema=foxglove.Schema(name=name, encoding="ros2msg", data=text.encode()))


class _Listener:
    """Counts subscriptions (``wait_for_client``)."""

    def __init__(self) -> None:
        self.subscribed: set[int] = set()
        self.event = threading.Event()

    def on_subscribe(self, client, channel) -> None:
        self.subscribed.add(channel.id)
        self.event.set()

    def on_unsubscribe(self, client, channel) -> None:
        self.subscribed.discard(channel.id)


class FoxgloveViewer:
    """A Foxglove WebSocket server fed by ``session.run_live`` (see the module docstring)."""

    def __init__(self, ring: Ring, cell_size_m: float, host: str = "127.0.0.1", port: int = 8765,
                 map_interval_s: float = 0.5, pose_interval_s: float = 0.05, record_path=None) -> None:
        """``record_path``: also write every message sent into this MCAP file (``snapshot`` draws it)."""
        import foxglove
        self.ring = ring
        self.c = float(cell_size_m)
        self.map_interval_s = map_interval_s
        self.pose_interval_s = pose_interval_s
        self.composer = SubmapComposer(cell_size_m)
        self.map_latencies_s: list[float] = []        # per submap: closed -> its map sent [s]
        self.maps_sent = 0
        self._pending: list[float] = []               # close times of submaps not in a sent map yet
        self._last_map = self._last_pose = -np.inf
        self._points_from = 0
        self._listener = _Listener()
        self._ctx = foxglove.Context()
        self.channels = {k: _channel(foxglove, k, self._ctx) for k in TOPICS}
        self._mcap = (foxglove.open_mcap(str(record_path), allow_overwrite=True, context=self._ctx)
                      if record_path is not None else None)
        try:
            self.server = foxglove.start_server(name="sonarslam live", host=host, port=port, context=self._ctx,
                                                server_listener=self._listener)
        except Exception as e:   # the SDK raises its own error types for a busy port or a bad address
            raise OSError(f"Foxglove server on {host}:{port}: {e}") from None
        self.port = int(self.server.port)

    # --- life cycle ---------------------------------------------------------------------------------------
    def wait_for_client(self, timeout_s: float) -> bool:
        """Until a client has subscribed to every topic (or ``timeout_s``); True if one did."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(self._listener.subscribed) >= len(self.channels):
                return True
            self._listener.event.wait(0.05)
        return False

    def hold(self, seconds: float) -> None:
        time.sleep(seconds)

    def close(self) -> None:
        if self._mcap is not None:
            self._mcap.close()
            self._mcap = None
        self.server.stop()

    def _log(self, key: str, msg, t: float) -> None:
        """``msg``: a dict on a JSON channel, the serialised bytes on a CDR one."""
        self.channels[key].log(msg, log_time=int(round(max(t, 0.0) * 1e9)))

    # --- what the session calls -------------------------------------------------------------------------------
    def update(self, mapper: LiveMapper, chunk, events: list[SubmapEvent], status: dict) -> None:
        t = float(chunk.t_end)
        for e in events:
            self.composer.add(e.submap)
            self._pending.append(e.t_wall_closed)
        now = time.perf_counter()
        loop = any(e.new_loops for e in events)
        if self._pending and (now - self._last_map >= self.map_interval_s or loop):
            self._send_map(mapper, t)
        if now - self._last_pose >= self.pose_interval_s or events:
            self._send_motion(mapper, t)
            self._last_pose = now
        self._log("status", {**status, "t": t}, t)

    def _send_map(self, mapper: LiveMapper, t: float) -> None:
        est = mapper.estimate
        m = self.composer.compose(est)
        prob = m.probability()
        self._log("grid", grid_message(t, prob, m.origin_xy, self.c), t)
        gc = mapper.config.grid
        self._log("occupancy", occupancy_cdr(t, trinary(prob, gc.occupied_prob, gc.free_prob), m.origin_xy, self.c), t)
        self._send_trajectory(mapper, t)
        self._send_loops(mapper, t)
        sent = time.perf_counter()
        self.map_latencies_s += [sent - tc for tc in self._pending]
        self._pending = []
        self._last_map = sent
        self.maps_sent += 1

    def _correction(self, mapper: LiveMapper) -> np.ndarray:
        """map -> odom at the latest anchor (identity before the first)."""
        if not mapper.submaps:
            return np.zeros(3)
        return compose(mapper.estimate[-1], inverse(mapper.submaps[-1].anchor_odom))

    def _send_trajectory(self, mapper: LiveMapper, t: float) -> None:
        odo = mapper.cutter.odometry
        n = len(odo)
        if not n or not mapper.submaps:
            return
        sel = np.unique(np.linspace(0, n - 1, min(n, MAX_TRAJECTORY_POSES)).round().astype(int))
        subs = mapper.submaps
        poses = correct_poses(odo.t.view[sel], odo.pose.view[sel], np.array([s.t_anchor for s in subs]),
                              np.array([s.anchor_odom for s in subs]), mapper.estimate)
        self._log("poses", {"timestamp": _time(t), "frame_id": "map", "poses": [_pose(*p) for p in poses]}, t)

    def _send_loops(self, mapper: LiveMapper, t: float) -> None:
        b = mapper.builder
        est = mapper.estimate
        accept = mapper.config.graph.loops.accept_weight
        lines = []
        for rec in b.loop_records:
            w = b.graph.factor_weight(rec, est)
            ok = w >= accept
            lines.append({"type": LINE_LIST, "pose": _pose(0, 0, 0), "thickness": 0.05, "scale_invariant": False,
                          "points": [{"x": float(est[rec.i, 0]), "y": float(est[rec.i, 1]), "z": 0.05},
                                     {"x": float(est[rec.j, 0]), "y": float(est[rec.j, 1]), "z": 0.05}],
                          "color": {"r": 0.1 if ok else 0.9, "g": 0.8 if ok else 0.1, "b": 0.1, "a": 1.0},
                          "colors": [], "indices": []})
        self._log("scene", {"deletions": [], "entities": [{
            "timestamp": _time(t), "frame_id": "map", "id": "loops", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "lines": lines, "metadata": []}]}, t)

    def _send_motion(self, mapper: LiveMapper, t: float) -> None:
        odo = mapper.cutter.odometry
        if not len(odo):
            return
        corr = self._correction(mapper)
        odom_last = odo.pose.view[-1]
        t_odom = float(odo.t.view[-1])
        tfs = [_transform(t_odom, "map", "odom", corr), _transform(t_odom, "odom", "base_link", odom_last)]
        tfs += [_transform(t_odom, "base_link", f"sonar_{i}", (s.x_m, s.y_m, s.yaw_rad))
                for i, s in enumerate(self.ring.sensors)]
        self._log("tf", {"transforms": tfs}, t)
        self._log("pose", {"timestamp": _time(t_odom), "frame_id": "map", "pose": _pose(*compose(corr, odom_last))}, t)
        c = mapper.cutter
        a, b = self._points_from, c.n_ready
        if b > a:
            r = c.range_m.view[a:b]
            ok = np.isfinite(r)
            if np.any(ok):
                sp = compose(c.odom_r.view[a:b][ok], self.ring.poses()[c.range_sensor.view[a:b][ok]])
                pts = np.zeros((int(ok.sum()), 3), dtype="<f4")
                pts[:, 0] = sp[:, 0] + r[ok] * np.cos(sp[:, 2])
                pts[:, 1] = sp[:, 1] + r[ok] * np.sin(sp[:, 2])
                self._log("points", {"timestamp": _time(t_odom), "frame_id": "odom", "pose": _pose(0, 0, 0),
                                     "point_stride": 12,
                                     "fields": [{"name": n, "offset": 4 * k, "type": FLOAT32}
                                                for k, n in enumerate("xyz")],
                                     "data": base64.b64encode(pts.tobytes()).decode("ascii")}, t)
            self._points_from = b

    def final(self, mapper: LiveMapper, rec, result, status: dict) -> None:
        """The final render (the output's map) and trajectory, and the last status."""
        t = float(rec.odom_t[-1])
        g = output_grid(result.grid)
        self._log("grid", grid_message(t, g.probability(), g.origin_xy, g.cell_size_m), t)
        gc = mapper.config.grid
        self._log("occupancy", occupancy_cdr(t, g.thresholded(gc.occupied_prob, gc.free_prob), g.origin_xy,
                                             g.cell_size_m), t)
        sel = np.unique(np.linspace(0, len(result.t) - 1, min(len(result.t), MAX_TRAJECTORY_POSES)).round().astype(int))
        self._log("poses", {"timestamp": _time(t), "frame_id": "map",
                            "poses": [_pose(*p) for p in result.poses[sel]]}, t)
        self._send_loops(mapper, t)
        self.map_latencies_s += [time.perf_counter() - tc for tc in self._pending]
        self._pending = []
        self._log("status", {**status, "t": t}, t)
