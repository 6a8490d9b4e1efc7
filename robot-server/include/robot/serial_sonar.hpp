// Sonar board input over a serial line: termios 9600 8N1 raw, no flow control, a reader thread
// blocked in poll() that feeds PacketStreamDecoder and queues decoded packets.  The control
// loop takes them with try_take(), which never blocks (a try-lock: if the reader holds the lock
// at that instant the packets wait for the next period).
#pragma once
#include <atomic>
#include <cstdint>
#include <mutex>
#include <string>
#include <thread>

#include "robot/sonar_packet.hpp"

namespace robot {

/// Opens `path` and configures it 9600 8N1 raw (VMIN 0, VTIME 0, O_NONBLOCK).  Returns the fd, or
/// -1 with `msg` naming the device and the failing call.
int open_serial_9600_8n1(const std::string& path, std::string& msg);

class SerialSonar {
 public:
  static constexpr std::size_t kQueue = 64;
  explicit SerialSonar(std::size_t value_count = 5) : dec_(value_count) {}
  ~SerialSonar();
  SerialSonar(const SerialSonar&) = delete;
  SerialSonar& operator=(const SerialSonar&) = delete;

  /// Opens the device and starts the reader thread; false + message on failure.
  bool start(const std::string& path, std::string& msg);
  void stop();
  /// Moves up to `max` queued packets (oldest first) into `out`; never blocks.  Returns the count.
  std::size_t try_take(BoardPacket* out, std::size_t max);
  /// Snapshot of the decoder's counters (packets, corrupt by reason, noise, lost ...).
  StreamCounters counters();
  /// Packets dropped because the control loop did not take them in time.
  std::uint64_t overflow() const { return overflow_.load(); }
  /// Bytes read so far.
  std::uint64_t bytes() const { return bytes_.load(); }

 private:
  void run();
  int fd_ = -1;
  int wake_[2] = {-1, -1};
  std::thread th_;
  std::mutex m_;
  PacketStreamDecoder dec_;
  BoardPacket q_[kQueue];
  std::size_t head_ = 0, n_ = 0;
  std::atomic<std::uint64_t> overflow_{0}, bytes_{0};
};

}  // namespace robot
