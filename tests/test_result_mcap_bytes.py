"""result.mcap's Range messages are patched into a template (pipeline/result_mcap._RangeBytes) instead of being
serialised one by one: the bytes must be exactly what rosbags' serialize_cdr gives."""
from __future__ import annotations

import math

import numpy as np

from sonarslam.pipeline.mcap_io import _msg_builders, typestore
from sonarslam.pipeline.rings import ring_from_name
from sonarslam.pipeline.result_mcap import _RangeBytes


def test_range_bytes_equal_serialize_cdr():
    ts = typestore()
    _, _, _, range_msg = _msg_builders()
    ring = ring_from_name("pioneer-front8")
    rng = np.random.default_rng(0)
    for i, sensor in enumerate(ring.sensors[:3]):
        rb = _RangeBytes(ts, range_msg, f"sonar_{i}", sensor)
        assert rb.ok
        for t_ns in (0, 999_999_999, 1_000_000_000, 1_700_000_123_456_789, int(rng.integers(0, 2**40))):
            for r in (0.0, 0.1234567891, 4.999, math.inf, float(rng.uniform(0, 6))):
                ref = bytes(ts.serialize_cdr(range_msg(t_ns, f"sonar_{i}", sensor, r), "sensor_msgs/msg/Range"))
                assert rb.encode(t_ns, r) == ref
