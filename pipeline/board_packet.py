"""Decoder of the sonar board's packets (spec/sonar_packet.md), both forms.

thesis:   ``>0098,03CF,03E8,1934,FFFF\\r\\n``
extended: ``>0098,03CF,03E8,1934,FFFF,#002A*0A\\r\\n`` (sequence number + NMEA-style XOR checksum)

Values are millimetres (16-bit); ``0xFFFF`` means no reading. :func:`values_to_metres` turns them
into metres with NaN for "no reading" (the ``Recording`` convention for no echo).

The stream decoder follows the spec's resynchronisation rules exactly (``>`` starts a frame, LF
ends it, a second ``>`` truncates, 96-byte limit): every rejected frame is counted by its reason
and never returned as ranges. The same rules are implemented in C (firmware/src/model/packet.c);
both are tested against spec/packet_vectors.json.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from sonarslam.errors import SonarslamError

NO_READING = 0xFFFF
MAX_VALUES = 16
MAX_FRAME_BYTES = 96
DEFAULT_VALUE_COUNT = 5

#: Reason names of the spec, in the order the C decoder numbers them.
ERROR_REASONS = (
    "truncated", "overlong", "bad_start", "bad_frame", "missing_cr", "bad_checksum_field",
    "bad_checksum", "bad_sequence", "bad_value", "bad_count",
)

_HEX = frozenset(b"0123456789ABCDEF")


class BoardPacketError(SonarslamError):
    """A frame or capture breaks a rule of spec/sonar_packet.md; ``reason`` is the spec's name."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class BoardPacket:
    """One decoded packet. ``values_mm``: one per sonar, module order, NO_READING = none."""

    form: str                       # "thesis" | "extended"
    values_mm: tuple[int, ...]
    sequence: int | None            # extended form only
    offset: int = 0                 # byte offset of its '>' in the stream

    def ranges_m(self) -> np.ndarray:
        """Ranges in metres, NaN where the board had no reading."""
        return values_to_metres(self.values_mm)


@dataclass
class StreamResult:
    """What a stream held: the packets in order and every rejection counted by reason."""

    packets: list[BoardPacket] = field(default_factory=list)
    errors: dict[str, int] = field(default_factory=dict)
    noise_bytes: int = 0
    lost: int = 0                   # extended packets missing by sequence gaps
    duplicates: int = 0
    sequence_resets: int = 0

    def ranges_m(self) -> np.ndarray:
        """(N, value_count) metres of all packets, NaN for no reading."""
        if not self.packets:
            return np.zeros((0, 0))
        return values_to_metres(np.array([p.values_mm for p in self.packets]))


def values_to_metres(values_mm) -> np.ndarray:
    """Millimetre values (any shape) -> float metres; NO_READING -> NaN."""
    v = np.asarray(values_mm, dtype=np.int64)
    out = v.astype(np.float64) / 1000.0
    out[v == NO_READING] = np.nan
    return out


def checksum(body: bytes) -> int:
    """XOR of the bytes (the bytes between '>' and '*')."""
    x = 0
    for b in body:
        x ^= b
    return x


def _is_hex(chunk: bytes) -> bool:
    return all(b in _HEX for b in chunk)


