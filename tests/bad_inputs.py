"""Minimal damaged inputs, built with the project's writers (never cut from the datasets), one per crash
signature of issue 17 (each was a traceback or a bare "Aborted." before the readers' one decoding rule)."""
from __future__ import annotations

import gzip
import struct
from pathlib import Path

import numpy as np

from sonarslam.pipeline.recording import Recording
from sonarslam.pipeline.rings import ring_from_name, ring_to_dict

MCAP_MAGIC = b"\x89MCAP0\r\n"


def small_sonar_recording(n: int = 60) -> Recording:
    """6 s of a straight drive with the 5-sonar thesis ring firing all at once at 10 Hz (CARMEN SONAR lines
    need every sensor at one stamp)."""
    ring = ring_from_name("thesis-ez0-5")
    t = 100.0 + 0.1 * np.arange(n)
    odom = np.c_[0.1 * np.arange(n) * 0.1, np.zeros(n), np.zeros(n)]
    rng = np.random.default_rng(7)
    rt = np.repeat(t, 5)
    rs = np.tile(np.arange(5), n)
    rm = rng.uniform(0.3, 3.0, len(rt))
    return Recording(t, odom, rt, rs, rm, ring, metadata={"source": "bad_inputs"})


def carmen_text(tmp: Path) -> bytes:
    from sonarslam.pipeline.formats import carmen
    p = tmp / "_plain.clf"
    carmen.write(small_sonar_recording(), p)
    data = p.read_bytes()
    p.unlink()
    return data


def corrupt_gzip_carmen(tmp: Path) -> Path:
    """1. A gzip stream whose deflate data is damaged: zlib.error (was: out of read_text_lines_head)."""
    gz = bytearray(gzip.compress(carmen_text(tmp), mtime=0))
    # Bytes 10.. are the deflate stream; set the block type bits of the first block to 3 (reserved).
    gz[10] |= 0x06
    p = tmp / "run.clf.gz"
    p.write_bytes(bytes(gz))
    return p


def truncated_gzip_player(tmp: Path) -> Path:
    """2. A gzip file cut short inside its first line: EOFError (was: out of player.looks_like_player, which
    click turned into a bare "Aborted.")."""
    text = ("0000000001.000 localhost 6665 position2d 00 001 001 0 0 0 0 0 0 0\n" * 40).encode()
    gz = gzip.compress(text, mtime=0)
    p = tmp / "run.log.gz"
    p.write_bytes(gz[:12])
    return p


def recording_mcap(tmp: Path) -> Path:
    from sonarslam.pipeline.mcap_io import write_recording
    p = tmp / "_good.mcap"
    write_recording(small_sonar_recording(), p)
    return p


def corrupt_zstd_mcap(tmp: Path) -> Path:
    """3. An MCAP whose zstd chunk is damaged (its frame's magic number zeroed): zstandard.ZstdError (was:
    out of mcap_io._iter_raw)."""
    src = recording_mcap(tmp)
    data = bytearray(src.read_bytes())
    off = _chunk_records_length_offset(bytes(data), src) + 8
    data[off:off + 4] = b"\x00\x00\x00\x00"
    p = tmp / "zstd.mcap"
    p.write_bytes(bytes(data))
    src.unlink()
    return p


def short_mcap(tmp: Path) -> Path:
    """4. struct.error from the mcap reader's read8: a footer whose summary is one MessageIndex record whose
    array claims 1600 bytes, which runs off the end of the 64-byte file."""
    index = b"\x07" + struct.pack("<Q", 14) + struct.pack("<HI", 1, 1600) + b"\x00" * 8
    footer = b"\x02" + struct.pack("<Q", 20) + struct.pack("<QQI", 8, 0, 0)
    p = tmp / "short.mcap"
    p.write_bytes(MCAP_MAGIC + index + footer + MCAP_MAGIC)
    return p


