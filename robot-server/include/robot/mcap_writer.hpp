// A small MCAP writer (https://mcap.dev/spec) and a CDR serializer for the ROS 2 messages the
// recorder writes.  No chunks, no compression: Header, Schema, Channel and Message records in
// the data section, each written whole and flushed, so a crash or power loss leaves the file
// readable up to the last complete record (a stream reader stops at the partial one).  close()
// adds Metadata, DataEnd, a summary (Schema, Channel, Statistics, Metadata Index records) and
// the Footer, with the summary CRC.
#pragma once
#include <cstdint>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

namespace robot {

/// CRC-32 (ISO-HDLC, the polynomial MCAP uses), incremental: crc32(data, n, previous).
std::uint32_t crc32(const void* data, std::size_t n, std::uint32_t crc = 0);

/// XCDR1 little-endian encoder as ROS 2 (Fast DDS) writes it: 4-byte encapsulation header
/// 00 01 00 00, then fields aligned to their own size relative to the end of that header.
class CdrWriter {
 public:
  CdrWriter() { buf_ = {0x00, 0x01, 0x00, 0x00}; }
  void u8(std::uint8_t v) { buf_.push_back(v); }
  void u32(std::uint32_t v) { put(&v, 4); }
  void i32(std::int32_t v) { put(&v, 4); }
  void f32(float v) { put(&v, 4); }
  void f64(double v) { put(&v, 8); }
  /// CDR string: uint32 length including the terminating NUL, the bytes, NUL.
  void str(const std::string& s);
  void stamp(double t_s);  // builtin_interfaces/Time
  void header(double t_s, const std::string& frame);  // std_msgs/Header
  const std::vector<std::uint8_t>& bytes() const { return buf_; }

 private:
  void align(std::size_t n) {
    while ((buf_.size() - 4) % n) buf_.push_back(0);
  }
  void put(const void* p, std::size_t n) {  // little-endian host assumed (x86, ARM)
    align(n);
    const auto* b = static_cast<const std::uint8_t*>(p);
    buf_.insert(buf_.end(), b, b + n);
  }
  std::vector<std::uint8_t> buf_;
};

class McapWriter {
 public:
  McapWriter() = default;
  ~McapWriter();
  McapWriter(const McapWriter&) = delete;
  McapWriter& operator=(const McapWriter&) = delete;

  /// Creates the file and writes the magic and the Header record (profile, library).
  bool open(const std::string& path, const std::string& profile, const std::string& library,
            std::string& msg);
  /// Schema record; returns its id (>= 1).
  std::uint16_t add_schema(const std::string& name, const std::string& encoding,
                           const std::string& data);
  /// Channel record; returns its id.
  std::uint16_t add_channel(std::uint16_t schema_id, const std::string& topic,
                            const std::string& message_encoding,
                            const std::map<std::string, std::string>& metadata = {});
  /// Message record (sequence counted per channel), log_time = publish_time = t_ns.
  void add_message(std::uint16_t channel_id, std::uint64_t t_ns, const std::uint8_t* data,
                   std::size_t n);
  void add_metadata(const std::string& name, const std::map<std::string, std::string>& kv);
  /// Flushes the stdio buffer to the kernel (fflush); fsync_too also to the disk.
  void flush(bool fsync_too = false);
  /// Writes DataEnd, the summary and the Footer and closes; false if any write failed.
  bool close();
  bool ok() const { return f_ != nullptr && !failed_; }
  std::uint64_t message_count() const { return n_messages_; }

 private:
  void record(std::uint8_t op, const std::vector<std::uint8_t>& body, bool data_section = true);
  std::FILE* f_ = nullptr;
  bool failed_ = false;
  std::uint64_t pos_ = 0;
  std::uint32_t data_crc_ = 0;
  std::vector<std::vector<std::uint8_t>> schema_recs_, channel_recs_;
  std::map<std::uint16_t, std::uint32_t> seq_;
  std::map<std::uint16_t, std::uint64_t> per_channel_;
  struct MetaIndex {
    std::uint64_t offset, length;
    std::string name;
  };
  std::vector<MetaIndex> meta_;
  std::uint64_t n_messages_ = 0, t_min_ = 0, t_max_ = 0;
  std::uint16_t next_schema_ = 1, next_channel_ = 0;
};

}  // namespace robot
