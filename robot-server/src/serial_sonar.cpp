#include "robot/serial_sonar.hpp"

#include <cerrno>
#include <cstring>
#include <fcntl.h>
#include <poll.h>
#include <termios.h>
#include <unistd.h>

namespace robot {

int open_serial_9600_8n1(const std::string& path, std::string& msg) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) {
    msg = path + ": open: " + std::strerror(errno);
    return -1;
  }
  termios t{};
  if (tcgetattr(fd, &t) != 0) {
    msg = path + ": tcgetattr: " + std::strerror(errno) + " (not a serial device?)";
    ::close(fd);
    return -1;
  }
  cfmakeraw(&t);                     // no echo, no canonical mode, no CR/LF translation
  t.c_cflag &= ~static_cast<tcflag_t>(CSIZE | PARENB | CSTOPB | CRTSCTS);
  t.c_cflag |= CS8 | CLOCAL | CREAD;  // 8 data bits, no parity, 1 stop bit, ignore modem lines
  t.c_iflag &= ~static_cast<tcflag_t>(IXON | IXOFF | IXANY);
  t.c_cc[VMIN] = 0;
  t.c_cc[VTIME] = 0;
  cfsetispeed(&t, B9600);
  cfsetospeed(&t, B9600);
  if (tcsetattr(fd, TCSANOW, &t) != 0) {
    msg = path + ": tcsetattr 9600 8N1 raw: " + std::strerror(errno);
    ::close(fd);
    return -1;
  }
  return fd;
}

SerialSonar::~SerialSonar() { stop(); }

bool SerialSonar::start(const std::string& path, std::string& msg) {
  fd_ = open_serial_9600_8n1(path, msg);
  if (fd_ < 0) return false;
  if (::pipe2(wake_, O_CLOEXEC | O_NONBLOCK) != 0) {
    msg = std::string("pipe2: ") + std::strerror(errno);
    ::close(fd_);
    fd_ = -1;
    return false;
  }
  th_ = std::thread([this] { run(); });
  return true;
}

void SerialSonar::stop() {
  if (th_.joinable()) {
    const char c = 'x';
    (void)!::write(wake_[1], &c, 1);
    th_.join();
  }
  for (int* fd : {&fd_, &wake_[0], &wake_[1]}) {
    if (*fd >= 0) ::close(*fd);
    *fd = -1;
  }
}

void SerialSonar::run() {
  std::uint8_t buf[512];
  pollfd p[2] = {{fd_, POLLIN, 0}, {wake_[0], POLLIN, 0}};
  while (true) {
    const int r = ::poll(p, 2, 500);
    if (r < 0 && errno != EINTR) break;
    if (p[1].revents) break;
    if (r <= 0) continue;
    if (p[0].revents & (POLLERR | POLLNVAL)) break;
    const ssize_t n = ::read(fd_, buf, sizeof buf);
    if (n < 0) {
      if (errno == EAGAIN || errno == EINTR) continue;
      break;
    }
    if (n == 0) {
      // pty whose writer closed (POLLHUP): wait a little instead of spinning.
      if (p[0].revents & POLLHUP) ::poll(&p[1], 1, 100);
      if (p[1].revents) break;
      continue;
    }
    bytes_ += static_cast<std::uint64_t>(n);
    std::lock_guard<std::mutex> lk(m_);
    for (ssize_t i = 0; i < n; ++i) {
      BoardPacket pk;
      if (!dec_.feed(buf[i], pk)) continue;
      if (n_ == kQueue) {  // drop the oldest: the loop fell behind
        head_ = (head_ + 1) % kQueue;
        --n_;
        ++overflow_;
      }
      q_[(head_ + n_) % kQueue] = pk;
      ++n_;
    }
  }
}

std::size_t SerialSonar::try_take(BoardPacket* out, std::size_t max) {
  std::unique_lock<std::mutex> lk(m_, std::try_to_lock);
  if (!lk.owns_lock()) return 0;
  std::size_t k = 0;
  while (k < max && n_ > 0) {
    out[k++] = q_[head_];
    head_ = (head_ + 1) % kQueue;
    --n_;
  }
  return k;
}

StreamCounters SerialSonar::counters() {
  std::lock_guard<std::mutex> lk(m_);
  return dec_.counters();
}

}  // namespace robot
