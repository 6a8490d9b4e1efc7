// The robot's TCP server: protocol version 1 of spec/robot_protocol.md (4-byte big-endian
// length + one UTF-8 JSON object per frame), roles `control` (at most one) and `monitor`
// (several), tokens from an access file compared in constant time, limits on message size,
// message rate, idle time and malformed messages, and the telemetry stream.  One thread runs
// poll() over the listening socket and every client; the control loop lives in RobotService
// and is only reached through its non-blocking edges.
#pragma once
#include <atomic>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "robot/json.hpp"
#include "robot/robot_service.hpp"

namespace robot {

constexpr int kProtocolVersion = 1;

struct ServerLimits {
  std::size_t max_message_bytes = 65536;     // client -> server frame payload
  std::size_t max_reply_bytes = 1 << 20;     // server -> client frame payload
  double rate_limit_hz = 50.0;               // sustained client messages per second
  double rate_burst = 100.0;                 // token-bucket depth
  double idle_timeout_s = 30.0;              // no message from a client for this long: closed
  double hello_timeout_s = 2.0;              // time to authenticate after connecting
  int max_errors = 5;                        // malformed / refused messages before closing
  // Slots (spec/robot_protocol.md, "Connections"): a connection that has not said hello is
  // "pending" and has a slot of its own kind; when all max_pending are taken, the oldest
  // pending connection is dropped for the new one.  Pending connections never take the slots of
  // authenticated sessions: max_monitors monitors and the one control client.
  int max_pending = 32;
  int max_monitors = 64;
  std::size_t max_outbuf_bytes = 8u << 20;   // a slower reader loses telemetry frames
};

struct AccessConfig {
  std::string control_token;
  std::string monitor_token;
  ServerLimits limits;
};

/// Reads the access file: `key = value` lines, `#` comments; keys control_token, monitor_token
/// (both required, >= 16 characters, different) and optionally the ServerLimits fields by name.
/// Throws std::runtime_error naming the file, the line and the rule broken.
AccessConfig load_access_config(const std::string& path);

/// Constant-time equality of two byte strings (time depends only on the longer length).
bool constant_time_equal(const std::string& a, const std::string& b);

std::string base64_encode(const std::uint8_t* p, std::size_t n);

class Server {
 public:
  Server(RobotService& svc, AccessConfig cfg);
  ~Server();
  /// Binds and listens; port 0 = any free port (see port()).
  bool listen(const std::string& host, int port, std::string& msg);
  int port() const { return port_; }
  /// Serves until `quit` becomes true.
  void run(const std::atomic<bool>& quit);

  struct Stats {
    long accepted = 0, refused = 0, auth_failures = 0, errors_sent = 0, closed_for_errors = 0;
    long evicted = 0;  // pending connections dropped for a newer one (max_pending)
    long hello_timeouts = 0;
    long telemetry_sent = 0, telemetry_dropped = 0;
  };
  Stats stats() const { return stats_; }

  // Sessions without a socket, for the fuzz harness (tests/fuzz_server.cpp): the bytes go through
  // the same frame decoder, handlers and telemetry pump as a socket's.
  /// Opens one; returns its id.
  int open_session();
  /// Feeds bytes as if received; returns the bytes the server would send.  `closed` is set when
  /// the server ended the session (it is then gone).  Empty bytes: one round of the poll loop's
  /// housekeeping instead (telemetry pump, hello and idle deadlines).
  std::string feed(int id, const std::string& bytes, bool* closed = nullptr);
  /// Ends it as an abrupt disconnect would.
  void end_session(int id);

 private:
  enum class Role { kNone, kControl, kMonitor };
  struct Client {
    int fd = -1;
    int id = 0;
    Role role = Role::kNone;
    std::string in, out;
    std::size_t out_off = 0;
    int errors = 0;
    double tokens = 0;
    std::int64_t last_rx_ns = 0, created_ns = 0, last_refill_ns = 0;
    bool subscribed = false, history = false;
    double rate_hz = 10;
    std::int64_t next_tx_ns = 0;
    std::uint64_t cursor = 0;  // next sample index (history)
    bool closing = false;      // flush then close
    std::int64_t closing_since_ns = 0;
  };

  void accept_all();
  void evict_oldest_pending();
  int count(Role r) const;
  void on_readable(Client& c);
  void decode_frames(Client& c);
  void housekeeping(std::int64_t now);
  void on_frame(Client& c, const std::string& payload);
  void handle(Client& c, const Json& req);
  void send(Client& c, const Json& msg);
  void send_error(Client& c, const Json* id, const std::string& code, const std::string& text,
                  bool close = false);
  void close_client(Client& c, const char* why);
  void pump_telemetry(std::int64_t now);
  Json status_json();
  Json recordings_json();
  std::int64_t now_ns() const;

  RobotService& svc_;
  AccessConfig cfg_;
  int listen_fd_ = -1;
  int port_ = 0;
  int next_id_ = 1;
  int control_id_ = 0;  // id of the control client, 0 = none
  std::map<int, std::unique_ptr<Client>> clients_;
  std::deque<Sample> hist_;
  std::uint64_t hist_base_ = 0;  // global index of hist_.front()
  int next_run_id_ = 1;
  Stats stats_;
};

}  // namespace robot
