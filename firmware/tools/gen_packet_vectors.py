#!/usr/bin/env python3
"""Write spec/packet_vectors.json: the shared test vectors of spec/sonar_packet.md.

Only the XOR checksums are computed here; every expected value, reason and count
is written by hand below from the rules of the spec (the C decoder, the Python
reader and the robot server's parser are then tested against the file, so a
mistake here shows up as a disagreement with three independent decoders).
Run: python3 firmware/tools/gen_packet_vectors.py > spec/packet_vectors.json
"""
import json
import sys
from functools import reduce


def cs(body: str) -> str:
    """NMEA-style checksum: XOR of the bytes between '>' and '*', 2 uppercase hex digits."""
    return "%02X" % reduce(lambda a, b: a ^ b, body.encode("latin-1"), 0)


def ext(values_hex: str, seq: int) -> str:
    body = f"{values_hex},#{seq:04X}"
    return f">{body}*{cs(body)}\r\n"


V = "0098,03CF,03E8,1934,FFFF"          # 152, 975, 1000, 6452 mm, no reading
VV = [152, 975, 1000, 6452, 65535]
Z = "0000,0000,0000,0000,0000"
good_ext = ext(V, 0x2A)
body_2a = f"{V},#002A"

packets = [
    # ---- valid ----
    {"name": "thesis_five_values", "bytes": f">{V}\r\n", "valid": True, "form": "thesis",
     "values": VV, "sequence": None},
    {"name": "extended_five_values", "bytes": good_ext, "valid": True, "form": "extended",
     "values": VV, "sequence": 0x2A},
    {"name": "thesis_all_zero", "bytes": f">{Z}\r\n", "valid": True, "form": "thesis",
     "values": [0, 0, 0, 0, 0], "sequence": None},
    {"name": "extended_sequence_ffff", "bytes": ext("1933,0001,0A0B,C0DE,FFFE", 0xFFFF), "valid": True,
     "form": "extended", "values": [6451, 1, 2571, 49374, 65534], "sequence": 65535},
    {"name": "extended_sequence_zero", "bytes": ext(Z, 0), "valid": True, "form": "extended",
     "values": [0, 0, 0, 0, 0], "sequence": 0},
    # ---- broken: each must be rejected for the reason given, never read as ranges ----
    {"name": "missing_cr", "bytes": f">{V}\n", "valid": False, "error": "missing_cr"},
    {"name": "cr_cr_lf", "bytes": f">{V}\r\r\n", "valid": False, "error": "bad_value"},
    {"name": "lowercase_hex_value", "bytes": ">0098,03cf,03E8,1934,FFFF\r\n", "valid": False, "error": "bad_value"},
    {"name": "three_digit_value", "bytes": ">098,03CF,03E8,1934,FFFF\r\n", "valid": False, "error": "bad_value"},
    {"name": "five_digit_value", "bytes": ">00098,03CF,03E8,1934,FFFF\r\n", "valid": False, "error": "bad_value"},
    {"name": "empty_value", "bytes": ">0098,,03E8,1934,FFFF\r\n", "valid": False, "error": "bad_value"},
    {"name": "space_in_value", "bytes": ">0098, 3CF,03E8,1934,FFFF\r\n", "valid": False, "error": "bad_value"},
    {"name": "trailing_comma", "bytes": f">{V},\r\n", "valid": False, "error": "bad_value"},
    {"name": "empty_body", "bytes": ">\r\n", "valid": False, "error": "bad_value"},
    {"name": "four_values", "bytes": ">0098,03CF,03E8,1934\r\n", "valid": False, "error": "bad_count"},
    {"name": "six_values", "bytes": f">{V},0001\r\n", "valid": False, "error": "bad_count"},
    {"name": "seventeen_values", "bytes": ">" + ",".join(["0001"] * 17) + "\r\n", "valid": False,
     "error": "bad_count"},
    {"name": "extended_four_values", "bytes": ext("0098,03CF,03E8,1934", 1), "valid": False, "error": "bad_count"},
    {"name": "checksum_wrong", "bytes": f">{body_2a}*00\r\n", "valid": False, "error": "bad_checksum"},
    {"name": "value_digit_flipped", "bytes": good_ext.replace("03CF", "03CE"), "valid": False,
     "error": "bad_checksum"},
    {"name": "sequence_digit_flipped", "bytes": good_ext.replace("#002A", "#002B"), "valid": False,
     "error": "bad_checksum"},
    {"name": "checksum_lowercase", "bytes": f">{body_2a}*{cs(body_2a).lower()}\r\n"
     if cs(body_2a).lower() != cs(body_2a) else f">{body_2a}*zz\r\n", "valid": False,
     "error": "bad_checksum_field"},
    {"name": "checksum_one_digit", "bytes": f">{body_2a}*{cs(body_2a)[0]}\r\n", "valid": False,
     "error": "bad_checksum_field"},
    {"name": "checksum_three_digits", "bytes": f">{body_2a}*{cs(body_2a)}0\r\n", "valid": False,
     "error": "bad_checksum_field"},
    {"name": "star_without_sequence", "bytes": f">{V}*{cs(V)}\r\n", "valid": False, "error": "bad_sequence"},
    {"name": "sequence_three_digits", "bytes": f">{V},#02A*{cs(V + ',#02A')}\r\n", "valid": False,
     "error": "bad_sequence"},
    {"name": "sequence_lowercase", "bytes": f">{V},#002a*{cs(V + ',#002a')}\r\n", "valid": False,
     "error": "bad_sequence"},
    {"name": "checksum_stripped", "bytes": f">{body_2a}\r\n", "valid": False, "error": "bad_value"},
    {"name": "not_starting_with_gt", "bytes": f"{V}\r\n", "valid": False, "error": "bad_start",
     "single_frame_only": True},
    {"name": "no_line_feed", "bytes": f">{V}\r", "valid": False, "error": "truncated"},
    {"name": "two_frames_in_one", "bytes": f">0098\r\n>{V}\r\n", "valid": False, "error": "bad_frame",
     "single_frame_only": True},
]


