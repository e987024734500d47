// mq_frame.h -- the Arduino end of the Pi link (deploy/arduino/PROTOCOL.md), as plain C++.
//
// Framing, CRC, the downlink decoder, uplink encoders, the motor watchdog and the unit
// conversions the sketch needs. No Arduino headers, no clock, no I/O: time is an argument.
// Compiles as C++11 (avr-gcc in the Arduino IDE) and C++17 (host tests, see
// tests/arduino_host/host_vectors.cpp). Wire fields stay in their integer units here.
#ifndef MQ_FRAME_H
#define MQ_FRAME_H

#include <stddef.h>
#include <stdint.h>

namespace mq {

const uint8_t kSof0 = 0xA5;           // start of frame, first byte
const uint8_t kSof1 = 0x5A;           // start of frame, second byte
const uint8_t kProtocolVersion = 1;   // detail of the BOOT message
const uint8_t kMaxPayload = 32;       // a larger length byte is a false start of frame
const uint8_t kOverhead = 7;          // SOF(2) + len + id + seq + CRC(2)
const uint8_t kMaxFrame = kMaxPayload + kOverhead;

// Motor watchdog: no valid ActuatorCommand for this long -> every ESC at minimum. With a
// loop pass under 2 ms and the pulse train's 2.5 ms frame (a width is taken at a frame's
// start and ends within it), the ESCs see minimum throttle at most 79.5 ms after the last
// command (PROTOCOL.md section 6).
const uint32_t kWatchdogTimeoutUs = 75000;
const uint16_t kEscMinUs = 1000;      // zero throttle, disarmed, watchdog tripped
const uint16_t kEscMaxUs = 2000;      // full throttle
const uint16_t kThrottleFull = 10000; // throttle counts for 100 %
const int16_t kFoldMaxCdeg = 9000;    // largest fold command on the wire (90.00 deg)
const int16_t kInt16None = -32768;    // "not measured" in optional int16 fields

enum MsgId {
  kIdActuatorCommand = 0x01,
  kIdPing = 0x02,
  kIdImuSample = 0x81,
  kIdBattery = 0x82,
  kIdStatus = 0x83,
  kIdError = 0x84,
  kIdPong = 0x85,
};

enum ErrorCode {
  kErrBoot = 1,         // detail = kProtocolVersion
  kErrImuInit = 2,      // detail = WHO_AM_I read, or 0x100 + Wire status
  kErrImuRead = 3,      // detail = Wire status or bytes received
  kErrTxOverrun = 4,    // detail = uplink frames dropped since boot (mod 2^16)
  kErrLoopOverrun = 5,  // detail = lateness of the IMU schedule in us (saturated)
};

// ---- downlink (Pi -> Arduino), decoded here --------------------------------------------
struct ActuatorCommand {
  uint16_t throttle[4];  // 0..10000 = 0..100.00 %, index = ESC output
  int16_t fold_cdeg;     // fold servo angle gamma, centi-degrees, 0..9000
  bool armed;            // false forces every ESC to minimum
};
struct Ping {
  uint16_t nonce;  // echoed in the Pong
};
struct Downlink {       // one decoded downlink message; only the member named by id is set
  uint8_t id;           // kIdActuatorCommand or kIdPing
  uint8_t seq;
  ActuatorCommand actuator;
  Ping ping;
};

// ---- uplink (Arduino -> Pi), encoded here -----------------------------------------------
struct ImuSample {
  uint32_t time_us;  // micros() at the read
  int16_t accel[3];  // body FLU, 1/200 m/s^2 per count, -32767..32767
  int16_t gyro[3];   // body FLU, 1/800 rad/s per count, -32767..32767
};
struct Battery {
  uint16_t voltage_mv;
  int16_t current_ca;  // centi-amperes, kInt16None when not measured
};
struct Status {
  bool armed;
  bool watchdog_tripped;
  uint16_t rx_frames_ok, rx_bad_crc, rx_seq_gaps, rx_malformed;
  int16_t servo_cdeg;  // servo feedback, kInt16None when not available
};
struct Error {
  uint8_t code;  // ErrorCode
  uint16_t detail;
};
struct Pong {
  uint16_t nonce;
  uint32_t time_us;
};

// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.
uint16_t crc16(const uint8_t* data, size_t n, uint16_t crc = 0xFFFF);

// Each encoder writes one whole frame into out (kMaxFrame bytes) and returns its length.
size_t encode(const ImuSample& m, uint8_t seq, uint8_t* out);
size_t encode(const Battery& m, uint8_t seq, uint8_t* out);
size_t encode(const Status& m, uint8_t seq, uint8_t* out);
size_t encode(const Error& m, uint8_t seq, uint8_t* out);
size_t encode(const Pong& m, uint8_t seq, uint8_t* out);

// Receiver counters; see DecoderStats in companion/links/arduino.py for their meaning.
struct Stats {
  uint32_t frames_ok, bad_crc, truncated, malformed, unknown_id, seq_gaps, garbage_bytes;
};

// Streaming downlink decoder, byte by byte, with the same rules as the Python Decoder.
class Decoder {
 public:
  typedef void (*Handler)(const Downlink& msg, void* ctx);
  Decoder();
  // Consume one byte; calls on_msg for every message it completes (possibly several).
  void push(uint8_t byte, Handler on_msg, void* ctx);
  const Stats& stats() const { return stats_; }

