"""Live mapping (pipeline.live): the incremental submaps and graph against the batch, the files against
`sonarslam map`, the composed map, and the command line's refusals."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from sonarslam.evaluation.sim import simulate
from sonarslam.factors.odometry import path_increments
from sonarslam.pipeline.backends.graph.submaps import Submap, build_submaps
from sonarslam.cli.commands import app
from sonarslam.pipeline.config import Config, apply_overrides
from sonarslam.pipeline.live.compose import SubmapComposer
from sonarslam.pipeline.live.cutter import LiveInputError, OdometryTrack, SubmapCutter
from sonarslam.pipeline.live.mapper import LiveConfigError, LiveMapper, live_config
from sonarslam.pipeline.live.session import run_live
from sonarslam.pipeline.live.sources import LiveSourceError, parse_rate, replay_chunks
from sonarslam.factors.se2 import interpolate_poses
from sonarslam.pipeline.run import map_recording, write_outputs

runner = CliRunner()


@pytest.fixture(scope="module")
def hallway():
    return simulate("thesis-hallway", seed=3)


def _online(config: Config) -> Config:
    return apply_overrides(config, {"graph": {"solver": {"online": True}}}, "test")


def _feed_random(target, rec, seed: int, final: bool = True) -> list:
    """Feed ``rec`` into a cutter or mapper in random chunks (odometry and readings interleaved in time);
    returns what its ``poll`` gave."""
    rng = np.random.default_rng(seed)
    out = []
    io = ir = 0
    t = rec.odom_t[0]
    while io < len(rec.odom_t):
        t = t + rng.uniform(0.0, 3.0)
        jo = int(np.searchsorted(rec.odom_t, t, side="right"))
        jr = int(np.searchsorted(rec.range_t, t, side="right"))
        target.add_readings(rec.range_t[ir:jr], rec.range_sensor[ir:jr], rec.range_m[ir:jr])
        target.add_odometry(rec.odom_t[io:jo], rec.odom_pose[io:jo])
        out += target.poll()
        io, ir = jo, jr
    target.add_readings(rec.range_t[ir:], rec.range_sensor[ir:], rec.range_m[ir:])
    if final:
        out += target.poll(final=True)
    return out


def _assert_same_submap(a: Submap, b: Submap) -> None:
    for f in dataclasses.fields(Submap):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), (a.index, f.name)
        elif f.name == "lines":
            assert [repr(v) for v in x] == [repr(v) for v in y], a.index
        else:
            assert x == y, (a.index, f.name, x, y)


def test_odometry_track_matches_the_batch_arithmetic_bit_for_bit():
    # A robot spinning through +-pi many times (the unwrap's corrections accumulate) and driving.
    rng = np.random.default_rng(7)
    n = 3000
    t = np.cumsum(rng.uniform(0.01, 0.2, n))
    yaw = (np.cumsum(rng.normal(0.3, 0.5, n)) + np.pi) % (2 * np.pi) - np.pi
    xy = np.cumsum(rng.normal(0, 0.05, (n, 2)), axis=0)
    pose = np.c_[xy, yaw]
    track = OdometryTrack()
    k = 0
    while k < n:
        step = int(rng.integers(1, 50))
        track.extend(t[k:k + step], pose[k:k + step])
        k += step
    cum_d, cum_r = path_increments(pose)
    assert np.array_equal(track.cum_d.view, cum_d) and np.array_equal(track.cum_r.view, cum_r)
    assert np.array_equal(track.yaw_unwrapped.view, np.unwrap(yaw))
    tq = np.sort(rng.uniform(t[0] - 1, t[-1] + 1, 500))
    assert np.array_equal(track.poses_at(tq), interpolate_poses(tq, t, pose))
    with pytest.raises(LiveInputError, match="increase strictly"):
        track.extend(t[-1:], pose[-1:])


def test_cutter_gives_the_batch_submaps_bit_for_bit(hallway):
    config = Config()
    ref = build_submaps(hallway, config)
    cutter = SubmapCutter(hallway.ring, config)
    got = _feed_random(cutter, hallway, seed=11)
    assert len(ref) > 10
    assert len(got) == len(ref)
    for a, b in zip(ref, got):
        _assert_same_submap(a, b)


def test_cutter_closes_a_submap_only_once_its_end_is_known(hallway):
    config = Config()
    ref = build_submaps(hallway, config)
    cutter = SubmapCutter(hallway.ring, config)
    # everything up to the first reading of submap 3, with odometry past it: submaps 0, 1 and 2 are closed,
    # (reading ref[3].start is the one that closes submap 2), submap 3 is open
    t3 = hallway.range_t[ref[3].start]
    jr = int(np.searchsorted(hallway.range_t, t3, side="right"))
    jo = int(np.searchsorted(hallway.odom_t, t3, side="right")) + 1
    cutter.add_readings(hallway.range_t[:jr], hallway.range_sensor[:jr], hallway.range_m[:jr])
    cutter.add_odometry(hallway.odom_t[:jo], hallway.odom_pose[:jo])
    got = cutter.poll()
    assert [s.index for s in got] == [0, 1, 2]
    assert cutter.start == ref[3].start


def test_live_mapper_equals_the_offline_online_run(hallway):
    # Done-when of issue 16: the final trajectory of a live replay equals the offline online: true run
    # within 1 mm (it is the same arithmetic, so it is equal).
    off = map_recording(hallway, _online(Config(backend="graph")))
    mapper = LiveMapper(hallway.ring, Config(backend="graph"))
    events = _feed_random(mapper, hallway, seed=5, final=False)
    rec, live, last = mapper.finish()
    events += last
    assert len(events) == off.extra["submaps"] > 10
    d = np.hypot(*(off.poses[:, :2] - live.poses[:, :2]).T)
    assert d.max() <= 1e-3
    assert np.array_equal(off.poses, live.poses)
    assert np.array_equal(off.grid.logodds, live.grid.logodds)
    assert live.extra["loops"] == off.extra["loops"]
    # the estimate as it went: every event's estimate has one anchor per submap so far
    assert [len(e.estimate) for e in events] == list(range(1, len(events) + 1))


def test_run_live_writes_the_files_of_map(hallway, tmp_path):
    cfg = _online(Config(backend="graph"))
    off = map_recording(hallway, cfg)
    write_outputs(tmp_path / "off", hallway, off, cfg)
    summary = run_live(replay_chunks(hallway, math.inf), hallway.ring, Config(backend="graph"), tmp_path / "live",
                       recording=hallway)
    for name in ("trajectory.tum", "map.pgm", "map.yaml", "result.mcap", "graph.g2o", "config.yaml"):
        assert (tmp_path / "live" / name).read_bytes() == (tmp_path / "off" / name).read_bytes(), name
    live = summary["backend_details"]["live"]
    assert live["real_time_factor"] > 1.0
    assert live["input_span_s"] == pytest.approx(hallway.duration_s, abs=0.1)


def test_record_input_writes_what_was_received(hallway, tmp_path):
    # run_live(record_input=...): the input as received, as an MCAP recording that reads back as the same
    # odometry and readings (stamps to the nanosecond the format keeps) and ring (a replay's chunks carry no
    # truth; a robot's frames do, and then it is written too)
    from sonarslam.pipeline.readers import load_recording
    run_live(replay_chunks(hallway, math.inf), hallway.ring, Config(backend="graph"), tmp_path / "live",
             recording=hallway, record_input=tmp_path / "input.mcap")
    back = load_recording(tmp_path / "input.mcap")
    assert len(back.odom_t) == len(hallway.odom_t) and back.n_readings == hallway.n_readings
    assert np.allclose(back.odom_t, hallway.odom_t, rtol=0.0, atol=1e-9)
    assert np.allclose(back.odom_pose, hallway.odom_pose, rtol=0.0, atol=1e-9)
    assert np.allclose(back.range_t, hallway.range_t, rtol=0.0, atol=1e-9)
    assert np.array_equal(back.range_sensor, hallway.range_sensor)
    assert np.array_equal(np.isnan(back.range_m), np.isnan(hallway.range_m))
    assert np.allclose(back.range_m, hallway.range_m, rtol=0.0, atol=1e-6, equal_nan=True)
    assert np.allclose([dataclasses.astuple(a) for a in back.ring.sensors],
                       [dataclasses.astuple(a) for a in hallway.ring.sensors], rtol=0.0, atol=1e-6)


def test_replay_at_a_finite_rate_waits_for_the_log_clock(hallway):
    clock = [100.0]
    slept = []

    def sleep(s):
        slept.append(s)
        clock[0] += s
    chunks = list(replay_chunks(hallway, 50.0, chunk_s=5.0, clock=lambda: clock[0], sleep=sleep))
    # 50x real time: a chunk of 5 s is due 0.1 s after the previous one
    assert sum(slept) == pytest.approx(hallway.duration_s / 50.0, rel=1e-6)
    assert sum(len(c.range_t) for c in chunks) == hallway.n_readings
    assert sum(len(c.odom_t) for c in chunks) == len(hallway.odom_t)
    assert np.array_equal(np.concatenate([c.range_t for c in chunks]), hallway.range_t)


def test_live_refuses_what_needs_the_whole_log():
    with pytest.raises(LiveConfigError, match="despike"):
        live_config(apply_overrides(Config(backend="graph"), {"graph": {"odometry": {"despike": True}}}, "t"))
    with pytest.raises(LiveConfigError, match="time_offset_s"):
        live_config(apply_overrides(Config(backend="graph"), {"graph": {"odometry": {"time_offset_s": 0.1}}}, "t"))
    with pytest.raises(LiveConfigError, match="graph back-end"):
        live_config(Config(backend="odometry"))
    assert live_config(Config(backend="graph")).graph.solver.online is True
    for bad in ("0", "-1", "fast", "inf"):
        with pytest.raises(LiveSourceError):
            parse_rate(bad)
    assert parse_rate("max") == math.inf and parse_rate("2.5") == 2.5


def test_readings_out_of_order_are_refused(hallway):
    cutter = SubmapCutter(hallway.ring, Config())
    cutter.add_readings(hallway.range_t[10:20], hallway.range_sensor[10:20], hallway.range_m[10:20])
    with pytest.raises(LiveInputError, match="non-decreasing"):
        cutter.add_readings(hallway.range_t[:5], hallway.range_sensor[:5], hallway.range_m[:5])
    with pytest.raises(LiveInputError, match="sensors 0.."):
        cutter.add_readings([hallway.range_t[30]], [len(hallway.ring)], [1.0])


def test_composed_map_moves_submaps_with_their_anchors():
    c = 0.05
    lo = np.zeros((4, 6), np.float32)
    lo[1, 2], lo[3, 5] = 2.0, -1.0
    sm = Submap(0, 0, 1, 0.0, np.zeros(3), 0.0, 0.0, lo, (10, -3), np.zeros((0, 2)), 1, 0.0, 0.0)
    comp = SubmapComposer(c)
    comp.add(sm)

    def cell(m, i, j):
        return m.logodds[j - int(round(m.origin_xy[1] / c)), i - int(round(m.origin_xy[0] / c))]
    m = comp.compose(np.zeros((1, 3)))
    # at the identity every 2 x 2 sample of a cell falls in that cell: the submap comes back unchanged,
    # its non-zero cells at lattice (10 + 2, -3 + 1) and (10 + 5, -3 + 3)
    assert cell(m, 12, -2) == 2.0 and cell(m, 15, 0) == -1.0 and np.count_nonzero(m.logodds) == 2
    # a move below a quarter cell at the farthest sample keeps the contribution
    comp.compose(np.array([[1e-4, 0.0, 0.0]]))
    assert comp.moved == 0
    # moved by 3 cells in x and turned by pi/2: cell centre (12.5, -1.5) c -> (3 + 1.5, 12.5) c and
    # (15.5, 0.5) c -> (3 - 0.5, 15.5) c; the old cells are emptied exactly
    m2 = comp.compose(np.array([[3 * c, 0.0, np.pi / 2]]))
    assert comp.moved == 1
    assert cell(m2, 4, 12) == 2.0 and cell(m2, 2, 15) == -1.0 and np.count_nonzero(m2.logodds) == 2


def test_cli_live_bad_input_is_one_line_and_exit_2(tmp_path):
    r = runner.invoke(app, ["live", "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and "exactly one source" in r.output
    r = runner.invoke(app, ["live", "--replay", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "o"),
                            "--no-foxglove"])
    assert r.exit_code == 2 and "missing.mcap" in r.output
    rec = simulate("thesis-hallway", seed=1, duration_s=20.0)
    from sonarslam.pipeline.mcap_io import write_recording
    write_recording(rec, tmp_path / "h.mcap")
    r = runner.invoke(app, ["live", "--replay", str(tmp_path / "h.mcap"), "-o", str(tmp_path / "o"),
                            "--rate", "fast", "--no-foxglove"])
    assert r.exit_code == 2 and "--rate 'fast'" in r.output
    r = runner.invoke(app, ["live", "--replay", str(tmp_path / "h.mcap"), "-o", str(tmp_path / "o"),
                            "--rate", "max", "--no-foxglove"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o" / "map.yaml").exists() and (tmp_path / "o" / "summary.json").exists()


def test_ctrl_c_ends_the_input_and_the_outputs_are_written(hallway, tmp_path):
    def chunks():
        for k, c in enumerate(replay_chunks(hallway, math.inf, chunk_s=10.0)):
            if k == 20:
                raise KeyboardInterrupt
            yield c
    lines = []
    summary = run_live(chunks(), hallway.ring, Config(backend="graph"), tmp_path, recording=hallway, log=lines.append)
    assert any("interrupted" in ln for ln in lines)
    # 20 chunks of 10 s: the first 200 s of the log were mapped, and that is what the files describe
    assert summary["input"]["duration_s"] == pytest.approx(200.0, abs=0.1)
    tum = np.loadtxt(tmp_path / "trajectory.tum")
    assert tum[-1, 0] <= hallway.odom_t[0] + 200.0 and len(tum) < len(hallway.odom_t)
