#include "robot/comedi_hal.hpp"

#include <comedilib.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>

namespace robot {

namespace {
comedi_t* dev(void* p) { return static_cast<comedi_t*>(p); }

bool config_insn(comedi_t* d, int subd, lsampl_t* data, unsigned n) {
  comedi_insn insn;
  std::memset(&insn, 0, sizeof insn);
  insn.insn = INSN_CONFIG;
  insn.subdev = static_cast<unsigned>(subd);
  insn.chanspec = CR_PACK(0, 0, 0);
  insn.n = n;
  insn.data = data;
  return comedi_do_insn(d, &insn) >= 0;
}
}  // namespace

ComediHal::~ComediHal() {
  if (dev_) {
    HwCommand stop;
    stop.brake = true;
    write(0, 0, stop);
    comedi_close(dev(dev_));
  }
}

bool ComediHal::fail(std::string& msg, const std::string& what) {
  msg = "ComediHal(" + c_.device + "): " + what + ": " + comedi_strerror(comedi_errno());
  return false;
}

void ComediHal::set_err(const char* what) {
  std::snprintf(err_, sizeof err_, "%s: %s", what, comedi_strerror(comedi_errno()));
}

bool ComediHal::configure(std::string& msg) {
  dev_ = comedi_open(c_.device.c_str());
  if (!dev_) return fail(msg, "cannot open device");
  comedi_t* d = dev(dev_);
  ao_ = c_.ao_subdevice >= 0 ? c_.ao_subdevice : comedi_find_subdevice_by_type(d, COMEDI_SUBD_AO, 0);
  if (ao_ < 0) return fail(msg, "no analog-output subdevice");
  for (int i = 0; i < 2; ++i) {
    ctr_[i] = c_.counter_subdevice[i] >= 0
                  ? c_.counter_subdevice[i]
                  : comedi_find_subdevice_by_type(d, COMEDI_SUBD_COUNTER,
                                                  i == 0 ? 0 : static_cast<unsigned>(ctr_[0] + 1));
    if (ctr_[i] < 0) return fail(msg, "counter subdevice " + std::to_string(i) + " not found");
  }
  dio_ = c_.dio_subdevice >= 0 ? c_.dio_subdevice : comedi_find_subdevice_by_type(d, COMEDI_SUBD_DIO, 0);
  if (dio_ < 0) return fail(msg, "no digital I/O subdevice");

  ao_maxdata_ = comedi_get_maxdata(d, static_cast<unsigned>(ao_), 0);
  comedi_range* rng = comedi_get_range(d, static_cast<unsigned>(ao_), 0, 0);
  if (!rng || ao_maxdata_ == 0) return fail(msg, "cannot read the AO range");
  ao_min_v_ = rng->min;
  ao_max_v_ = rng->max;
  if (c_.ao_zero_v - c_.ao_span_v < ao_min_v_ || c_.ao_zero_v + c_.ao_span_v > ao_max_v_) {
    msg = "ComediHal(" + c_.device + "): ao_zero_v +/- ao_span_v outside the AO range";
    return false;
  }
  for (int i = 0; i < 2; ++i) {
    lsampl_t reset[1] = {INSN_CONFIG_RESET};
    if (!config_insn(d, ctr_[i], reset, 1)) return fail(msg, "counter reset");
    lsampl_t mode[2] = {INSN_CONFIG_SET_COUNTER_MODE,
                        NI_GPCT_COUNTING_MODE_NORMAL_BITS |
                            NI_GPCT_COUNTING_DIRECTION_HW_UP_DOWN_BITS};
    if (!config_insn(d, ctr_[i], mode, 2)) return fail(msg, "counter mode");
    lsampl_t clk[3] = {INSN_CONFIG_SET_CLOCK_SRC, NI_GPCT_SOURCE_PIN_i_CLOCK_SRC_BITS, 0};
    if (!config_insn(d, ctr_[i], clk, 3)) return fail(msg, "counter clock source");
    lsampl_t gate[3] = {INSN_CONFIG_SET_GATE_SRC, 0, NI_GPCT_DISABLED_GATE_SELECT};
    if (!config_insn(d, ctr_[i], gate, 3)) return fail(msg, "counter gate");
    lsampl_t arm[2] = {INSN_CONFIG_ARM, NI_GPCT_ARM_IMMEDIATE};
    if (!config_insn(d, ctr_[i], arm, 2)) return fail(msg, "counter arm");
  }
  for (int i = 0; i < 2; ++i)
    if (comedi_dio_config(d, static_cast<unsigned>(dio_), static_cast<unsigned>(c_.bumper_channel[i]),
                          COMEDI_INPUT) < 0)
      return fail(msg, "DIO bumper channel direction");
  HwCommand zero;
  if (!write(0, 0, zero)) return fail(msg, "initial zero command");
  have_raw_ = false;
  msg = "ComediHal(" + c_.device + "): AO subdevice " + std::to_string(ao_) + ", counters " +
        std::to_string(ctr_[0]) + "/" + std::to_string(ctr_[1]) + ", DIO " + std::to_string(dio_);
  return true;
}

bool ComediHal::read(double time_s, double, HwState& s) {
  comedi_t* d = dev(dev_);
  if (!d) {
    std::snprintf(err_, sizeof err_, "read before configure");
    return false;
  }
  const unsigned shift = 32u - static_cast<unsigned>(c_.counter_bits);
  for (int i = 0; i < 2; ++i) {
    lsampl_t raw = 0;
    if (comedi_data_read(d, static_cast<unsigned>(ctr_[i]), 0, 0, AREF_GROUND, &raw) < 0) {
      set_err("counter read");
      return false;
    }
    if (have_raw_) {
      // Difference modulo 2^bits, sign-extended: correct across wrap-around.
      const auto diff = static_cast<std::int32_t>((raw - last_raw_[i]) << shift) >> shift;
      counts_[i] += c_.encoder_sign[i] * static_cast<std::int64_t>(diff);
    }
    last_raw_[i] = raw;
    s.encoder_counts[i] = counts_[i];
  }
  have_raw_ = true;
  for (int i = 0; i < 2; ++i) {
    unsigned bit = 0;
    if (comedi_dio_read(d, static_cast<unsigned>(dio_), static_cast<unsigned>(c_.bumper_channel[i]),
                        &bit) < 0) {
      set_err("bumper read");
      return false;
    }
    s.bumper[i] = c_.bumper_active_low ? bit == 0 : bit != 0;
  }
  s.pose_fix_valid = false;
  s.stamp_s = time_s;
  return true;
}

bool ComediHal::write(double, double, const HwCommand& cmd) {
  comedi_t* d = dev(dev_);
  if (!d) {
    std::snprintf(err_, sizeof err_, "write before configure");
    return false;
  }
  for (int i = 0; i < 2; ++i) {
    const double duty = cmd.brake ? 0.0 : std::clamp(cmd.motor_duty[i], -1.0, 1.0);
    const double volts = c_.ao_zero_v + c_.ao_span_v * duty;
    const double frac = (volts - ao_min_v_) / (ao_max_v_ - ao_min_v_);
    const auto code = static_cast<lsampl_t>(std::lround(std::clamp(frac, 0.0, 1.0) * ao_maxdata_));
    if (comedi_data_write(d, static_cast<unsigned>(ao_), static_cast<unsigned>(c_.ao_channel[i]), 0,
                          AREF_GROUND, code) < 0) {
      set_err("AO write");
      return false;
    }
  }
  return true;
}

}  // namespace robot
