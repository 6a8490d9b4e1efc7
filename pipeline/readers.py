"""Log readers behind one entry point: ``load_recording(path, ring=None, fmt=None, options=None) -> Recording``.

Each format is one adapter registered in ``READERS`` with the file suffixes it claims; ``fmt`` picks one
by name, otherwise ``detect_format`` looks at the file (magic bytes and first lines, then the suffix).
``options`` are the adapter's reader options (topic names, conventions; see each module in
``pipeline/formats``), passed as keyword arguments: ``spec.read(path, ring, **options)``.

The native format is MCAP with ROS 2 messages in the sonarslam layout (``mcap_io``); an MCAP file without
that layout (no ``/sonar/<i>`` Range topics) is read by the generic ROS reader.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

from sonarslam.errors import user_path

from . import mcap_io
from .recording import Recording, RecordingError, Ring


@dataclass(frozen=True)
class ReaderSpec:
    name: str
    suffixes: tuple[str, ...]
    read: Callable[..., Recording]          # read(path, ring, **options)
    description: str


READERS: dict[str, ReaderSpec] = {}


def register(spec: ReaderSpec) -> None:
    READERS[spec.name] = spec


def _has_native_layout(path: Path) -> bool:
    """True if the MCAP file has /sonar/<i> topics (or cannot be summarised: the native reader then
    reports the damage itself)."""
    from mcap.reader import make_reader
    try:
        raw, f = mcap_io.open_checked(path)
        with raw:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - a damaged file is the native reader's to report
        return True
    if summary is None:
        return True
    return any(mcap_io.SONAR_TOPIC_RE.match(c.topic) for c in summary.channels.values())


def _read_mcap(path: Path, ring: Optional[Ring], **options) -> Recording:
    if not options and _has_native_layout(path):
        return mcap_io.read_recording(path, ring=ring)
    from .formats import rosbag
    return rosbag.read(path, ring, **options)


def _read_rosbag(path, ring, **options):
    from .formats import rosbag
    return rosbag.read(path, ring, **options)


def _read_carmen(path, ring, **options):
    from .formats import carmen
    return carmen.read(path, ring, **options)


def _read_player(path, ring, **options):
    from .formats import player
    return player.read(path, ring, **options)


def _read_matlab(path, ring, **options):
    from .formats import matlab
    return matlab.read(path, ring, **options)


def _read_columns(path, ring, **options):
    from .formats import columns
    if "description" not in options and Path(path).suffix.lower() not in (".yaml", ".yml"):
        pre = columns.sniff_preset(Path(path))
        if pre is not None:
            options = dict(options, description=pre)
    return columns.read(path, ring, **options)


def _read_board_capture(path, ring, **options):
    from .formats import board_capture
    return board_capture.read(path, ring, **options)


def _preset_reader(name: str):
    def read(path, ring, **options):
        from .formats import columns
        return columns.read(path, ring, description=name, **options)
    return read


register(ReaderSpec("mcap", (".mcap",), _read_mcap,
                    "MCAP with ROS 2 messages: the sonarslam Recording layout, else any ROS 2 MCAP (generic ROS reader)"))
register(ReaderSpec("rosbag", (".bag", ".db3"), _read_rosbag,
                    "ROS 1 bag (any suffix, by magic) or rosbag2 folder: Range / LaserScan (virtual ring) / "
                    "Crazyflie RawData, Odometry or TF"))
register(ReaderSpec("carmen", (".clf", ".clf.gz", ".log.gz"), _read_carmen,
                    "CARMEN text log (plain or gzip): ODOM, FLASER, ROBOTLASER1, SONAR, TRUEPOS, PARAM"))
register(ReaderSpec("player", (".plog",), _read_player,
                    "Player/Stage writelog: position2d, sonar (+ geometry), ranger (+ geometry)"))
register(ReaderSpec("matlab", (".mat",), _read_matlab,
                    "the thesis' Matlab workspace (saved_readings mm, saved_pose mm + deg)"))
register(ReaderSpec("board-capture", (".sonarcap",), _read_board_capture,
                    "raw capture of the sonar board's serial stream (spec/sonar_packet.md) + an odometry CSV"))
register(ReaderSpec("columns", (".columns.yaml", ".csv", ".txt"), _read_columns,
                    "column-mapped CSV / whitespace text with a YAML description (or a built-in preset)"))
for _name, _desc in (("udacity-pioneer8", "sonar_udacity_pioneer8 text files (ms, mm, 0.1 deg)"),
                     ("crazyflie-csv", "sparse_tof_crazyflie CSV dumps"),
                     ("hobby-bigwheelbot", "ultrasonic_hobby_bigwheelbot Data.txt (9 fields, no timestamps)"),
                     ("hobby-bigwheelbot-old", "ultrasonic_hobby_bigwheelbot Garage runs (5 fields, unverified)")):
    register(ReaderSpec(_name, (), _preset_reader(_name), _desc))


def detect_format(path: Path) -> str:
    """The reader for a file: by content where the suffix is ambiguous (.log, .txt, .csv), else by suffix."""
    path = Path(path)
    from .formats import carmen, columns, decoding, player, rosbag
    with decoding(path):
        return _detect_format(path)


def _detect_format(path: Path) -> str:
    from .formats import carmen, columns, player, rosbag
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "rosbag"
        raise RecordingError(f"{path}: a folder that is not a rosbag2 recording (no metadata.yaml)")
    if rosbag.is_ros1_bag(path):
        return "rosbag"
    name = path.name.lower()
    if name.endswith((".log", ".txt", ".gz", ".clf", ".plog")) and not name.endswith(".mcap"):
        if carmen.looks_like_carmen(path):
            return "carmen"
        if player.looks_like_player(path):
            return "player"
    if name.endswith((".txt", ".csv")) and columns.sniff_preset(path):
        return columns.sniff_preset(path)
    for spec in READERS.values():
        if any(name.endswith(s) for s in spec.suffixes):
            return spec.name
    raise RecordingError(f"{path}: cannot tell the log format from the file; give --format "
                         f"({', '.join(sorted(READERS))})")


def load_recording(path: str | Path, ring: Ring | None = None, fmt: str | None = None,
                   options: Optional[dict[str, Any]] = None) -> Recording:
    """Read any supported log; ``ring`` supplies or overrides the geometry, ``options`` go to the adapter."""
    from .formats import decoding
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: file does not exist")
    if fmt is not None and fmt not in READERS:
        raise RecordingError(f"unknown format {fmt!r}: known formats are {', '.join(sorted(READERS))}")
    # The one rule for damaged input: whatever a decoder throws becomes a FormatError naming the file;
    # a path that cannot be opened (no permission, a file where a folder should be) a UserPathError.
    with user_path(path, "log"), decoding(path):
        name = fmt or detect_format(path)
        rec = READERS[name].read(path, ring, **(options or {}))
    if ring is not None and rec.ring is not ring:
        rec = rec.with_ring(ring)
    return rec
