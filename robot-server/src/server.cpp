#include "robot/server.hpp"

#include <arpa/inet.h>
#include <dirent.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <fstream>
#include <regex>
#include <sstream>
#include <stdexcept>

namespace robot {

namespace {
constexpr std::int64_t kNs = 1000000000LL;

std::string trim(const std::string& s) {
  std::size_t a = 0, b = s.size();
  while (a < b && (s[a] == ' ' || s[a] == '\t' || s[a] == '\r')) ++a;
  while (b > a && (s[b - 1] == ' ' || s[b - 1] == '\t' || s[b - 1] == '\r')) --b;
  return s.substr(a, b - a);
}

Json arr3(const double* p) { return Json::array({p[0], p[1], p[2]}); }

// Fields of a request: typed getters that throw std::invalid_argument naming the field.
double num_field(const Json& req, const char* key, double def, double lo, double hi,
                 bool required = false) {
  const Json* v = member(req, key);
  if (!v || v->is_null()) {
    if (required) throw std::invalid_argument(std::string("field '") + key + "' is required");
    return def;
  }
  if (!v->is_number()) throw std::invalid_argument(std::string("field '") + key + "' must be a number");
  const double x = v->get<double>();
  if (!(x >= lo && x <= hi)) {
    std::ostringstream o;
    o << "field '" << key << "' = " << x << " outside [" << lo << ", " << hi << "]";
    throw std::invalid_argument(o.str());
  }
  return x;
}
std::string str_field(const Json& req, const char* key, const char* def, bool required = false) {
  const Json* v = member(req, key);
  if (!v || v->is_null()) {
    if (required) throw std::invalid_argument(std::string("field '") + key + "' is required");
    return def;
  }
  if (!v->is_string()) throw std::invalid_argument(std::string("field '") + key + "' must be a string");
  return v->get<std::string>();
}
}  // namespace

bool constant_time_equal(const std::string& a, const std::string& b) {
  const std::size_t n = std::max(a.size(), b.size());
  unsigned char diff = static_cast<unsigned char>(a.size() != b.size());
  for (std::size_t i = 0; i < n; ++i) {
    const unsigned char x = i < a.size() ? static_cast<unsigned char>(a[i]) : 0;
    const unsigned char y = i < b.size() ? static_cast<unsigned char>(b[i]) : 0;
    diff |= static_cast<unsigned char>(x ^ y);
  }
  return diff == 0;
}

std::string base64_encode(const std::uint8_t* p, std::size_t n) {
  static const char* t = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((n + 2) / 3 * 4);
  for (std::size_t i = 0; i < n; i += 3) {
    const std::uint32_t v = (static_cast<std::uint32_t>(p[i]) << 16) |
                            (i + 1 < n ? static_cast<std::uint32_t>(p[i + 1]) << 8 : 0) |
                            (i + 2 < n ? p[i + 2] : 0);
    out += t[(v >> 18) & 63];
    out += t[(v >> 12) & 63];
    out += i + 1 < n ? t[(v >> 6) & 63] : '=';
    out += i + 2 < n ? t[v & 63] : '=';
  }
  return out;
}

AccessConfig load_access_config(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error(path + ": cannot open access file");
  AccessConfig c;
  std::string line;
  int n = 0;
  auto fail = [&](const std::string& why) {
    throw std::runtime_error(path + ":" + std::to_string(n) + ": " + why);
  };
  auto number = [&](const std::string& key, const std::string& v, double lo, double hi) {
    char* end = nullptr;
    const double x = std::strtod(v.c_str(), &end);
    if (v.empty() || *end != '\0' || !std::isfinite(x)) fail(key + ": '" + v + "' is not a number");
    if (x < lo || x > hi) fail(key + ": " + v + " outside [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
    return x;
  };
  while (std::getline(f, line)) {
    ++n;
    const std::size_t h = line.find('#');
    if (h != std::string::npos) line = line.substr(0, h);
    line = trim(line);
    if (line.empty()) continue;
    const std::size_t eq = line.find('=');
    if (eq == std::string::npos) fail("expected 'key = value'");
    const std::string k = trim(line.substr(0, eq)), v = trim(line.substr(eq + 1));
    ServerLimits& L = c.limits;
    if (k == "control_token") c.control_token = v;
    else if (k == "monitor_token") c.monitor_token = v;
    else if (k == "max_message_bytes") L.max_message_bytes = static_cast<std::size_t>(number(k, v, 256, 1 << 24));
    else if (k == "rate_limit_hz") L.rate_limit_hz = number(k, v, 0.1, 1e5);
    else if (k == "rate_burst") L.rate_burst = number(k, v, 1, 1e6);
    else if (k == "idle_timeout_s") L.idle_timeout_s = number(k, v, 0.1, 86400);
    else if (k == "hello_timeout_s") L.hello_timeout_s = number(k, v, 0.1, 3600);
    else if (k == "max_errors") L.max_errors = static_cast<int>(number(k, v, 1, 1000));
    else if (k == "max_pending") L.max_pending = static_cast<int>(number(k, v, 1, 1000));
    else if (k == "max_monitors" || k == "max_clients")  // max_clients: the old name
      L.max_monitors = static_cast<int>(number(k, v, 1, 1000));
    else fail("unknown key '" + k + "'");
  }
  n = 0;
  if (c.control_token.size() < 16) fail("control_token missing or shorter than 16 characters");
  if (c.monitor_token.size() < 16) fail("monitor_token missing or shorter than 16 characters");
  if (c.control_token == c.monitor_token) fail("control_token and monitor_token must differ");
  return c;
}

Server::Server(RobotService& svc, AccessConfig cfg) : svc_(svc), cfg_(std::move(cfg)) {}

Server::~Server() {
  for (auto& kv : clients_) ::close(kv.second->fd);
  if (listen_fd_ >= 0) ::close(listen_fd_);
}

std::int64_t Server::now_ns() const {
  timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec * kNs + t.tv_nsec;
}

bool Server::listen(const std::string& host, int port, std::string& msg) {
  listen_fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  if (listen_fd_ < 0) {
    msg = std::string("socket: ") + std::strerror(errno);
    return false;
  }
  int one = 1;
  setsockopt(listen_fd_, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  if (inet_pton(AF_INET, host.c_str(), &a.sin_addr) != 1) {
    msg = "listen address '" + host + "' is not an IPv4 address";
    return false;
  }
  if (::bind(listen_fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
      ::listen(listen_fd_, 256) != 0) {
    msg = "bind/listen " + host + ":" + std::to_string(port) + ": " + std::strerror(errno);
    return false;
  }
  socklen_t len = sizeof a;
  getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&a), &len);
  port_ = ntohs(a.sin_port);
  return true;
}

void Server::send(Client& c, const Json& msg) {
  const std::string body = dump_json(msg);
  const std::uint32_t n = static_cast<std::uint32_t>(body.size());
  const char head[4] = {static_cast<char>(n >> 24), static_cast<char>(n >> 16),
                        static_cast<char>(n >> 8), static_cast<char>(n)};
  c.out.append(head, 4);
  c.out += body;
}

void Server::send_error(Client& c, const Json* id, const std::string& code, const std::string& text,
                        bool close) {
  Json e;
  e["type"] = "error";
  e["code"] = code;
  e["message"] = text;
  if (id) e["id"] = *id;
  send(c, e);
  ++stats_.errors_sent;
  if (close) {
    c.closing = true;
    return;
  }
  if (++c.errors >= cfg_.limits.max_errors) {
    Json e2;
    e2["type"] = "error";
    e2["code"] = "too_many_errors";
    e2["message"] = "closing after " + std::to_string(c.errors) + " malformed or refused messages";
    send(c, e2);
    ++stats_.closed_for_errors;
    c.closing = true;
  }
}

void Server::close_client(Client& c, const char* /*why*/) {
  if (c.role == Role::kControl && control_id_ == c.id) {
    control_id_ = 0;
    svc_.set_control_attached(false);
    Command cmd;
    cmd.type = CommandType::kControlLost;  // an abrupt disconnect stops a running robot
    svc_.post(cmd);
  }
  if (c.fd >= 0) ::close(c.fd);
  c.fd = -1;
}

int Server::count(Role r) const {
  int n = 0;
  for (const auto& kv : clients_) n += kv.second->role == r && !kv.second->closing;
  return n;
}

void Server::evict_oldest_pending() {
  // clients_ is ordered by id = by connection time: the first pending one is the oldest.
  for (auto it = clients_.begin(); it != clients_.end(); ++it) {
    Client& c = *it->second;
    if (c.role != Role::kNone || c.closing) continue;
    c.out.clear();
    c.out_off = 0;
    send_error(c, nullptr, "server_full",
               "too many connections without hello; the oldest was dropped", true);
    if (c.fd >= 0) (void)!::send(c.fd, c.out.data(), c.out.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
    close_client(c, "evicted");
    clients_.erase(it);
    ++stats_.evicted;
    return;
  }
}

void Server::accept_all() {
  // A bounded number per round, so that every new connection gets at least one poll() round
  // to have its hello read before newer ones can push it out of the pending slots.
  const int per_round = std::max(1, cfg_.limits.max_pending / 2);
  for (int k = 0; k < per_round; ++k) {
    const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) return;
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    if (count(Role::kNone) >= cfg_.limits.max_pending) evict_oldest_pending();
    auto c = std::make_unique<Client>();
    c->fd = fd;
    c->id = next_id_++;
    c->created_ns = c->last_rx_ns = c->last_refill_ns = now_ns();
    c->tokens = cfg_.limits.rate_burst;
    ++stats_.accepted;
    Client& ref = *c;
    clients_[c->id] = std::move(c);
    on_readable(ref);  // a hello sent with the connect is served at once
  }
}

int Server::open_session() {
  auto c = std::make_unique<Client>();
  c->id = next_id_++;
  c->created_ns = c->last_rx_ns = c->last_refill_ns = now_ns();
  c->tokens = cfg_.limits.rate_burst;
  const int id = c->id;
  clients_[id] = std::move(c);
  return id;
}

std::string Server::feed(int id, const std::string& bytes, bool* closed) {
  if (closed) *closed = false;
  auto it = clients_.find(id);
  if (it == clients_.end()) {
    if (closed) *closed = true;
    return {};
  }
  Client& c = *it->second;
  if (!c.closing) {
    c.in += bytes;
    decode_frames(c);
  }
  if (bytes.empty()) housekeeping(now_ns());
  std::string out = c.out.substr(c.out_off);
  c.out.clear();
  c.out_off = 0;
  if (c.closing) {
    close_client(c, "closing");
    clients_.erase(id);
    if (closed) *closed = true;
  }
  return out;
}

void Server::end_session(int id) {
  auto it = clients_.find(id);
  if (it == clients_.end()) return;
  close_client(*it->second, "disconnect");
  clients_.erase(it);
}

void Server::on_readable(Client& c) {
  char buf[16384];
  while (!c.closing) {
    const ssize_t n = ::recv(c.fd, buf, sizeof buf, 0);
    if (n == 0) {
      c.closing = true;
      c.out.clear();
      c.out_off = 0;
      return;
    }
    if (n < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK) break;
      if (errno == EINTR) continue;
      c.closing = true;
      c.out.clear();
      c.out_off = 0;
      return;
    }
    c.in.append(buf, static_cast<std::size_t>(n));
    decode_frames(c);
  }
}

void Server::decode_frames(Client& c) {
  // Frames: 4-byte big-endian length, then the payload.
  std::size_t pos = 0;
  while (!c.closing && c.in.size() - pos >= 4) {
    const auto* u = reinterpret_cast<const unsigned char*>(c.in.data() + pos);
    const std::uint32_t len = (std::uint32_t{u[0]} << 24) | (std::uint32_t{u[1]} << 16) |
                              (std::uint32_t{u[2]} << 8) | u[3];
    if (len == 0 || len > cfg_.limits.max_message_bytes) {
      // The stream cannot be resynchronised after a bad length: reply and close.
      send_error(c, nullptr, "bad_frame",
                 "frame length " + std::to_string(len) + " not in [1, " +
                     std::to_string(cfg_.limits.max_message_bytes) + "]",
                 true);
      c.in.clear();
      return;
    }
    if (c.in.size() - pos < 4 + std::size_t{len}) break;
    const std::string payload = c.in.substr(pos + 4, len);
    pos += 4 + std::size_t{len};
    on_frame(c, payload);
  }
  if (c.closing) c.in.clear();
  else c.in.erase(0, pos);
}

void Server::on_frame(Client& c, const std::string& payload) {
  const std::int64_t now = now_ns();
  c.last_rx_ns = now;
  // Token bucket: rate_limit_hz sustained, rate_burst deep.
  c.tokens = std::min(cfg_.limits.rate_burst,
                      c.tokens + static_cast<double>(now - c.last_refill_ns) * 1e-9 *
                                     cfg_.limits.rate_limit_hz);
  c.last_refill_ns = now;
  if (c.role == Role::kControl) svc_.heartbeat();
  if (c.tokens < 1.0) {
    send_error(c, nullptr, "rate_limited", "more than the allowed message rate; message dropped");
    return;
  }
  c.tokens -= 1.0;
  Json req;
  try {
    req = parse_json(payload);
  } catch (const JsonError& e) {
    send_error(c, nullptr, "bad_json", e.what(), c.role == Role::kNone);
    return;
  }
  if (!req.is_object()) {
    send_error(c, nullptr, "bad_request", "a message must be a JSON object", c.role == Role::kNone);
    return;
  }
  try {
    handle(c, req);
  } catch (const std::invalid_argument& e) {
    send_error(c, member(req, "id"), "bad_request", e.what());
  }
}

Json Server::recordings_json() {
  Json list = Json::array();
  const std::string& dir = svc_.options().record_dir;
  if (dir.empty()) return list;
  std::vector<std::string> names;
  if (DIR* d = opendir(dir.c_str())) {
    while (dirent* e = readdir(d)) {
      const std::string n = e->d_name;
      if (std::regex_match(n, std::regex("run-[0-9]+\\.mcap"))) names.push_back(n);
    }
    closedir(d);
  }
  std::sort(names.begin(), names.end());
  const Snapshot s = svc_.snapshot();
  char cur[32];
  std::snprintf(cur, sizeof cur, "run-%03d.mcap", s.run_id);
  for (const std::string& n : names) {
    struct stat st{};
    ::stat((dir + "/" + n).c_str(), &st);
    Json r;
    r["name"] = n;
    r["size"] = static_cast<long long>(st.st_size);
    r["complete"] = !(s.run_active && n == cur);
    list.push_back(r);
  }
  return list;
}

Json Server::status_json() {
  const Snapshot s = svc_.snapshot();
  Json j;
  j["t_s"] = s.t_s;
  j["mode"] = mode_name(s.mode);
  j["odom"] = arr3(s.odom);
  j["truth"] = s.has_truth ? arr3(s.truth) : Json();
  j["ref"] = arr3(s.ref);
  j["wheel_ref_radps"] = Json::array({s.wheel_ref[0], s.wheel_ref[1]});
  j["wheel_meas_radps"] = Json::array({s.wheel_meas[0], s.wheel_meas[1]});
  j["duty"] = Json::array({s.duty[0], s.duty[1]});
  Json probs = Json::object();
  const auto names = svc_.hypothesis_names();
  for (std::size_t i = 0; i < s.n_prob && i < names.size(); ++i) probs[names[i]] = s.prob[i];
  j["probabilities"] = probs;
  Json faults = Json::array();
  for (std::size_t i = 0; i < s.n_faults; ++i) {
    const FaultEvent& e = s.faults[i];
    Json f;
    f["kind"] = hypothesis_kind_name(e.kind);
    f["wheel"] = e.wheel == 0 ? "left" : "right";
    f["t_detect_s"] = e.t_detect_s;
    f["t_isolate_s"] = e.t_isolate_s;
    f["action"] = e.action;
    faults.push_back(f);
  }
  j["faults"] = faults;
  Json run;
  run["id"] = s.run_id;
  run["active"] = s.run_active;
  run["start_s"] = s.run_start_s;
  run["duration_s"] = s.run_duration_s;
  j["run"] = run;
  Json loop;
  loop["cycles"] = s.loop.cycles;
  loop["overruns"] = s.loop.overruns;
  loop["latency_max_us"] = s.loop.latency_max_us;
  loop["latency_mean_us"] = s.loop.latency_mean_us;
  loop["period_wall_s"] = s.loop.period_wall_s;
  loop["time_scale"] = svc_.options().time_scale;
  j["loop"] = loop;
  j["watchdog_trips"] = s.watchdog_trips;
  j["control_lost"] = s.control_lost;
  j["injected_faults"] = s.injected;
  Json gains, pi, smc;
  pi["kp"] = s.pi_kp;
  pi["ki"] = s.pi_ki;
  smc["k1"] = s.smc.k1;
  smc["k2"] = s.smc.k2;
  smc["k0_ratio"] = s.smc.k0_ratio;
  smc["p1"] = s.smc.p1;
  smc["p2"] = s.smc.p2;
  smc["q1"] = s.smc.q1;
  smc["q2"] = s.smc.q2;
  gains["pi"] = pi;
  gains["smc"] = smc;
  j["gains"] = gains;
  Json sonar;
  sonar["source"] = svc_.has_serial() ? "serial" : (svc_.options().world_path.empty() ? "none" : "world_model");
  sonar["readings"] = static_cast<unsigned long long>(s.sonar_readings);
  if (!svc_.options().board_feed.empty()) {
    sonar["board_feed"] = true;  // ranges from the world model, readings from the board's answer
    sonar["feed_lines"] = static_cast<unsigned long long>(s.feed_lines);
    sonar["feed_dropped"] = static_cast<unsigned long long>(s.feed_dropped);
  }
  if (svc_.has_serial()) {
    const StreamCounters sc = svc_.serial_counters();
    sonar["packets"] = static_cast<unsigned long long>(sc.packets);
    sonar["corrupt"] = static_cast<unsigned long long>(sc.corrupt());
    sonar["noise_bytes"] = static_cast<unsigned long long>(sc.noise_bytes);
    sonar["lost"] = static_cast<unsigned long long>(sc.lost);
    Json errs = Json::object();
    for (int i = 0; i < kPacketErrorCount; ++i)
      if (sc.errors[static_cast<std::size_t>(i)])
        errs[packet_error_name(static_cast<PacketError>(i))] =
            static_cast<unsigned long long>(sc.errors[static_cast<std::size_t>(i)]);
    sonar["errors"] = errs;
  }
  j["sonar"] = sonar;
  Json cl;
  cl["control"] = control_id_ != 0;
  cl["monitors"] = count(Role::kMonitor);
  cl["pending"] = count(Role::kNone);
  j["clients"] = cl;
  return j;
}

void Server::handle(Client& c, const Json& req) {
  const Json* id = member(req, "id");
  const Json* tp = member(req, "type");
  if (!tp || !tp->is_string()) {
    send_error(c, id, "bad_request", "field 'type' (string) is required", c.role == Role::kNone);
    return;
  }
  const std::string type = tp->get<std::string>();
  Json rep;
  rep["type"] = "reply";
  rep["request"] = type;
  if (id) rep["id"] = *id;
  if (c.role == Role::kNone) {
    if (type != "hello") {
      send_error(c, id, "not_authenticated", "the first message must be 'hello'", true);
      return;
    }
    const int proto = static_cast<int>(num_field(req, "protocol", -1, -1e9, 1e9, true));
    if (proto != kProtocolVersion) {
      send_error(c, id, "unsupported_protocol",
                 "protocol " + std::to_string(proto) + " not supported (server speaks " +
                     std::to_string(kProtocolVersion) + ")",
                 true);
      return;
    }
    const std::string role = str_field(req, "role", "", true);
    const std::string token = str_field(req, "token", "", true);
    const std::string& want = role == "control" ? cfg_.control_token : cfg_.monitor_token;
    // Compare even for an unknown role so the timing does not tell roles apart.
    const bool ok = constant_time_equal(token, want) && (role == "control" || role == "monitor");
    if (!ok) {
      ++stats_.auth_failures;
      send_error(c, id, "auth_failed", "unknown role or wrong token", true);
      return;
    }
    if (role == "control") {
      if (control_id_ != 0) {
        send_error(c, id, "control_busy", "another control client is connected", true);
        return;
      }
      control_id_ = c.id;
      c.role = Role::kControl;
      svc_.set_control_attached(true);
    } else {
      if (count(Role::kMonitor) >= cfg_.limits.max_monitors) {
        ++stats_.refused;
        send_error(c, id, "server_full",
                   "all " + std::to_string(cfg_.limits.max_monitors) + " monitor slots are taken",
                   true);
        return;
      }
      c.role = Role::kMonitor;
    }
    rep["type"] = "welcome";
    rep["protocol"] = kProtocolVersion;
    rep["role"] = role;
    rep["session"] = c.id;
    rep["server"] = "robot-server";
    Json lim;
    lim["max_message_bytes"] = static_cast<unsigned long long>(cfg_.limits.max_message_bytes);
    lim["max_reply_bytes"] = static_cast<unsigned long long>(cfg_.limits.max_reply_bytes);
    lim["rate_limit_hz"] = cfg_.limits.rate_limit_hz;
    lim["idle_timeout_s"] = cfg_.limits.idle_timeout_s;
    lim["max_errors"] = cfg_.limits.max_errors;
    lim["hello_timeout_s"] = cfg_.limits.hello_timeout_s;
    lim["max_pending"] = cfg_.limits.max_pending;
    lim["max_monitors"] = cfg_.limits.max_monitors;
    lim["watchdog_s"] = svc_.options().watchdog_s;
    rep["limits"] = lim;
    Json ring;
    ring["name"] = svc_.ring().name;
    Json sensors = Json::array();
    for (const SonarSensor& s : svc_.ring().sensors) {
      Json o;
      o["x_m"] = s.x_m;
      o["y_m"] = s.y_m;
      o["yaw_rad"] = s.yaw_rad;
      o["beam_half_angle_rad"] = s.beam_half_angle_rad;
      o["min_range_m"] = s.min_range_m;
      o["max_range_m"] = s.max_range_m;
      o["radiation_type"] = s.radiation_type;
      sensors.push_back(o);
    }
    ring["sensors"] = sensors;
    rep["ring"] = ring;
    rep["hypotheses"] = [&] {
      Json a = Json::array();
      for (const auto& n : svc_.hypothesis_names()) a.push_back(n);
      return a;
    }();
    send(c, rep);
    return;
  }
  // --- any role ---
  if (type == "hello") {
    send_error(c, id, "bad_request", "already authenticated");
    return;
  }
  if (type == "ping") {
    rep["type"] = "pong";
    send(c, rep);
    return;
  }
  if (type == "status") {
    rep["status"] = status_json();
    send(c, rep);
    return;
  }
  if (type == "subscribe") {
    c.rate_hz = num_field(req, "rate_hz", 10.0, 0.1, 50.0);
    const Json* h = member(req, "history");
    if (h && !h->is_boolean()) throw std::invalid_argument("field 'history' must be true or false");
    c.history = h && h->get<bool>();
    c.subscribed = true;
    c.next_tx_ns = 0;
    c.cursor = hist_base_ + hist_.size();  // history from now on
    rep["rate_hz"] = c.rate_hz;
    rep["history"] = c.history;
    send(c, rep);
    return;
  }
  if (type == "unsubscribe") {
    c.subscribed = false;
    send(c, rep);
    return;
  }
  if (type == "recordings") {
    rep["recordings"] = recordings_json();
    send(c, rep);
    return;
  }
  if (type == "fetch") {
    const std::string name = str_field(req, "name", "", true);
    if (!std::regex_match(name, std::regex("run-[0-9]+\\.mcap")))
      throw std::invalid_argument("field 'name' must look like run-NNN.mcap");
    const double off = num_field(req, "offset", 0, 0, 1e15);
    const double maxb = num_field(req, "max_bytes", 262144, 1, 524288);
    const std::string path = svc_.options().record_dir + "/" + name;
    std::ifstream f(path, std::ios::binary);
    if (svc_.options().record_dir.empty() || !f) {
      send_error(c, id, "not_found", "no recording named " + name);
      return;
    }
    f.seekg(0, std::ios::end);
    const long long size = static_cast<long long>(f.tellg());
    const long long o = std::min<long long>(static_cast<long long>(off), size);
    const long long n = std::min<long long>(static_cast<long long>(maxb), size - o);
    std::vector<std::uint8_t> buf(static_cast<std::size_t>(n));
    f.seekg(o);
    f.read(reinterpret_cast<char*>(buf.data()), n);
    rep["name"] = name;
    rep["offset"] = o;
    rep["size"] = size;
    rep["eof"] = o + n >= size;
    rep["data_b64"] = base64_encode(buf.data(), buf.size());
    send(c, rep);
    return;
  }
  // --- control role only ---
  static const char* control_types[] = {"run", "stop", "estop", "clear_stop", "gains", "fault"};
  bool is_control = false;
  for (const char* t : control_types) is_control |= type == t;
  if (!is_control) {
    send_error(c, id, "unknown_type", "unknown message type '" + type + "'");
    return;
  }
  if (c.role != Role::kControl) {
    send_error(c, id, "forbidden", "'" + type + "' needs the control role");
    return;
  }
  Command cmd;
  if (type == "run") {
    const Json* wp = member(req, "waypoints");
    if (!wp || !wp->is_array() || (*wp).size() < 2 || (*wp).size() > 1000)
      throw std::invalid_argument("field 'waypoints' must be a list of 2 to 1000 [x_m, y_m] pairs");
    std::vector<std::pair<double, double>> pts;
    for (std::size_t i = 0; i < (*wp).size(); ++i) {
      const Json& p = (*wp)[i];
      if (!p.is_array() || p.size() != 2 || !p[0].is_number() ||
          !p[1].is_number() || std::fabs(p[0].get<double>()) > 1e4 ||
          std::fabs(p[1].get<double>()) > 1e4)
        throw std::invalid_argument("waypoints[" + std::to_string(i) +
                                    "] must be [x_m, y_m] with |values| <= 1e4");
      pts.emplace_back(p[0].get<double>(), p[1].get<double>());
    }
    const double speed = num_field(req, "speed_mps", 0.08, 0.01, 0.5);
    const double rc = num_field(req, "corner_radius_m", 0.5, 0.0, 100.0);
    const double acc = num_field(req, "accel_mps2", 0.05, 1e-3, 1.0);
    cmd.type = CommandType::kRun;
    cmd.traj = svc_.make_trajectory(pts, rc, speed, acc);  // throws invalid_argument
    cmd.run_id = next_run_id_++;
    std::string msg;
    cmd.rec = svc_.new_recorder(cmd.run_id, msg);
    if (!svc_.options().record_dir.empty() && !cmd.rec) {
      send_error(c, id, "recorder_failed", msg);
      return;
    }
    rep["run_id"] = cmd.run_id;
    rep["duration_s"] = cmd.traj->duration();
    rep["length_m"] = cmd.traj->path().length();
    if (cmd.rec) {
      char n[32];
      std::snprintf(n, sizeof n, "run-%03d.mcap", cmd.run_id);
      rep["recording"] = n;
    } else {
      rep["recording"] = Json();
    }
  } else if (type == "stop") {
    cmd.type = CommandType::kStop;
  } else if (type == "estop") {
    cmd.type = CommandType::kEStop;
  } else if (type == "clear_stop") {
    cmd.type = CommandType::kClearStop;
  } else if (type == "gains") {
    cmd.type = CommandType::kGains;
    const Snapshot s = svc_.snapshot();
    if (const Json* pi = member(req, "pi")) {
      if (!pi->is_object()) throw std::invalid_argument("field 'pi' must be an object");
      cmd.set_pi = true;
      cmd.kp = num_field(*pi, "kp", s.pi_kp, 1e-4, 10.0);
      cmd.ki = num_field(*pi, "ki", s.pi_ki, 0.0, 100.0);
    }
    if (const Json* sm = member(req, "smc")) {
      if (!sm->is_object()) throw std::invalid_argument("field 'smc' must be an object");
      cmd.set_smc = true;
      cmd.smc = s.smc;
      cmd.smc.k1 = num_field(*sm, "k1", s.smc.k1, 1e-3, 20.0);
      cmd.smc.k2 = num_field(*sm, "k2", s.smc.k2, 1e-3, 20.0);
      cmd.smc.k0_ratio = num_field(*sm, "k0_ratio", s.smc.k0_ratio, 1e-3, 0.999);
      cmd.smc.p1 = num_field(*sm, "p1", s.smc.p1, 0.0, 20.0);
      cmd.smc.p2 = num_field(*sm, "p2", s.smc.p2, 0.0, 20.0);
      cmd.smc.q1 = num_field(*sm, "q1", s.smc.q1, 0.0, 5.0);
      cmd.smc.q2 = num_field(*sm, "q2", s.smc.q2, 0.0, 5.0);
    }
    if (!cmd.set_pi && !cmd.set_smc) throw std::invalid_argument("give 'pi' and/or 'smc'");
  } else if (type == "fault") {
    const std::string action = str_field(req, "action", "inject");
    if (action == "clear") {
      cmd.type = CommandType::kClearFaults;
    } else if (action == "inject") {
      cmd.type = CommandType::kInjectFault;
      const std::string kind = str_field(req, "kind", "", true);
      const std::string wheel = str_field(req, "wheel", "", true);
      if (kind == "radius_loss") cmd.fault.type = FaultType::kRadiusLoss, cmd.fault.magnitude = 0.1;
      else if (kind == "motor_failure") cmd.fault.type = FaultType::kMotorFailure, cmd.fault.magnitude = 1.0;
      else if (kind == "encoder_stuck") cmd.fault.type = FaultType::kEncoderStuck;
      else if (kind == "bumper") cmd.fault.type = FaultType::kBumperContact;
      else throw std::invalid_argument("field 'kind' must be radius_loss, motor_failure, encoder_stuck or bumper");
      if (wheel == "left") cmd.fault.wheel = 0;
      else if (wheel == "right") cmd.fault.wheel = 1;
      else throw std::invalid_argument("field 'wheel' must be left or right");
      cmd.fault.magnitude = num_field(req, "magnitude", cmd.fault.magnitude, 0.0, 1.0);
      cmd.fault.start_s = num_field(req, "at_s", 0.0, 0.0, 1e7);
    } else {
      throw std::invalid_argument("field 'action' must be inject or clear");
    }
  }
  if (!svc_.post(cmd)) {
    send_error(c, id, "busy", "command mailbox full; try again");
    return;
  }
  send(c, rep);
}

void Server::pump_telemetry(std::int64_t now) {
  bool any = false;
  for (auto& kv : clients_) any |= kv.second->subscribed;
  if (!any) return;
  std::string cached;  // the shared (no-history) telemetry frame of this tick
  Json base;
  bool have_base = false;
  for (auto& kv : clients_) {
    Client& c = *kv.second;
    if (!c.subscribed || c.closing || now < c.next_tx_ns) continue;
    c.next_tx_ns = now + static_cast<std::int64_t>(1e9 / c.rate_hz);
    if (c.out.size() - c.out_off > cfg_.limits.max_outbuf_bytes) {
      ++stats_.telemetry_dropped;  // slow reader: skip this frame
      continue;
    }
    if (!have_base) {
      base = status_json();
      base["type"] = "telemetry";
      have_base = true;
    }
    if (!c.history) {
      if (cached.empty()) {
        const std::string body = dump_json(base);
        const std::uint32_t n = static_cast<std::uint32_t>(body.size());
        cached = std::string{static_cast<char>(n >> 24), static_cast<char>(n >> 16),
                             static_cast<char>(n >> 8), static_cast<char>(n)} + body;
      }
      c.out += cached;
      ++stats_.telemetry_sent;
      continue;
    }
    Json msg = base;
    Json samples = Json::array(), readings = Json::array();
    if (c.cursor < hist_base_) {
      msg["samples_lost"] = static_cast<unsigned long long>(hist_base_ - c.cursor);
      c.cursor = hist_base_;
    }
    std::size_t k = 0;
    while (c.cursor < hist_base_ + hist_.size() && k < 2000) {
      const Sample& s = hist_[static_cast<std::size_t>(c.cursor - hist_base_)];
      samples.push_back(Json::array({s.t_s, s.odom[0], s.odom[1], s.odom[2], s.truth[0],
                                         s.truth[1], s.truth[2], static_cast<double>(s.mode)}));
      for (std::size_t i = 0; i < s.n_sonar; ++i)
        readings.push_back(Json::array({s.sonar[i].t_s, s.sonar[i].sensor,
                                            std::isfinite(s.sonar[i].range_m)
                                                ? Json(s.sonar[i].range_m)
                                                : Json()}));
      ++c.cursor;
      ++k;
    }
    msg["samples"] = samples;
    msg["readings"] = readings;
    send(c, msg);
    ++stats_.telemetry_sent;
  }
}

void Server::housekeeping(std::int64_t now) {
  // Keep the history index consistent: drain_samples() may drop from the front.
  svc_.drain_samples(hist_, static_cast<std::size_t>(-1));
  while (hist_.size() > 20000) {
    hist_.pop_front();
    ++hist_base_;
  }
  pump_telemetry(now);
  for (auto& kv : clients_) {
    Client& c = *kv.second;
    if (c.closing) continue;
    if (c.role == Role::kNone &&
        now - c.created_ns > static_cast<std::int64_t>(cfg_.limits.hello_timeout_s * 1e9)) {
      ++stats_.hello_timeouts;
      send_error(c, nullptr, "auth_timeout", "no hello in time", true);
    } else if (now - c.last_rx_ns > static_cast<std::int64_t>(cfg_.limits.idle_timeout_s * 1e9)) {
      send_error(c, nullptr, "idle_timeout", "no message within the idle limit", true);
    }
  }
}

void Server::run(const std::atomic<bool>& quit) {
  std::vector<pollfd> pfd;
  std::vector<int> ids;
  while (!quit.load()) {
    pfd.clear();
    ids.clear();
    pfd.push_back({listen_fd_, POLLIN, 0});
    ids.push_back(0);
    for (auto& kv : clients_) {
      Client& c = *kv.second;
      if (c.fd < 0) continue;  // a socketless session (open_session)
      short ev = c.closing ? 0 : POLLIN;
      if (c.out.size() > c.out_off) ev |= POLLOUT;
      pfd.push_back({c.fd, ev, 0});
      ids.push_back(c.id);
    }
    ::poll(pfd.data(), pfd.size(), 10);
    // Clients first, then new connections: a pending client's hello that has arrived is read
    // before newer connections could push it out of the pending slots.
    for (std::size_t i = 1; i < pfd.size(); ++i) {
      auto it = clients_.find(ids[i]);
      if (it == clients_.end()) continue;
      Client& c = *it->second;
      if (pfd[i].revents & (POLLIN | POLLHUP | POLLERR)) on_readable(c);
    }
    if (pfd[0].revents & POLLIN) accept_all();
    const std::int64_t now = now_ns();
    housekeeping(now);
    for (auto& kv : clients_) {
      Client& c = *kv.second;
      if (c.fd < 0) continue;
      // Write what we can.
      while (c.out.size() > c.out_off) {
        const ssize_t n = ::send(c.fd, c.out.data() + c.out_off, c.out.size() - c.out_off,
                                 MSG_NOSIGNAL);
        if (n <= 0) {
          if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) break;
          c.closing = true;
          c.out.clear();
          c.out_off = 0;
          break;
        }
        c.out_off += static_cast<std::size_t>(n);
      }
      if (c.out_off == c.out.size()) {
        c.out.clear();
        c.out_off = 0;
      } else if (c.out_off > (1u << 20)) {
        c.out.erase(0, c.out_off);
        c.out_off = 0;
      }
    }
    for (auto it = clients_.begin(); it != clients_.end();) {
      Client& c = *it->second;
      if (c.fd < 0) {
        ++it;
        continue;
      }
      if (c.closing && c.closing_since_ns == 0) c.closing_since_ns = now;
      // Closed once its last frames are out, or after 2 s if the peer does not read them.
      if (c.closing && (c.out.size() == c.out_off || now - c.closing_since_ns > 2 * kNs)) {
        close_client(c, "closing");
        it = clients_.erase(it);
      } else {
        ++it;
      }
    }
    svc_.close_detached_recorders();
  }
}

}  // namespace robot
