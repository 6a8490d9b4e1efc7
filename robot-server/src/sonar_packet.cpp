#include "robot/sonar_packet.hpp"

namespace robot {

const char* packet_error_name(PacketError e) {
  switch (e) {
    case PacketError::kNone: return "none";
    case PacketError::kTruncated: return "truncated";
    case PacketError::kOverlong: return "overlong";
    case PacketError::kBadStart: return "bad_start";
    case PacketError::kBadFrame: return "bad_frame";
    case PacketError::kMissingCr: return "missing_cr";
    case PacketError::kBadChecksumField: return "bad_checksum_field";
    case PacketError::kBadChecksum: return "bad_checksum";
    case PacketError::kBadSequence: return "bad_sequence";
    case PacketError::kBadValue: return "bad_value";
    case PacketError::kBadCount: return "bad_count";
  }
  return "?";
}

namespace {
// Uppercase hex digit value, -1 otherwise (lowercase is corruption per the spec).
int hexval(std::uint8_t c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}
bool hex_n(const std::uint8_t* p, std::size_t n, unsigned& v) {
  v = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const int h = hexval(p[i]);
    if (h < 0) return false;
    v = v * 16 + static_cast<unsigned>(h);
  }
  return true;
}
}  // namespace

PacketError decode_frame(const std::uint8_t* f, std::size_t n, std::size_t value_count,
                         BoardPacket& out) {
  // 1. framing
  if (n == 0 || f[n - 1] != '\n') return PacketError::kTruncated;
  if (f[0] != '>') return PacketError::kBadStart;
  for (std::size_t i = 1; i + 1 < n; ++i)
    if (f[i] == '>' || f[i] == '\n') return PacketError::kBadFrame;
  // 2. CR before LF
  if (n < 2 || f[n - 2] != '\r') return PacketError::kMissingCr;
  const std::uint8_t* body = f + 1;
  std::size_t body_n = n >= 3 ? n - 3 : 0;  // between '>' and CR
  if (n < 3) body_n = 0;
  // 3. checksum (first '*')
  std::size_t fields_n = body_n;
  BoardPacket p;
  for (std::size_t i = 0; i < body_n; ++i) {
    if (body[i] != '*') continue;
    unsigned want = 0;
    if (body_n - i - 1 != 2 || !hex_n(body + i + 1, 2, want)) return PacketError::kBadChecksumField;
    unsigned got = 0;
    for (std::size_t k = 0; k < i; ++k) got ^= body[k];
    if (want != got) return PacketError::kBadChecksum;
    p.extended = true;
    fields_n = i;
    unsigned seq = 0;
    if (fields_n < 6 || body[fields_n - 6] != ',' || body[fields_n - 5] != '#' ||
        !hex_n(body + fields_n - 4, 4, seq))
      return PacketError::kBadSequence;
    p.sequence = static_cast<int>(seq);
    fields_n -= 6;
    break;
  }
  // 4. values, left to right (split at ','; an empty field is a bad value)
  std::size_t start = 0, idx = 0;
  while (true) {
    std::size_t end = start;
    while (end < fields_n && body[end] != ',') ++end;
    if (idx >= kMaxPacketValues) return PacketError::kBadCount;
    unsigned v = 0;
    if (end - start != 4 || !hex_n(body + start, 4, v)) return PacketError::kBadValue;
    p.values_mm[idx++] = static_cast<std::uint16_t>(v);
    if (end >= fields_n) break;
    start = end + 1;
  }
  p.n_values = idx;
  // 5. count
  if (value_count != 0 && idx != value_count) return PacketError::kBadCount;
  out = p;
  return PacketError::kNone;
}

void PacketStreamDecoder::track(const BoardPacket& p) {
  if (p.sequence < 0) return;
  if (last_seq_ >= 0) {
    const unsigned d = (static_cast<unsigned>(p.sequence) - static_cast<unsigned>(last_seq_)) & 0xFFFFu;
    if (d == 0) ++c_.duplicates;
    else if (d > 32768u) ++c_.sequence_resets;
    else c_.lost += d - 1;
  }
  last_seq_ = p.sequence;
}

bool PacketStreamDecoder::feed(std::uint8_t b, BoardPacket& out) {
  if (b == '>') {
    if (in_frame_) ++c_.errors[static_cast<int>(PacketError::kTruncated)];
    in_frame_ = true;
    frame_[0] = b;
    len_ = 1;
    return false;
  }
  if (!in_frame_) {
    ++c_.noise_bytes;
    return false;
  }
  if (len_ >= kMaxFrameBytes) {  // the 97th byte belongs to the dropped frame
    in_frame_ = false;
    ++c_.errors[static_cast<int>(PacketError::kOverlong)];
    return false;
  }
  frame_[len_++] = b;
  if (b != '\n') return false;
  in_frame_ = false;
  BoardPacket p;
  const PacketError e = decode_frame(frame_.data(), len_, value_count_, p);
  if (e != PacketError::kNone) {
    ++c_.errors[static_cast<int>(e)];
    return false;
  }
  track(p);
  ++c_.packets;
  out = p;
  return true;
}

void PacketStreamDecoder::finish() {
  if (in_frame_) {
    in_frame_ = false;
    ++c_.errors[static_cast<int>(PacketError::kTruncated)];
  }
}

}  // namespace robot