def decode_packet(frame: bytes, value_count: int = DEFAULT_VALUE_COUNT, offset: int = 0) -> BoardPacket:
    """Decode exactly one frame (``>`` through LF). ``value_count`` 0 accepts 1..16 values.

    Raises BoardPacketError whose ``reason`` is the first broken rule in the spec's order.
    """
    frame = bytes(frame)
    where = f"packet at byte {offset}"
    if not frame or frame[-1:] != b"\n":
        raise BoardPacketError("truncated", f"{where}: ends before LF (truncated)")
    if frame[0:1] != b">":
        raise BoardPacketError("bad_start", f"{where}: first byte {frame[0:1]!r} is not '>'")
    inner = frame[1:-1]
    if b">" in inner or b"\n" in inner:
        raise BoardPacketError("bad_frame", f"{where}: '>' or LF inside the frame")
    if len(frame) < 2 or frame[-2:-1] != b"\r":
        raise BoardPacketError("missing_cr", f"{where}: LF not preceded by CR")
    body = frame[1:-2]
    fields_part = body
    form = "thesis"
    sequence = None
    star = body.find(b"*")
    if star >= 0:
        cs = body[star + 1:]
        if len(cs) != 2 or not _is_hex(cs):
            raise BoardPacketError("bad_checksum_field",
                                   f"{where}: checksum field {cs!r} is not 2 uppercase hex digits before CR")
        want, got = int(cs, 16), checksum(body[:star])
        if want != got:
            raise BoardPacketError("bad_checksum", f"{where}: checksum {want:02X} but bytes XOR to {got:02X}")
        form = "extended"
        fields_part = body[:star]
        seq = fields_part[-6:]
        if len(fields_part) < 6 or seq[:2] != b",#" or not _is_hex(seq[2:]):
            raise BoardPacketError("bad_sequence", f"{where}: extended form must end in ',#' + 4 hex digits")
        sequence = int(seq[2:], 16)
        fields_part = fields_part[:-6]
    values = []
    for i, f in enumerate(fields_part.split(b",")):
        if i >= MAX_VALUES:
            raise BoardPacketError("bad_count", f"{where}: more than {MAX_VALUES} values")
        if len(f) != 4 or not _is_hex(f):
            raise BoardPacketError("bad_value", f"{where}: value {i} is {f!r}, not 4 uppercase hex digits")
        values.append(int(f, 16))
    if value_count and len(values) != value_count:
        raise BoardPacketError("bad_count", f"{where}: {len(values)} values, expected {value_count}")
    return BoardPacket(form, tuple(values), sequence, offset)


class PacketStreamDecoder:
    """Incremental decoder: ``feed`` bytes as they arrive, ``finish`` at the end of the stream."""

    def __init__(self, value_count: int = DEFAULT_VALUE_COUNT):
        self.value_count = value_count
        self.result = StreamResult()
        self._frame = bytearray()
        self._in_frame = False
        self._frame_offset = 0
        self._pos = 0
        self._last_seq: int | None = None

    def _error(self, reason: str) -> None:
        self.result.errors[reason] = self.result.errors.get(reason, 0) + 1

    def _track(self, pkt: BoardPacket) -> None:
        if pkt.sequence is None:
            return
        if self._last_seq is not None:
            d = (pkt.sequence - self._last_seq) % 65536
            if d == 0:
                self.result.duplicates += 1
            elif d > 32768:
                self.result.sequence_resets += 1
            else:
                self.result.lost += d - 1
        self._last_seq = pkt.sequence

    def feed(self, data: bytes) -> list[BoardPacket]:
        """Consume bytes; returns the packets completed by them (also kept in ``result``)."""
        out = []
        for b in bytes(data):
            pos = self._pos
            self._pos += 1
            if b == 0x3E:   # '>'
                if self._in_frame:
                    self._error("truncated")
                self._in_frame = True
                self._frame = bytearray(b">")
                self._frame_offset = pos
                continue
            if not self._in_frame:
                self.result.noise_bytes += 1
                continue
            if len(self._frame) >= MAX_FRAME_BYTES:
                self._in_frame = False
                self._error("overlong")
                continue
            self._frame.append(b)
            if b != 0x0A:
                continue
            self._in_frame = False
            try:
                pkt = decode_packet(bytes(self._frame), self.value_count, self._frame_offset)
            except BoardPacketError as e:
                self._error(e.reason)
                continue
            self._track(pkt)
            self.result.packets.append(pkt)
            out.append(pkt)
        return out

    def finish(self) -> StreamResult:
        """End of stream: an open frame counts as truncated. Returns the result."""
        if self._in_frame:
            self._in_frame = False
            self._error("truncated")
        return self.result


def decode_stream(data: bytes, value_count: int = DEFAULT_VALUE_COUNT) -> StreamResult:
    """Decode a whole byte stream (see the spec's "Reading a stream")."""
    dec = PacketStreamDecoder(value_count)
    dec.feed(data)
    return dec.finish()


def read_capture(path, value_count: int = DEFAULT_VALUE_COUNT) -> StreamResult:
    """Decode a raw capture of the board's serial line (the bytes as received, no framing added).

    Raises BoardPacketError if the file cannot be read. An empty file gives an empty result.
    """
    p = os.fspath(path)
    try:
        with open(p, "rb") as f:
            data = f.read()
    except OSError as e:
        raise BoardPacketError("io", f"{p}: cannot read capture: {e.strerror}") from e
    return decode_stream(data, value_count)
