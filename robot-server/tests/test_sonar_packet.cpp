// The C++ packet decoder against the shared vectors (spec/packet_vectors.json, path from CMake)
// and against a byte stream sent through a real pseudo-terminal opened 9600 8N1 raw.
#include <gtest/gtest.h>
#include <pty.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <sstream>
#include <thread>

#include "robot/json.hpp"
#include "robot/serial_sonar.hpp"
#include "robot/sonar_packet.hpp"

using namespace robot;

namespace {
Json vectors() {
  std::ifstream f(PACKET_VECTORS_JSON);
  std::stringstream ss;
  ss << f.rdbuf();
  return parse_json(ss.str(), 32);
}
// The vectors hold one byte per code point (latin-1); the JSON parser produced UTF-8.
std::string latin1(const std::string& utf8) {
  std::string out;
  for (std::size_t i = 0; i < utf8.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(utf8[i]);
    if (c < 0x80) out += static_cast<char>(c);
    else {
      out += static_cast<char>(((c & 0x1F) << 6) | (static_cast<unsigned char>(utf8[i + 1]) & 0x3F));
      ++i;
    }
  }
  return out;
}
int reason_index(const std::string& name) {
  for (int i = 0; i < kPacketErrorCount; ++i)
    if (name == packet_error_name(static_cast<PacketError>(i))) return i;
  return -1;
}
}  // namespace

TEST(SonarPacket, SharedFrameVectors) {
  const Json v = vectors();
  const std::size_t count = static_cast<std::size_t>(v.at("value_count").get<double>());
  int n = 0;
  for (const Json& p : v.at("packets")) {
    const std::string name = p.at("name").get<std::string>();
    const std::string b = latin1(p.at("bytes").get<std::string>());
    BoardPacket out;
    const PacketError e = decode_frame(reinterpret_cast<const std::uint8_t*>(b.data()), b.size(), count, out);
    if (p.at("valid").get<bool>()) {
      ASSERT_EQ(e, PacketError::kNone) << name << ": " << packet_error_name(e);
      EXPECT_EQ(out.extended, p.at("form").get<std::string>() == "extended") << name;
      const auto& vals = p.at("values");
      ASSERT_EQ(out.n_values, vals.size()) << name;
      for (std::size_t i = 0; i < vals.size(); ++i) EXPECT_EQ(out.values_mm[i], vals[i].get<double>()) << name;
      const Json* seq = member(p, "sequence");
      EXPECT_EQ(out.sequence, seq->is_null() ? -1 : static_cast<int>(seq->get<double>())) << name;
    } else {
      EXPECT_STREQ(packet_error_name(e), p.at("error").get<std::string>().c_str()) << name;
    }
    ++n;
  }
  EXPECT_GE(n, 20);
}

TEST(SonarPacket, SharedStreamVectors) {
  const Json v = vectors();
  const std::size_t count = static_cast<std::size_t>(v.at("value_count").get<double>());
  for (const Json& s : v.at("streams")) {
    const std::string name = s.at("name").get<std::string>();
    const std::string b = latin1(s.at("bytes").get<std::string>());
    PacketStreamDecoder d(count);
    std::vector<BoardPacket> got;
    for (const char c : b) {
      BoardPacket p;
      if (d.feed(static_cast<std::uint8_t>(c), p)) got.push_back(p);
    }
    d.finish();
    const auto& want = s.at("packets");
    ASSERT_EQ(got.size(), want.size()) << name;
    for (std::size_t k = 0; k < got.size(); ++k) {
      EXPECT_EQ(got[k].extended, want[k].at("form").get<std::string>() == "extended") << name;
      const auto& vals = want[k].at("values");
      for (std::size_t i = 0; i < vals.size(); ++i) EXPECT_EQ(got[k].values_mm[i], vals[i].get<double>()) << name;
    }
    std::array<std::uint64_t, kPacketErrorCount> errs{};
    for (const auto& kv : s.at("errors").items()) {
      const int r = reason_index(kv.key());
      ASSERT_GE(r, 0) << name << ": unknown reason " << kv.key();
      errs[static_cast<std::size_t>(r)] = kv.value().get<std::uint64_t>();
    }
    EXPECT_EQ(d.counters().errors, errs) << name;
    EXPECT_EQ(d.counters().noise_bytes, s.at("noise_bytes").get<double>()) << name;
    EXPECT_EQ(d.counters().lost, s.at("lost").get<double>()) << name;
    EXPECT_EQ(d.counters().duplicates, s.at("duplicates").get<double>()) << name;
    EXPECT_EQ(d.counters().sequence_resets, s.at("sequence_resets").get<double>()) << name;
  }
}

TEST(SerialSonar, ReadsPacketsThroughAPseudoTerminal) {
  int master = -1, slave = -1;
  char name[128];
  ASSERT_EQ(openpty(&master, &slave, name, nullptr, nullptr), 0);
  SerialSonar s(5);
  std::string msg;
  ASSERT_TRUE(s.start(name, msg)) << msg;
  // Noise, a thesis-form packet, a corrupt extended one (checksum 00 instead of 0A), a packet
  // split over two writes, a packet cut by a new '>'.
  const std::string a = "xx>0098,03CF,03E8,1934,FFFF\r\n>0098,03CF,03E8,1934,FFFF,#002A*00\r\n>0098,03CF";
  const std::string b = ",03E8,1934,FFFF,#002B*09\r\n>00>0001,0002,0003,0004,0005\r\n";
  ASSERT_EQ(::write(master, a.data(), a.size()), static_cast<ssize_t>(a.size()));
  std::this_thread::sleep_for(std::chrono::milliseconds(30));
  ASSERT_EQ(::write(master, b.data(), b.size()), static_cast<ssize_t>(b.size()));
  std::vector<BoardPacket> got;
  for (int i = 0; i < 200 && got.size() < 3; ++i) {
    BoardPacket p[8];
    const std::size_t n = s.try_take(p, 8);
    got.insert(got.end(), p, p + n);
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  ASSERT_EQ(got.size(), 3u);
  EXPECT_FALSE(got[0].extended);
  EXPECT_EQ(got[0].values_mm[1], 975);
  EXPECT_TRUE(got[1].extended);
  EXPECT_EQ(got[1].sequence, 0x2B);
  EXPECT_EQ(got[2].values_mm[4], 5);
  const StreamCounters c = s.counters();
  EXPECT_EQ(c.noise_bytes, 2u);
  EXPECT_EQ(c.errors[static_cast<int>(PacketError::kBadChecksum)], 1u);
  EXPECT_EQ(c.errors[static_cast<int>(PacketError::kTruncated)], 1u);
  EXPECT_EQ(c.corrupt(), 2u);
  s.stop();
  ::close(master);
  ::close(slave);
}
