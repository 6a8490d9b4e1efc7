// Decoder of the sonar board's serial packets (spec/sonar_packet.md), both forms:
//   thesis   ">0098,03CF,03E8,1934,FFFF\r\n"
//   extended ">0098,03CF,03E8,1934,FFFF,#002A*0A\r\n"   (sequence number + XOR checksum)
// A line-by-line port of the spec's rules (the same as firmware/src/model/packet.c and
// pipeline/board_packet.py): '>' starts a frame, LF ends it, a second '>' truncates the open
// frame, 96 bytes at most; every rejected frame is counted by its reason and never returned.
// Tested against spec/packet_vectors.json.  No allocation after construction.
#pragma once
#include <array>
#include <cstddef>
#include <cstdint>

namespace robot {

constexpr std::uint16_t kNoReading = 0xFFFF;
constexpr std::size_t kMaxPacketValues = 16;
constexpr std::size_t kMaxFrameBytes = 96;

/// Reasons in the order of the spec (and of the C decoder's numbering).
enum class PacketError : int {
  kNone = -1,
  kTruncated = 0,
  kOverlong,
  kBadStart,
  kBadFrame,
  kMissingCr,
  kBadChecksumField,
  kBadChecksum,
  kBadSequence,
  kBadValue,
  kBadCount,
};
constexpr int kPacketErrorCount = 10;
const char* packet_error_name(PacketError e);

struct BoardPacket {
  bool extended = false;                       // form: false = thesis
  std::size_t n_values = 0;
  std::array<std::uint16_t, kMaxPacketValues> values_mm{};  // kNoReading = none
  int sequence = -1;                           // extended form only, else -1
};

/// Decodes exactly one frame ('>' through LF).  `value_count` 0 accepts 1..16 values.
PacketError decode_frame(const std::uint8_t* frame, std::size_t n, std::size_t value_count,
                         BoardPacket& out);

struct StreamCounters {
  std::array<std::uint64_t, kPacketErrorCount> errors{};  // by PacketError
  std::uint64_t packets = 0;
  std::uint64_t noise_bytes = 0;
  std::uint64_t lost = 0;             // extended packets missing by sequence gaps
  std::uint64_t duplicates = 0;
  std::uint64_t sequence_resets = 0;
  std::uint64_t corrupt() const {
    std::uint64_t s = 0;
    for (auto e : errors) s += e;
    return s;
  }
};

/// Incremental stream decoder (the spec's "Reading a stream").
class PacketStreamDecoder {
 public:
  explicit PacketStreamDecoder(std::size_t value_count = 5) : value_count_(value_count) {}
  /// Feeds one byte; returns true when it completed a valid packet (then in `out`).
  bool feed(std::uint8_t b, BoardPacket& out);
  /// End of stream: an open frame counts as truncated.
  void finish();
  const StreamCounters& counters() const { return c_; }

 private:
  void track(const BoardPacket& p);
  std::size_t value_count_;
  std::array<std::uint8_t, kMaxFrameBytes> frame_{};
  std::size_t len_ = 0;
  bool in_frame_ = false;
  int last_seq_ = -1;
  StreamCounters c_;
};

}  // namespace robot
