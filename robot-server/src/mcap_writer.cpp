#include "robot/mcap_writer.hpp"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <unistd.h>

namespace robot {

std::uint32_t crc32(const void* data, std::size_t n, std::uint32_t crc) {
  static std::uint32_t table[256];
  static bool init = [] {
    for (std::uint32_t i = 0; i < 256; ++i) {
      std::uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      table[i] = c;
    }
    return true;
  }();
  (void)init;
  const auto* p = static_cast<const std::uint8_t*>(data);
  crc = ~crc;
  for (std::size_t i = 0; i < n; ++i) crc = table[(crc ^ p[i]) & 0xFF] ^ (crc >> 8);
  return ~crc;
}

void CdrWriter::str(const std::string& s) {
  u32(static_cast<std::uint32_t>(s.size() + 1));
  buf_.insert(buf_.end(), s.begin(), s.end());
  buf_.push_back(0);
}

void CdrWriter::stamp(double t_s) {
  const std::int64_t ns = static_cast<std::int64_t>(std::llround(t_s * 1e9));
  i32(static_cast<std::int32_t>(ns / 1000000000));
  u32(static_cast<std::uint32_t>(ns % 1000000000));
}

void CdrWriter::header(double t_s, const std::string& frame) {
  stamp(t_s);
  str(frame);
}

namespace {
constexpr std::uint8_t kMagic[8] = {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'};
enum : std::uint8_t {
  kOpHeader = 0x01, kOpFooter = 0x02, kOpSchema = 0x03, kOpChannel = 0x04, kOpMessage = 0x05,
  kOpMetadata = 0x0C, kOpMetadataIndex = 0x0D, kOpStatistics = 0x0B, kOpDataEnd = 0x0F,
};
struct Body {
  std::vector<std::uint8_t> b;
  void raw(const void* p, std::size_t n) {
    const auto* c = static_cast<const std::uint8_t*>(p);
    b.insert(b.end(), c, c + n);
  }
  void u16(std::uint16_t v) { raw(&v, 2); }
  void u32(std::uint32_t v) { raw(&v, 4); }
  void u64(std::uint64_t v) { raw(&v, 8); }
  void str(const std::string& s) {
    u32(static_cast<std::uint32_t>(s.size()));
    raw(s.data(), s.size());
  }
  void map(const std::map<std::string, std::string>& m) {
    Body inner;
    for (const auto& kv : m) {
      inner.str(kv.first);
      inner.str(kv.second);
    }
    u32(static_cast<std::uint32_t>(inner.b.size()));
    raw(inner.b.data(), inner.b.size());
  }
};
}  // namespace

McapWriter::~McapWriter() {
  if (f_) close();
}

bool McapWriter::open(const std::string& path, const std::string& profile,
                      const std::string& library, std::string& msg) {
  f_ = std::fopen(path.c_str(), "wb");
  if (!f_) {
    msg = path + ": cannot create: " + std::strerror(errno);
    return false;
  }
  if (std::fwrite(kMagic, 1, 8, f_) != 8) failed_ = true;
  pos_ = 8;
  data_crc_ = crc32(kMagic, 8);
  Body b;
  b.str(profile);
  b.str(library);
  record(kOpHeader, b.b);
  flush();
  return !failed_;
}

void McapWriter::record(std::uint8_t op, const std::vector<std::uint8_t>& body, bool data) {
  if (!f_) return;
  std::uint8_t head[9];
  head[0] = op;
  const std::uint64_t len = body.size();
  std::memcpy(head + 1, &len, 8);
  // One fwrite per record part; stdio keeps them in order, flush() pushes them out.
  if (std::fwrite(head, 1, 9, f_) != 9) failed_ = true;
  if (!body.empty() && std::fwrite(body.data(), 1, body.size(), f_) != body.size()) failed_ = true;
  if (data) {
    data_crc_ = crc32(head, 9, data_crc_);
    data_crc_ = crc32(body.data(), body.size(), data_crc_);
  }
  pos_ += 9 + body.size();
}

std::uint16_t McapWriter::add_schema(const std::string& name, const std::string& encoding,
                                     const std::string& data) {
  Body b;
  const std::uint16_t id = next_schema_++;
  b.u16(id);
  b.str(name);
  b.str(encoding);
  b.str(data);  // uint32 length + bytes
  record(kOpSchema, b.b);
  schema_recs_.push_back(b.b);
  return id;
}

std::uint16_t McapWriter::add_channel(std::uint16_t schema_id, const std::string& topic,
                                      const std::string& enc,
                                      const std::map<std::string, std::string>& md) {
  Body b;
  const std::uint16_t id = next_channel_++;
  b.u16(id);
  b.u16(schema_id);
  b.str(topic);
  b.str(enc);
  b.map(md);
  record(kOpChannel, b.b);
  channel_recs_.push_back(b.b);
  return id;
}

void McapWriter::add_message(std::uint16_t ch, std::uint64_t t_ns, const std::uint8_t* data,
                             std::size_t n) {
  Body b;
  b.u16(ch);
  b.u32(seq_[ch]++);
  b.u64(t_ns);
  b.u64(t_ns);
  b.raw(data, n);
  record(kOpMessage, b.b);
  if (n_messages_ == 0 || t_ns < t_min_) t_min_ = t_ns;
  if (n_messages_ == 0 || t_ns > t_max_) t_max_ = t_ns;
  ++n_messages_;
  ++per_channel_[ch];
}

void McapWriter::add_metadata(const std::string& name,
                              const std::map<std::string, std::string>& kv) {
  Body b;
  b.str(name);
  b.map(kv);
  meta_.push_back({pos_, 9 + b.b.size(), name});
  record(kOpMetadata, b.b);
}

void McapWriter::flush(bool fsync_too) {
  if (!f_) return;
  if (std::fflush(f_) != 0) failed_ = true;
  if (fsync_too) ::fsync(fileno(f_));
}

bool McapWriter::close() {
  if (!f_) return false;
  Body de;
  de.u32(data_crc_);
  record(kOpDataEnd, de.b, false);
  // Summary section: copies of the schemas and channels, statistics, metadata indexes.
  const std::uint64_t summary_start = pos_;
  std::uint32_t scrc = 0;
  auto summary = [&](std::uint8_t op, const std::vector<std::uint8_t>& body) {
    std::uint8_t head[9];
    head[0] = op;
    const std::uint64_t len = body.size();
    std::memcpy(head + 1, &len, 8);
    scrc = crc32(head, 9, scrc);
    scrc = crc32(body.data(), body.size(), scrc);
    record(op, body, false);
  };
  for (const auto& s : schema_recs_) summary(kOpSchema, s);
  for (const auto& c : channel_recs_) summary(kOpChannel, c);
  Body st;
  st.u64(n_messages_);
  st.u16(static_cast<std::uint16_t>(schema_recs_.size()));
  st.u32(static_cast<std::uint32_t>(channel_recs_.size()));
  st.u32(0);  // attachments
  st.u32(static_cast<std::uint32_t>(meta_.size()));
  st.u32(0);  // chunks
  st.u64(t_min_);
  st.u64(t_max_);
  Body counts;
  for (const auto& kv : per_channel_) {
    counts.u16(kv.first);
    counts.u64(kv.second);
  }
  st.u32(static_cast<std::uint32_t>(counts.b.size()));
  st.raw(counts.b.data(), counts.b.size());
  summary(kOpStatistics, st.b);
  for (const auto& m : meta_) {
    Body mi;
    mi.u64(m.offset);
    mi.u64(m.length);
    mi.str(m.name);
    summary(kOpMetadataIndex, mi.b);
  }
  // Footer: summary_start, summary_offset_start (0 = no offsets), CRC of the summary section
  // through the footer's fields before the CRC itself.
  std::uint8_t foot[9 + 20];
  foot[0] = kOpFooter;
  const std::uint64_t flen = 20, zero = 0;
  std::memcpy(foot + 1, &flen, 8);
  std::memcpy(foot + 9, &summary_start, 8);
  std::memcpy(foot + 17, &zero, 8);
  scrc = crc32(foot, 25, scrc);
  std::memcpy(foot + 25, &scrc, 4);
  if (std::fwrite(foot, 1, sizeof foot, f_) != sizeof foot) failed_ = true;
  if (std::fwrite(kMagic, 1, 8, f_) != 8) failed_ = true;
  if (std::fclose(f_) != 0) failed_ = true;
  f_ = nullptr;
  return !failed_;
}

}  // namespace robot
