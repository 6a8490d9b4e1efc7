#!/usr/bin/env python3
"""spec/packet_vectors.json -> a C header of the same vectors for the cmocka tests.

Usage: vectors_to_c.py IN.json OUT.h. Strings become C string literals with every
byte escaped (so NUL and 0xFF survive) plus an explicit length.
"""
import json
import sys

ERRORS = ["ok", "truncated", "overlong", "bad_start", "bad_frame", "missing_cr", "bad_checksum_field",
          "bad_checksum", "bad_sequence", "bad_value", "bad_count"]


def lit(s: str) -> str:
    return '"' + "".join("\\x%02x" % b for b in s.encode("latin-1")) + '"'


def main(src: str, dst: str) -> None:
    d = json.load(open(src, encoding="utf-8"))
    o = ["/* generated from spec/packet_vectors.json by tools/vectors_to_c.py: do not edit */",
         "#include <stddef.h>", "#include <stdint.h>",
         f"#define VEC_VALUE_COUNT {d['value_count']}u",
         "typedef struct { const char *name; const char *bytes; size_t len; int valid; int extended;",
         "  uint16_t values[16]; uint8_t count; uint16_t sequence; const char *error; int single_only; } PacketVector;",
         "typedef struct { const char *name; const char *bytes; size_t len; size_t npackets;",
         "  uint16_t values[8][16]; int extended[8]; uint16_t sequence[8]; uint32_t errors[%d];" % len(ERRORS),
         "  uint32_t noise, lost, duplicates, resets; } StreamVector;",
         "static const PacketVector k_packet_vectors[] = {"]
    for p in d["packets"]:
        vals = p.get("values") or []
        o.append("  {%s, %s, %du, %d, %d, {%s}, %du, %du, %s, %d}," % (
            lit(p["name"]), lit(p["bytes"]), len(p["bytes"].encode("latin-1")), int(p["valid"]),
            int(p.get("form") == "extended"), ", ".join(str(v) for v in vals) or "0", len(vals),
            p.get("sequence") or 0, lit(p.get("error", "ok")), int(p.get("single_frame_only", False))))
    o.append("};")
    o.append("static const StreamVector k_stream_vectors[] = {")
    for s in d["streams"]:
        pk = s["packets"]
        assert len(pk) <= 8
        vals = ", ".join("{%s}" % ", ".join(str(v) for v in p["values"]) for p in pk) or "{0}"
        ext = ", ".join(str(int(p["form"] == "extended")) for p in pk) or "0"
        seq = ", ".join(str(p["sequence"] or 0) for p in pk) or "0"
        errs = ", ".join(str(s["errors"].get(e, 0)) for e in ERRORS)
        for e in s["errors"]:
            assert e in ERRORS, e
        o.append("  {%s, %s, %du, %du, {%s}, {%s}, {%s}, {%s}, %du, %du, %du, %du}," % (
            lit(s["name"]), lit(s["bytes"]), len(s["bytes"].encode("latin-1")), len(pk), vals, ext, seq, errs,
            s["noise_bytes"], s["lost"], s["duplicates"], s["sequence_resets"]))
    o.append("};")
    with open(dst, "w", encoding="ascii") as f:
        f.write("\n".join(o) + "\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