def seq_pkt(seq, values_hex=V):
    return ext(values_hex, seq)


def out(seq, values=VV, form="extended"):
    return {"form": form, "values": values, "sequence": seq}


def stream(name, data, pkts, errors=None, noise=0, lost=0, duplicates=0, resets=0):
    return {"name": name, "bytes": data, "packets": pkts, "errors": errors or {}, "noise_bytes": noise,
            "lost": lost, "duplicates": duplicates, "sequence_resets": resets}


streams = [
    stream("noise_between_packets", "xx" + seq_pkt(1) + "\x00\xff" + seq_pkt(2), [out(1), out(2)], noise=4),
    stream("truncated_then_valid", ">0098,03C" + seq_pkt(5), [out(5)], {"truncated": 1}),
    stream("sequence_gap", seq_pkt(1) + seq_pkt(4), [out(1), out(4)], lost=2),
    stream("duplicate_sequence", seq_pkt(7) + seq_pkt(7), [out(7), out(7)], duplicates=1),
    stream("board_restart", seq_pkt(0x1000) + seq_pkt(0), [out(0x1000), out(0)], resets=1),
    stream("sequence_wraps", seq_pkt(0xFFFF) + seq_pkt(0), [out(0xFFFF), out(0)]),
    # '>' + 95 'A' fill the 96-byte frame limit; the 96th 'A' overflows it (consumed
    # by the overlong frame); the other 4 'A' and CR LF are outside a frame: 6 noise bytes.
    stream("overlong_then_valid", ">" + "A" * 100 + "\r\n" + seq_pkt(9), [out(9)], {"overlong": 1}, noise=6),
    stream("truncated_at_end", seq_pkt(3) + ">0098", [out(3)], {"truncated": 1}),
    stream("corrupt_packet_counts_as_lost", seq_pkt(1) + seq_pkt(2).replace("03CF", "03CE") + seq_pkt(3),
           [out(1), out(3)], {"bad_checksum": 1}, lost=1),
    stream("thesis_packets", f">{V}\r\n>{Z}\r\n", [out(None, form="thesis"), out(None, [0] * 5, "thesis")]),
    stream("missing_cr_then_valid", f">{V}\n" + seq_pkt(8), [out(8)], {"missing_cr": 1}),
    stream("bare_line_ends", "\r\n\r\n", [], noise=4),
    stream("empty", "", []),
]

doc = {
    "spec": "spec/sonar_packet.md",
    "version": 1,
    "encoding": "each character of a 'bytes' string is one byte (code point 0-255, i.e. latin-1)",
    "value_count": 5,
    "no_reading": 65535,
    "packets": packets,
    "streams": streams,
}
json.dump(doc, sys.stdout, indent=1)
sys.stdout.write("\n")
