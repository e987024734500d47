// mq_frame.cpp -- see mq_frame.h and deploy/arduino/PROTOCOL.md.
#include "mq_frame.h"

#include <string.h>

namespace mq {
namespace {

void put_u16(uint8_t* p, uint16_t v) {
  p[0] = (uint8_t)(v & 0xFF);
  p[1] = (uint8_t)(v >> 8);
}
void put_i16(uint8_t* p, int16_t v) { put_u16(p, (uint16_t)v); }
void put_u32(uint8_t* p, uint32_t v) {
  put_u16(p, (uint16_t)(v & 0xFFFF));
  put_u16(p + 2, (uint16_t)(v >> 16));
}
uint16_t get_u16(const uint8_t* p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
int16_t get_i16(const uint8_t* p) { return (int16_t)get_u16(p); }

// Writes SOF, header and CRC around a payload already at out + 5.
size_t finish(uint8_t* out, uint8_t id, uint8_t seq, uint8_t len) {
  out[0] = kSof0;
  out[1] = kSof1;
  out[2] = len;
  out[3] = id;
  out[4] = seq;
  put_u16(out + 5 + len, crc16(out + 2, (size_t)3 + len));
  return (size_t)kOverhead + len;
}

// Fixed-point scaling of a signed value by num / 2^15, rounded to nearest.
int16_t scale_q15(int16_t raw, int32_t num) {
  int32_t v = (int32_t)raw * num;
  v = v >= 0 ? (v + 16384) >> 15 : -((-v + 16384) >> 15);
  return (int16_t)v;
}

}  // namespace

uint16_t crc16(const uint8_t* data, size_t n, uint16_t crc) {
  for (size_t i = 0; i < n; ++i) {
    crc ^= (uint16_t)((uint16_t)data[i] << 8);
    for (uint8_t b = 0; b < 8; ++b) {
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
  }
  return crc;
}

size_t encode(const ImuSample& m, uint8_t seq, uint8_t* out) {
  uint8_t* p = out + 5;
  put_u32(p, m.time_us);
  for (uint8_t i = 0; i < 3; ++i) put_i16(p + 4 + 2 * i, m.accel[i]);
  for (uint8_t i = 0; i < 3; ++i) put_i16(p + 10 + 2 * i, m.gyro[i]);
  return finish(out, kIdImuSample, seq, 16);
}

size_t encode(const Battery& m, uint8_t seq, uint8_t* out) {
  put_u16(out + 5, m.voltage_mv);
  put_i16(out + 7, m.current_ca);
  return finish(out, kIdBattery, seq, 4);
}

size_t encode(const Status& m, uint8_t seq, uint8_t* out) {
  uint8_t* p = out + 5;
  p[0] = (uint8_t)((m.armed ? 1 : 0) | (m.watchdog_tripped ? 2 : 0));
  put_u16(p + 1, m.rx_frames_ok);
  put_u16(p + 3, m.rx_bad_crc);
  put_u16(p + 5, m.rx_seq_gaps);
  put_u16(p + 7, m.rx_malformed);
  put_i16(p + 9, m.servo_cdeg);
  return finish(out, kIdStatus, seq, 11);
}

size_t encode(const Error& m, uint8_t seq, uint8_t* out) {
  out[5] = m.code;
  put_u16(out + 6, m.detail);
  return finish(out, kIdError, seq, 3);
}

size_t encode(const Pong& m, uint8_t seq, uint8_t* out) {
  put_u16(out + 5, m.nonce);
  put_u32(out + 7, m.time_us);
  return finish(out, kIdPong, seq, 6);
}

Decoder::Decoder() : n_(0), have_seq_(false), last_seq_(0) { memset(&stats_, 0, sizeof stats_); }

void Decoder::discard(uint8_t count) {
  memmove(buf_, buf_ + count, (size_t)(n_ - count));
  n_ = (uint8_t)(n_ - count);
}

void Decoder::push(uint8_t byte, Handler on_msg, void* ctx) {
  if (n_ >= kMaxFrame) {  // cannot happen: a full candidate is always resolved below
    discard(1);
    stats_.garbage_bytes++;
  }
  buf_[n_++] = byte;
  for (;;) {
    uint8_t j = 0;  // hunt for the start of frame
    while (j + 1 < n_ && !(buf_[j] == kSof0 && buf_[j + 1] == kSof1)) ++j;
    if (j + 1 >= n_) {  // none: keep a trailing first SOF byte, drop the rest
      uint8_t keep = buf_[n_ - 1] == kSof0 ? 1 : 0;
      stats_.garbage_bytes += (uint8_t)(n_ - keep);
      discard((uint8_t)(n_ - keep));
      return;
    }
    stats_.garbage_bytes += j;
    discard(j);
    if (n_ < 3) return;
    uint8_t len = buf_[2];
    if (len > kMaxPayload) {  // impossible length: a false start of frame
      stats_.malformed++;
      stats_.garbage_bytes++;
      discard(1);
      continue;
    }
    uint8_t end = (uint8_t)(kOverhead + len);
    if (n_ < end) return;
    if (crc16(buf_ + 2, (size_t)end - 4) != get_u16(buf_ + end - 2)) {
      bool inner_sof = buf_[end - 1] == kSof0;
      for (uint8_t k = 1; k + 1 < end && !inner_sof; ++k) inner_sof = buf_[k] == kSof0 && buf_[k + 1] == kSof1;
      if (inner_sof) stats_.truncated++; else stats_.bad_crc++;
      stats_.garbage_bytes++;
      discard(1);
      continue;
    }
    Downlink msg;
    bool ok = frame(msg);
    discard(end);
    if (ok) on_msg(msg, ctx);
  }
}

// Accounts for the CRC-valid frame at the start of buf_; true when msg holds a valid message.
bool Decoder::frame(Downlink& msg) {
  const uint8_t len = buf_[2];
  const uint8_t* p = buf_ + 5;
  memset(&msg, 0, sizeof msg);
  msg.id = buf_[3];
  msg.seq = buf_[4];
  if (have_seq_ && msg.seq != (uint8_t)(last_seq_ + 1)) stats_.seq_gaps++;
  have_seq_ = true;
  last_seq_ = msg.seq;
  bool valid;
  if (msg.id == kIdActuatorCommand) {
    valid = len == 11;
    if (valid) {
      for (uint8_t i = 0; i < 4; ++i) msg.actuator.throttle[i] = get_u16(p + 2 * i);
      msg.actuator.fold_cdeg = get_i16(p + 8);
      msg.actuator.armed = p[10] == 1;
      for (uint8_t i = 0; i < 4; ++i) valid = valid && msg.actuator.throttle[i] <= kThrottleFull;
      valid = valid && msg.actuator.fold_cdeg >= 0 && msg.actuator.fold_cdeg <= kFoldMaxCdeg && p[10] <= 1;
    }
  } else if (msg.id == kIdPing) {
    valid = len == 2;
    if (valid) msg.ping.nonce = get_u16(p);
  } else {
    stats_.unknown_id++;
    return false;
  }
  if (!valid) {
    stats_.malformed++;
    return false;
  }
  stats_.frames_ok++;
  return true;
}

bool Watchdog::tripped(uint32_t now_us) {
  if (fed_ && (uint32_t)(now_us - last_feed_us_) >= kWatchdogTimeoutUs) fed_ = false;
  return !fed_;
}

void esc_pulses_us(const ActuatorCommand& cmd, bool tripped, uint16_t out_us[4]) {
  for (uint8_t i = 0; i < 4; ++i) {
    uint16_t t = cmd.throttle[i] > kThrottleFull ? kThrottleFull : cmd.throttle[i];
    out_us[i] = (tripped || !cmd.armed) ? kEscMinUs : (uint16_t)(kEscMinUs + (t + 5) / 10);
  }
}

void esc_pulses_ticks(const ActuatorCommand& cmd, bool tripped, uint16_t out_ticks[4]) {
  for (uint8_t i = 0; i < 4; ++i) {
    uint16_t t = cmd.throttle[i] > kThrottleFull ? kThrottleFull : cmd.throttle[i];
    uint16_t lo = (uint16_t)(kEscMinUs * kTicksPerUs);
    out_ticks[i] = (tripped || !cmd.armed) ? lo : (uint16_t)(lo + (t + 2) / 5);
  }
}

void build_frame(const uint16_t esc_ticks[4], uint16_t servo_ticks, PulseFrame& out) {
  uint16_t width[kOutputs] = {esc_ticks[0], esc_ticks[1], esc_ticks[2], esc_ticks[3], servo_ticks};
  out.n = 0;
  uint8_t done = 0;  // outputs already placed
  while (done != (1 << kOutputs) - 1) {
    uint16_t least = 0xFFFF;
    for (uint8_t i = 0; i < kOutputs; ++i) {
      if (!(done & (1 << i)) && width[i] < least) least = width[i];
    }
    uint8_t mask = 0;
    for (uint8_t i = 0; i < kOutputs; ++i) {
      if (!(done & (1 << i)) && width[i] == least) mask = (uint8_t)(mask | (1 << i));
    }
    out.fall_ticks[out.n] = least;
    out.fall_mask[out.n] = mask;
    out.n++;
    done = (uint8_t)(done | mask);
  }
}

uint16_t servo_pulse_us(int16_t fold_cdeg, const ServoCal& cal) {
  int32_t c = fold_cdeg < cal.min_cdeg ? cal.min_cdeg : (fold_cdeg > cal.max_cdeg ? cal.max_cdeg : fold_cdeg);
  int32_t span_cdeg = (int32_t)cal.max_cdeg - cal.min_cdeg;
  if (span_cdeg <= 0) return cal.us_at_min;
  int32_t span_us = (int32_t)cal.us_at_max - cal.us_at_min;
  int32_t num = (c - cal.min_cdeg) * span_us;  // |num| < 2^31 for any int16 range and 16-bit us
  int32_t off = num >= 0 ? (num + span_cdeg / 2) / span_cdeg : -((-num + span_cdeg / 2) / span_cdeg);
  return (uint16_t)(cal.us_at_min + off);
}

// 16 g range: 2048 counts/g -> m/s^2 * 200: 9.80665 / 2048 * 200 = 0.957681 = 31381 / 2^15.
int16_t accel_counts_from_mpu16g(int16_t raw) { return scale_q15(raw, 31381); }
// 2000 deg/s range: 16.4 counts/(deg/s) -> rad/s * 800: pi/180 / 16.4 * 800 = 0.851380 = 27898 / 2^15.
int16_t gyro_counts_from_mpu2000dps(int16_t raw) { return scale_q15(raw, 27898); }

}  // namespace mq
