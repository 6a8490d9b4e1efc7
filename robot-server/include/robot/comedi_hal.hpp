// The thesis' DAQ, an NI PCI-6024E, through comedilib (user space; the thesis used RTAI +
// kcomedilib).  Motor commands on the two 12-bit AO channels (the H-bridge takes 0-5 V:
// zero speed at ao_zero_v, full speed either way at ao_zero_v +/- ao_span_v), the encoders on
// the two 24-bit general-purpose counters (channel A on the counter's source pin, channel B on
// its hardware up/down pin, so the count is signed), the bumpers on DIO lines.
// Compiled whenever libcomedi-dev is found, so it builds (and its error paths are tested)
// without the card.
#pragma once
#include <cstdint>
#include <string>

#include "robot/hardware.hpp"

struct comedi_t_struct;

namespace robot {

struct ComediConfig {
  std::string device = "/dev/comedi0";
  int ao_subdevice = -1;            // -1: first analog-output subdevice
  int ao_channel[2] = {0, 1};       // left, right
  double ao_zero_v = 2.5;           // [V] command for zero speed
  double ao_span_v = 2.5;           // [V] command change for full duty
  int counter_subdevice[2] = {-1, -1};  // -1: first / second counter subdevice
  int counter_bits = 24;            // DAQ-STC general-purpose counters
  int encoder_sign[2] = {1, -1};    // mirror-mounted motors: right counts backwards
  int dio_subdevice = -1;           // -1: first digital I/O subdevice
  int bumper_channel[2] = {0, 1};   // DIO0/DIO1 (DIO6/7 are the counters' up/down pins)
  bool bumper_active_low = true;    // switches to ground with pull-ups
};

class ComediHal final : public HardwareInterface {
 public:
  explicit ComediHal(ComediConfig c) : c_(std::move(c)) {}
  ~ComediHal() override;
  ComediHal(const ComediHal&) = delete;
  ComediHal& operator=(const ComediHal&) = delete;

  /// Opens the device, finds the subdevices, configures counters (normal counting, hardware
  /// up/down, source pin, gate disabled, armed) and DIO directions, writes zero speed.
  bool configure(std::string& msg) override;
  bool read(double time_s, double period_s, HwState& state) override;
  bool write(double time_s, double period_s, const HwCommand& cmd) override;
  /// Last error text from read/write (set without allocation into a fixed buffer).
  const char* last_error() const { return err_; }

 private:
  bool fail(std::string& msg, const std::string& what);
  void set_err(const char* what);

  ComediConfig c_;
  void* dev_ = nullptr;  // comedi_t*
  int ao_ = -1, ctr_[2] = {-1, -1}, dio_ = -1;
  unsigned ao_maxdata_ = 0;
  double ao_min_v_ = 0, ao_max_v_ = 0;
  std::uint32_t last_raw_[2] = {0, 0};
  std::int64_t counts_[2] = {0, 0};
  bool have_raw_ = false;
  char err_[160] = {0};
};

}  // namespace robot
