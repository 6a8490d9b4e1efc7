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
  return Json::parse(ss.str(), 32);
}
// The vectors hold one byte per code point (latin-1); our JSON parser produced UTF-8.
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
  const std::size_t count = static_cast<std::size_t>(v.find("value_count")->number());
  int n = 0;
  for (const Json& p : v.find("packets")->array()) {
    const std::string name = p.find("name")->str();
    const std::string b = latin1(p.find("bytes")->str());
    BoardPacket out;
    const PacketError e = decode_frame(reinterpret_cast<const std::uint8_t*>(b.data()), b.size(), count, out);
    if (p.find("valid")->boolean()) {
      ASSERT_EQ(e, PacketError::kNone) << name << ": " << packet_error_name(e);
      EXPECT_EQ(out.extended, p.find("form")->str() == "extended") << name;
      const auto& vals = p.find("values")->array();
      ASSERT_EQ(out.n_values, vals.size()) << name;
      for (std::size_t i = 0; i < vals.size(); ++i) EXPECT_EQ(out.values_mm[i], vals[i].number()) << name;
      const Json* seq = p.find("sequence");
      EXPECT_EQ(out.sequence, seq->is_null() ? -1 : static_cast<int>(seq->number())) << name;
    } else {
      EXPECT_STREQ(packet_error_name(e), p.find("error")->str().c_str()) << name;
    }
    ++n;
  }
  EXPECT_GE(n, 20);
}

TEST(SonarPacket, SharedStreamVectors) {
  const Json v = vectors();
  const std::size_t count = static_cast<std::size_t>(v.find("value_count")->number());
  for (const Json& s : v.find("streams")->array()) {
    const std::string name = s.find("name")->str();
    const std::string b = latin1(s.find("bytes")->str());
    PacketStreamDecoder d(count);
    std::vector<BoardPacket> got;
    for (const char c : b) {
      BoardPacket p;
      if (d.feed(static_cast<std::uint8_t>(c), p)) got.push_back(p);
    }
    d.finish();
    const auto& want = s.find("packets")->array();
    ASSERT_EQ(got.size(), want.size()) << name;
    for (std::size_t k = 0; k < got.size(); ++k) {
      EXPECT_EQ(got[k].extended, want[k].find("form")->str() == "extended") << name;
      const auto& vals = want[k].find("values")->array();
      for (std::size_t i = 0; i < vals.size(); ++i) EXPECT_EQ(got[k].values_mm[i], vals[i].number()) << name;
    }
    std::array<std::uint64_t, kPacketErrorCount> errs{};
    for (const auto& kv : s.find("errors")->object()) {
      const int r = reason_index(kv.first);
      ASSERT_GE(r, 0) << name << ": unknown reason " << kv.first;
      errs[static_cast<std::size_t>(r)] = static_cast<std::uint64_t>(kv.second.number());
    }
    EXPECT_EQ(d.counters().errors, errs) << name;
    EXPECT_EQ(d.counters().noise_bytes, s.find("noise_bytes")->number()) << name;
    EXPECT_EQ(d.counters().lost, s.find("lost")->number()) << name;
    EXPECT_EQ(d.counters().duplicates, s.find("duplicates")->number()) << name;
    EXPECT_EQ(d.counters().sequence_resets, s.find("sequence_resets")->number()) << name;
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
