// libFuzzer harness (ASan + UBSan): the network server's frame decoder and every message
// handler, through Server::feed() (a session without a socket: the same decode_frames(),
// on_frame(), handle() and telemetry pump a socket's bytes go through), on a running
// RobotService (the control loop applies what the handlers post).
//
// Input: byte 0 chooses how the rest is delivered, the rest is the client's bytes.
//   bits 0-1  role first established with a real hello: 0 none, 1 monitor, 2 and 3 control
//   bit 2     0: the rest is a raw byte stream (frame decoder); 1: it is one JSON payload, framed
//             here (so the mutations reach the handlers without having to keep a length right)
//   bits 3-5  the stream is fed in chunks of 2^value bytes (partial frames, split headers)
//   bit 6     a housekeeping round (telemetry pump, deadlines) after every chunk, not only at the end
// Contract checked on every input (abort() = a finding):
//   - the server's output is a sequence of complete frames, each one JSON object with a string
//     "type", no longer than max_reply_bytes;
//   - without a hello, nothing but "error" frames ever comes back;
//   - a monitor never gets a "reply" to a control-only request.
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <string>

#include "robot/json.hpp"
#include "robot/server.hpp"

using namespace robot;

namespace {
const char* kCtl = "fuzz-control-token-0123456789";
const char* kMon = "fuzz-monitor-token-0123456789";

struct World {
  std::unique_ptr<RobotService> svc;
  std::unique_ptr<Server> srv;
  long inputs = 0;
  void make() {
    srv.reset();
    if (svc) svc->stop();
    ServiceOptions o;
    o.time_scale = 5.0;  // a 10 ms loop period: the loop keeps applying what the handlers post
    o.ctrl = ControllerConfig::thesis_defaults();
    o.sim.robot = o.ctrl.robot;
    o.watchdog_s = 0.2;
    svc = std::make_unique<RobotService>(o);
    std::string msg;
    if (!svc->start(msg)) abort();
    AccessConfig a;
    a.control_token = kCtl;
    a.monitor_token = kMon;
    srv = std::make_unique<Server>(*svc, a);
  }
};
World& world() {
  static World w;
  // The service keeps every trajectory a "run" built (as on the robot): start afresh now and
  // then so that a million inputs do not add up to a memory limit.
  if (!w.srv || ++w.inputs % 2000 == 0) w.make();
  return w;
}

std::string frame(const std::string& body) {
  const std::uint32_t n = static_cast<std::uint32_t>(body.size());
  return std::string{static_cast<char>(n >> 24), static_cast<char>(n >> 16),
                     static_cast<char>(n >> 8), static_cast<char>(n)} + body;
}

bool is_control_request(const std::string& t) {
  return t == "run" || t == "stop" || t == "estop" || t == "clear_stop" || t == "gains" ||
         t == "fault";
}

// Checks the server's bytes; `role` 0 none, 1 monitor, 2 control.
void check_output(const std::string& out, int role) {
  std::size_t i = 0;
  while (i < out.size()) {
    if (out.size() - i < 4) abort();  // a partial frame header
    const auto* u = reinterpret_cast<const unsigned char*>(out.data() + i);
    const std::uint32_t n = (std::uint32_t{u[0]} << 24) | (std::uint32_t{u[1]} << 16) |
                            (std::uint32_t{u[2]} << 8) | u[3];
    if (n == 0 || n > (1u << 20) || out.size() - i - 4 < n) abort();
    Json j;
    try {
      j = parse_json(out.substr(i + 4, n), 64);
    } catch (const JsonError&) {
      abort();  // the server sent something that is not JSON
    }
    const Json* t = member(j, "type");
    if (!t || !t->is_string()) abort();
    const std::string& type = t->get_ref<const std::string&>();
    if (role == 0 && type != "error") abort();
    if (role == 1 && type == "reply") {
      const Json* r = member(j, "request");
      if (r && r->is_string() && is_control_request(r->get<std::string>())) abort();
    }
    i += 4 + n;
  }
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const unsigned mode = data[0];
  const std::string rest(reinterpret_cast<const char*>(data + 1), size - 1);
  World& w = world();
  Server& srv = *w.srv;
  const int role = (mode & 3) == 0 ? 0 : (mode & 3) == 1 ? 1 : 2;
  const int id = srv.open_session();
  bool closed = false;
  if (role != 0) {
    const std::string hello = std::string("{\"type\":\"hello\",\"protocol\":1,\"role\":\"") +
                              (role == 1 ? "monitor" : "control") + "\",\"token\":\"" +
                              (role == 1 ? kMon : kCtl) + "\"}";
    const std::string out = srv.feed(id, frame(hello), &closed);
    if (closed || out.find("\"welcome\"") == std::string::npos) abort();
  }
  const std::string stream = (mode & 4) ? frame(rest) : rest;
  const std::size_t chunk = std::size_t{1} << ((mode >> 3) & 7);
  for (std::size_t off = 0; off < stream.size() && !closed; off += chunk) {
    check_output(srv.feed(id, stream.substr(off, chunk), &closed), role);
    if ((mode & 64) && !closed) check_output(srv.feed(id, std::string(), &closed), role);
  }
  if (!closed) {
    check_output(srv.feed(id, std::string(), &closed), role);  // one more telemetry tick
    if (!closed) srv.end_session(id);
  }
  return 0;
}
