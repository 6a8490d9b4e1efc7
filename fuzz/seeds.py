"""Seed corpora for the fuzz targets, made by the project's writers (``python fuzz/seeds.py OUT_DIR``).

Nothing is cut from the datasets (they stay out of the repository); ``fuzz/run.py --dataset-seeds`` may add
the heads of local dataset files to the corpus at fuzz time, outside git.
"""
from __future__ import annotations

import gzip
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from targets import SEP  # noqa: E402


def _small_recording(n: int = 8):
    import builders  # noqa: F401  (tests/builders.py)
    import bad_inputs
    return bad_inputs.small_sonar_recording(n)


def seeds() -> dict[str, dict[str, bytes]]:
    """{target: {seed name: bytes}}."""
    import yaml
    import builders
    from sonarslam.evaluation.sim.world import World
    from sonarslam.pipeline.config import Config, dump_config
    from sonarslam.pipeline.formats import carmen, columns, matlab
    from sonarslam.pipeline.mcap_io import write_recording
    from sonarslam.pipeline.rings import PRESETS, ring_from_name, ring_to_dict
    out: dict[str, dict[str, bytes]] = {}
    tmp = Path(tempfile.mkdtemp(prefix="sonarslam-seeds-"))
    rec = _small_recording()

    write_recording(rec, tmp / "a.mcap")
    write_recording(builders.multirate_recording(1.0), tmp / "b.mcap")
    out["mcap"] = {"sonar": (tmp / "a.mcap").read_bytes(), "multirate": (tmp / "b.mcap").read_bytes()}

    builders.ros1_scan_bag(tmp / "a.bag", scan_t=[10.0, 10.1, 10.2], odom_t=[10.0, 10.05, 10.1, 10.15, 10.2],
                           beams=[181, 180, 91], angle_min=[-math.pi / 2, -math.pi / 2, -math.pi / 4])
    builders.ros1_scan_bag(tmp / "b.bag", scan_t=[10.0, 10.1], odom_t=[10.0, 10.1, 10.2], beams=[181, 181],
                           odom_seq=[1, 0, 2])
    out["rosbag1"] = {"scan": (tmp / "a.bag").read_bytes(), "seq": (tmp / "b.bag").read_bytes()}

    b2 = builders.rosbag2_scan_folder(tmp / "bag2", n=3)
    db = next(b2.glob("*.db3"))
    out["rosbag2"] = {"scan": (b2 / "metadata.yaml").read_bytes() + SEP + db.read_bytes()}

    carmen.write(rec, tmp / "a.clf")
    flaser = " ".join(["2.5"] * 180)
    text_f = (f"PARAM robot_frontlaser_offset 0.04\nODOM 0 0 0 0 0 0 1.0 host 1.0\n"
              f"FLASER 180 {flaser} 0 0 0 0 0 0 1.05 host 1.05\nODOM 0.1 0 0.01 0 0 0 1.1 host 1.1\n"
              f"TRUEPOS 0 0 0 0 0 0 1.1 host 1.1\n").encode()
    rl = " ".join(["1.5"] * 10)
    text_r = (f"ODOM 0 0 0 0 0 0 1.0 h 1.0\nROBOTLASER1 0 -1.5 3.0 0.33 8.0 0.01 0 10 {rl} 0 "
              f"0.1 0 0 0 0 0 0 0 0 0 0 1.05 h 1.05\nODOM 0.1 0 0 0 0 0 1.2 h 1.2\n").encode()
    out["carmen"] = {"sonar": (tmp / "a.clf").read_bytes(), "flaser": text_f, "robotlaser": text_r}
    out["carmen-gz"] = {k: gzip.compress(v, mtime=0) for k, v in out["carmen"].items()}

    geom = "0000000000.000 1 6665 sonar 00 004 001 3 0.1 0.1 0.5 0.1 0 0 0.1 -0.1 -0.5\n"
    pos = "".join(f"000000000{k}.000 1 6665 position2d 00 001 001 {0.1 * k:.1f} 0 0 0 0 0 0\n" for k in range(1, 4))
    son = "".join(f"000000000{k}.050 1 6665 sonar 00 001 001 3 1.0 2.0 5.0\n" for k in range(1, 4))
    rng = ("0000000000.000 1 6665 ranger 00 004 001 0 0 0 0 0 0 0.1 0.1 0.1 2 0.1 0 0 0 0 0.3 0.1 0 0 0 0 -0.3 "
           "0.01 0.01 0.01 0.01 0.01 0.01\n")
    out["player"] = {"sonar": (geom + pos + son).encode(), "ranger": (rng + pos + son.replace("sonar", "ranger")
                                                                     .replace(" 3 1.0 2.0 5.0", " 2 1.0 2.0")).encode()}

    m = _small_recording(6)
    from sonarslam.pipeline.recording import Recording
    mr = Recording(m.odom_t, m.odom_pose, np.repeat(m.odom_t, 5), np.tile(np.arange(5), 6),
                   np.random.default_rng(0).uniform(0.3, 2.0, 30), m.ring)
    matlab.write(mr, tmp / "a.mat")
    out["matlab"] = {"thesis": (tmp / "a.mat").read_bytes()}

    columns.write(rec, tmp / "log.txt")
    out["columns"] = {"long": (tmp / "log.txt.columns.yaml").read_bytes() + SEP + (tmp / "log.txt").read_bytes()
                      + SEP + (tmp / "log.txt.ranges.txt").read_bytes()}

    poses = "".join(f"{1000 + 213 * k} {100 * k} 0 {10 * k}\n" for k in range(5)).encode()
    meas = "".join(f"{1000 + 213 * k} 860 5110 1200 900 1500 5110 700 650\n" for k in range(5)).encode()
    cf = ("# Crazyflie dump\nt,x,y,yaw,t_ranger,r0,r1,r2,r3\n"
          + "".join(f"{k * 0.1:.1f},{k * 0.05:.2f},0,0,{k * 0.1 + 0.01:.2f},0.5,1.0,1.5,2.0\n" for k in range(5))).encode()
    hobby = "".join(f"{k},{k},{5 * k},{30 + k},{40},{60},{20},90,90\n" for k in range(5)).encode()
    hobby_old = "".join(f"{30 + k},0,{5 * k},{k},{k}\n" for k in range(5)).encode()
    names = sorted(["udacity-pioneer8", "crazyflie-csv", "hobby-bigwheelbot", "hobby-bigwheelbot-old"])
    out["column-presets"] = {
        "udacity": bytes([names.index("udacity-pioneer8")]) + poses + SEP + meas,
        "crazyflie": bytes([names.index("crazyflie-csv")]) + cf,
        "hobby": bytes([names.index("hobby-bigwheelbot")]) + hobby,
        "hobby-old": bytes([names.index("hobby-bigwheelbot-old")]) + hobby_old,
    }

    from sonarslam.pipeline.board_packet import checksum

    def ext(v, seq):
        body = ",".join(f"{x:04X}" for x in v) + f",#{seq:04X}"
        return f">{body}*{checksum(body.encode()):02X}\r\n".encode()
    cap = b"noise" + b"".join(ext([1000 + k, 2000, 0xFFFF, 400, 500], k) for k in range(4))
    thesis_cap = b"".join((">" + ",".join(f"{x:04X}" for x in [1000, 2000, 3000, 400, 500]) + "\r\n").encode()
                          for _ in range(3))
    odom = ("t_s,x_m,y_m,yaw_rad\n" + "".join(f"{10 + 0.1 * k:.1f},{0.05 * k:.2f},0,0\n" for k in range(8))).encode()
    out["board-capture"] = {"extended": cap + SEP + odom, "thesis": thesis_cap + SEP + odom}

    out["relations"] = {"rel": b"# t1 t2 dx dy dz droll dpitch dyaw\n"
                               b"976052857.870 976052858.870 0.5 0.01 0 0 0 0.02\n"
                               b"976052860.000 976052859.000 -0.3 0 0 0 0 -0.1\n"}

    cfg = Config()
    out["config"] = {"defaults": dump_config(cfg).encode(),
                     "small": b"backend: graph\ngrid: {cell_size_m: 0.05, max_cells: 1000000}\n"
                              b"thesis: {maturity_readings: 30}\n"}

    out["ring"] = {n: yaml.safe_dump(ring_to_dict(ring_from_name(n)), sort_keys=False).encode() for n in PRESETS}

    worlds = sorted((HERE.parent / "evaluation" / "sim" / "worlds").glob("*.yaml"))
    out["world"] = {p.stem: World.load(p).to_yaml().encode() for p in worlds[:2]}
    out["world"]["tiny"] = b"name: box\nsegments:\n  - [0, 0, 1, 0]\n  - [1, 0, 1, 1]\n"

    suites = sorted((HERE.parent / "evaluation" / "suites").glob("*.yaml"))
    out["suite"] = {p.stem: p.read_bytes() for p in suites}
    return out


def write_seeds(root: Path) -> dict[str, int]:
    """Write every target's seeds to ROOT/<target>/seed-<name> (existing files are left alone)."""
    counts = {}
    for target, files in seeds().items():
        d = root / target
        d.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            p = d / f"seed-{name}"
            if not p.exists():
                p.write_bytes(data)
        counts[target] = len(files)
    return counts


if __name__ == "__main__":
    print(write_seeds(Path(sys.argv[1] if len(sys.argv) > 1 else ".fuzz/corpus")))