def _chunk_records_length_offset(data: bytes, src: Path) -> int:
    from mcap.reader import make_reader
    with open(src, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[0]
    # The chunk record: opcode, length, then message start/end time, uncompressed size, uncompressed crc,
    # the compression string, and the u64 length of the compressed records.
    off = ci.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4
    return off + 4 + struct.unpack_from("<I", data, off)[0]


def forged_length_mcap(tmp: Path) -> Path:
    """5. A chunk whose records length claims 2**62 bytes (its record's own length is fine): MemoryError,
    the reader allocated what the file claims."""
    src = recording_mcap(tmp)
    data = bytearray(src.read_bytes())
    struct.pack_into("<Q", data, _chunk_records_length_offset(bytes(data), src), 2 ** 62)
    p = tmp / "forged.mcap"
    p.write_bytes(bytes(data))
    src.unlink()
    return p


def forged_header_length_mcap(tmp: Path) -> Path:
    """A Header record claiming 2**62 bytes (refused by the record size limit = the file's size)."""
    p = tmp / "forged_header.mcap"
    p.write_bytes(MCAP_MAGIC + b"\x01" + struct.pack("<Q", 2 ** 62) + b"ros2" + b"\x00" * 16 + MCAP_MAGIC)
    return p


def ring_with_inf(tmp: Path, value: str = ".inf") -> Path:
    """6. A ring file with ``radiation_type: .inf`` (or 1e999): OverflowError (was: out of rings.py)."""
    import yaml
    d = ring_to_dict(ring_from_name("thesis-ez0-5"))
    text = yaml.safe_dump(d, sort_keys=False).replace("radiation_type: 0", f"radiation_type: {value}", 1)
    p = tmp / "ring.yaml"
    p.write_text(text)
    return p


def mat_with_type0_element(tmp: Path) -> Path:
    """Found by fuzz/run.py matlab: the thesis workspace (written by formats.matlab.write) whose saved_pose
    values element has data type 0. scipy.io.loadmat 1.17 crashed the interpreter on it (SIGSEGV)."""
    from sonarslam.pipeline.formats import matlab
    from sonarslam.pipeline.recording import Recording
    m = small_sonar_recording(6)
    rec = Recording(m.odom_t, m.odom_pose, np.repeat(m.odom_t, 5), np.tile(np.arange(5), 6),
                    np.full(30, 1.5), m.ring)
    p = tmp / "type0.mat"
    matlab.write(rec, p)
    data = bytearray(p.read_bytes())
    name = data.index(b"saved_pose")          # the name element's data; its 10 bytes are padded to 16
    struct.pack_into("<I", data, name + 16, 0)
    p.write_bytes(bytes(data))
    return p


def mat_with_sparse_flags(tmp: Path) -> Path:
    """Found by fuzz/run.py matlab: saved_pose's array flags say sparse (class 5, with the complex, global
    and logical bits) over dense data; scipy.io.loadmat 1.17 crashed the interpreter on it (SIGSEGV)."""
    p = mat_with_type0_element(tmp)
    data = bytearray(p.read_bytes())
    name = data.index(b"saved_pose")
    struct.pack_into("<I", data, name + 16, 9)                # undo the type-0 damage
    flags = name - 8 - 16 - 8                                 # name tag, dims element (16), flags payload
    struct.pack_into("<I", data, flags, 0xFFFFFF05)
    p = tmp / "sparse.mat"
    p.write_bytes(bytes(data))
    return p


def carmen_zero_beam_laser(tmp: Path) -> Path:
    """Found by fuzz/run.py carmen: a ROBOTLASER1 line with 0 beams reached the virtual ring (numpy
    ValueError: zero-size array to reduction operation minimum)."""
    p = tmp / "zero.clf"
    p.write_text("ODOM 0 0 0 0 0 0 1.0 h 1.0\n"
                 "ROBOTLASER1 0 -1.5 3.0 0.33 8.0 0.01 0 0 0 0 0 0 0 0 0 0 0 0 0 0 1.05 h 1.05\n"
                 "ODOM 0.1 0 0 0 0 0 1.2 h 1.2\n")
    return p


def carmen_bad_param(tmp: Path) -> Path:
    """Found by fuzz/run.py carmen: PARAM robot_frontlaser_offset that is not a number (ValueError from
    float())."""
    p = tmp / "param.clf"
    beams = " ".join(["2.5"] * 180)
    p.write_text("PARAM robot_frontlaser_offset 0.0x4\nODOM 0 0 0 0 0 0 1.0 h 1.0\n"
                 f"FLASER 180 {beams} 0 0 0 0 0 0 1.05 h 1.05\nODOM 0.1 0 0 0 0 0 1.2 h 1.2\n")
    return p


def columns_description_without_key(tmp: Path) -> Path:
    """Found by fuzz/run.py columns: a description (written by formats.columns.write) whose long ranges
    table lacks range_column (KeyError)."""
    import yaml
    from sonarslam.pipeline.formats import columns
    columns.write(small_sonar_recording(8), tmp / "log.txt")
    p = tmp / "log.txt.columns.yaml"
    d = yaml.safe_load(p.read_text())
    del d["ranges"]["range_column"]
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p