 private:
  void discard(uint8_t count);
  bool frame(Downlink& out);
  uint8_t buf_[kMaxFrame];
  uint8_t n_;
  bool have_seq_;
  uint8_t last_seq_;
  Stats stats_;
};

// Motor watchdog. Latches: once tripped it stays tripped until the next feed, so a silence
// longer than the micros() wrap (71.6 min) can never look fresh. Tripped before the first feed.
class Watchdog {
 public:
  Watchdog() : last_feed_us_(0), fed_(false) {}
  void feed(uint32_t now_us) { last_feed_us_ = now_us; fed_ = true; }
  // True when the motors must be at minimum. now_us must not precede the last feed.
  bool tripped(uint32_t now_us);

 private:
  uint32_t last_feed_us_;
  bool fed_;
};

// ESC pulse widths for a command: 1000 + throttle/10 us, or 1000 us for all four when the
// command is disarmed or the watchdog has tripped.
void esc_pulses_us(const ActuatorCommand& cmd, bool tripped, uint16_t out_us[4]);

// ---- the pulse train (PROTOCOL.md section 6) ---------------------------------------------
// Timer1 counts at 16 MHz / 8, so one tick is 0.5 us. Every output rises at the start of a
// frame; each falls at its own width. The ESCs get a pulse every frame (400 Hz), the fold
// servo every kServoEveryFrames frames (50 Hz).
const uint8_t kTicksPerUs = 2;
const uint16_t kFrameTicks = 5000;     // 2500 us: 400 Hz
const uint8_t kServoEveryFrames = 8;   // 20 ms: 50 Hz
const uint8_t kOutputs = 5;            // bit i of a mask: ESC i (0..3), bit 4: the fold servo
const uint8_t kServoBit = 0x10;

// ESC pulse widths in ticks: 2000 + throttle/5 (1000 + throttle/10 us, at 0.5 us), or 2000
// (1000 us) for all four when the command is disarmed or the watchdog has tripped.
void esc_pulses_ticks(const ActuatorCommand& cmd, bool tripped, uint16_t out_ticks[4]);

// The falling edges of one frame, in the order they happen, relative to the frame's start.
struct PulseFrame {
  uint8_t n;                    // distinct fall times, 1..kOutputs
  uint16_t fall_ticks[kOutputs];  // ascending
  uint8_t fall_mask[kOutputs];    // the outputs that fall at that time
};
// Sorts the four ESC widths and the servo width (all in ticks, below kFrameTicks) into the
// frame's edges; outputs with equal widths fall together.
void build_frame(const uint16_t esc_ticks[4], uint16_t servo_ticks, PulseFrame& out);

// Fold servo calibration: the angle range the mechanics allow and the pulses at its ends.
struct ServoCal {
  int16_t min_cdeg, max_cdeg;
  uint16_t us_at_min, us_at_max;
};
// Pulse width for a fold command, clamped to the calibrated range, rounded to nearest us.
uint16_t servo_pulse_us(int16_t fold_cdeg, const ServoCal& cal);

// MPU-6050 raw counts (+-16 g and +-2000 deg/s ranges) to wire counts.
int16_t accel_counts_from_mpu16g(int16_t raw);
int16_t gyro_counts_from_mpu2000dps(int16_t raw);

}  // namespace mq

#endif  // MQ_FRAME_H
