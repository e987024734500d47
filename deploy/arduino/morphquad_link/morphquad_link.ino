// morphquad_link.ino -- Arduino Nano (ATmega328P, 16 MHz) end of the Pi link.
//
// Specification: ../PROTOCOL.md. This file is the hardware shell only: pins, schedule, Servo,
// Wire and Serial. Framing, CRC, decoding, the motor watchdog and every unit conversion are in
// mq_frame.{h,cpp}, which are plain C++ tested on the host (tests/test_arduino_link.py).
//
// Safety: the ESCs get 1000 us unless the last ActuatorCommand is armed and younger than
// mq::kWatchdogTimeoutUs; the AVR hardware watchdog resets the board if loop() hangs (the
// pins then float and the ESCs lose their signal). Needs a bootloader that survives a
// watchdog reset (Optiboot, the "new bootloader" Nano); the old Nano bootloader reset-loops.
#include <Servo.h>
#include <Wire.h>
#include <avr/wdt.h>

#include "mq_frame.h"

// ---- configuration ----------------------------------------------------------------------
const uint32_t kBaud = 500000;                   // exact on 16 MHz (PROTOCOL.md section 1)
const uint8_t kEscPins[4] = {3, 5, 6, 9};        // ESC outputs 0..3 (PROTOCOL.md section 5)
const uint8_t kFoldServoPin = 10;
const mq::ServoCal kFoldCal = {0, 5000, 1000, 1556};  // 0..50 deg; ~11.1 us/deg: calibrate
const uint32_t kImuPeriodUs = 2500;              // 400 Hz: the Pi's control loop runs on each sample
const uint32_t kBatteryPeriodUs = 100000;        // 10 Hz
const uint32_t kStatusPeriodUs = 100000;         // 10 Hz, offset by half a period from battery
const uint8_t kMpuAddress = 0x68;                // AD0 low
const uint8_t kBatteryVoltagePin = A0;           // through a 10k:1k divider
const uint32_t kBatteryMvPerCountX1023 = 55000;  // 5 V reference * 11 (divider), per 1023 counts
const int8_t kBatteryCurrentPin = -1;            // analog pin of an ACS712-30A, or -1 for none
const int8_t kServoFeedbackPin = -1;             // analog pin of the servo pot, or -1 for none
const int16_t kFeedbackAdcAt0 = 100, kFeedbackAdcAt50 = 400;  // pot counts at 0 and 50 deg

// ---- state ------------------------------------------------------------------------------
Servo g_esc[4];
Servo g_fold;
uint16_t g_esc_us[4] = {mq::kEscMinUs, mq::kEscMinUs, mq::kEscMinUs, mq::kEscMinUs};  // pulses written
mq::Decoder g_rx;
mq::Watchdog g_watchdog;
mq::ActuatorCommand g_cmd;  // last valid command (zero-initialised: disarmed)
uint32_t g_now_us;          // the time of this loop() pass, shared with the message handler
uint8_t g_tx_seq = 0;
uint16_t g_tx_dropped = 0, g_tx_dropped_reported = 0;
uint8_t g_frame[mq::kMaxFrame];
bool g_imu_ok = false;

// Sends g_frame[0..n) if the TX buffer has room; a dropped frame still uses its sequence
// number, so the Pi sees the loss as a gap.
void transmit(size_t n) {
  g_tx_seq++;
  if ((size_t)Serial.availableForWrite() < n) {
    g_tx_dropped++;
    return;
  }
  Serial.write(g_frame, n);
}

void send_error(uint8_t code, uint16_t detail) {
  mq::Error e = {code, detail};
  transmit(mq::encode(e, g_tx_seq, g_frame));
}

// ---- IMU: MPU-6050 over I2C, polled -----------------------------------------------------
bool mpu_write(uint8_t reg, uint8_t value) {
  Wire.beginTransmission(kMpuAddress);
  Wire.write(reg);
  Wire.write(value);
  return Wire.endTransmission() == 0;
}

// Wakes and configures the MPU-6050; reports IMU_INIT with the reason when it is not there.
bool imu_init() {
  Wire.beginTransmission(kMpuAddress);
  Wire.write(0x75);  // WHO_AM_I
  uint8_t status = Wire.endTransmission(false);
  if (status != 0 || Wire.requestFrom(kMpuAddress, (uint8_t)1) != 1) {
    send_error(mq::kErrImuInit, (uint16_t)(0x100 + status));
    return false;
  }
  uint8_t who = (uint8_t)Wire.read();
  bool ok = who == 0x68 && mpu_write(0x6B, 0x01)  // PWR_MGMT_1: awake, clock = gyro X PLL
            && mpu_write(0x1A, 0x02)              // CONFIG: DLPF ~94 Hz, gyro at 1 kHz
            && mpu_write(0x19, 0x00)              // SMPLRT_DIV: 1 kHz / 1: each 400 Hz read is < 1 ms old
            && mpu_write(0x1B, 0x18)              // GYRO_CONFIG: +-2000 deg/s
            && mpu_write(0x1C, 0x18);             // ACCEL_CONFIG: +-16 g
  if (!ok) send_error(mq::kErrImuInit, who);
  return ok;
}

// Reads accel, temperature and gyro (14 bytes from 0x3B, big-endian) and sends an ImuSample.
// Mounting: chip x arrow forward, component side up, so the MPU axes are already FLU.
void imu_sample() {
  Wire.beginTransmission(kMpuAddress);
  Wire.write(0x3B);
  uint8_t status = Wire.endTransmission(false);
  uint8_t got = status == 0 ? Wire.requestFrom(kMpuAddress, (uint8_t)14) : 0;
  if (got != 14) {
    send_error(mq::kErrImuRead, status != 0 ? status : got);
    g_imu_ok = false;  // re-initialised at the next status tick
    return;
  }
  int16_t raw[7];
  for (uint8_t i = 0; i < 7; ++i) {  // two statements: the order of the reads matters
    uint8_t hi = (uint8_t)Wire.read();
    uint8_t lo = (uint8_t)Wire.read();
    raw[i] = (int16_t)(((uint16_t)hi << 8) | lo);
  }
  mq::ImuSample m;
  m.time_us = g_now_us;
  for (uint8_t i = 0; i < 3; ++i) {
    m.accel[i] = mq::accel_counts_from_mpu16g(raw[i]);
    m.gyro[i] = mq::gyro_counts_from_mpu2000dps(raw[4 + i]);
  }
  transmit(mq::encode(m, g_tx_seq, g_frame));
}

// ---- battery and status -----------------------------------------------------------------
void send_battery() {
  mq::Battery b;
  b.voltage_mv = (uint16_t)((uint32_t)analogRead(kBatteryVoltagePin) * kBatteryMvPerCountX1023 / 1023);
  b.current_ca = mq::kInt16None;
  if (kBatteryCurrentPin >= 0) {  // ACS712-30A: 2.5 V at 0 A, 66 mV/A
    int32_t mv = (int32_t)analogRead(kBatteryCurrentPin) * 5000 / 1023;
    b.current_ca = (int16_t)((mv - 2500) * 100 / 66);
  }
  transmit(mq::encode(b, g_tx_seq, g_frame));
}

void send_status(bool tripped) {
  const mq::Stats& s = g_rx.stats();
  mq::Status st;
  st.armed = g_cmd.armed && !tripped;
  st.watchdog_tripped = tripped;
  st.rx_frames_ok = (uint16_t)s.frames_ok;
  st.rx_bad_crc = (uint16_t)(s.bad_crc + s.truncated);
  st.rx_seq_gaps = (uint16_t)s.seq_gaps;
  st.rx_malformed = (uint16_t)(s.malformed + s.unknown_id);
  st.servo_cdeg = mq::kInt16None;
  if (kServoFeedbackPin >= 0) {
    st.servo_cdeg = (int16_t)map(analogRead(kServoFeedbackPin), kFeedbackAdcAt0, kFeedbackAdcAt50, 0, 5000);
  }
  transmit(mq::encode(st, g_tx_seq, g_frame));
  if (g_tx_dropped != g_tx_dropped_reported) {
    g_tx_dropped_reported = g_tx_dropped;
    send_error(mq::kErrTxOverrun, g_tx_dropped);
  }
}

// ---- downlink ---------------------------------------------------------------------------
void on_message(const mq::Downlink& m, void*) {
  if (m.id == mq::kIdActuatorCommand) {
    g_cmd = m.actuator;
    g_watchdog.feed(g_now_us);
    if (!g_fold.attached()) g_fold.attach(kFoldServoPin);  // no servo motion before the first command
    g_fold.writeMicroseconds(mq::servo_pulse_us(m.actuator.fold_cdeg, kFoldCal));
  } else if (m.id == mq::kIdPing) {
    mq::Pong p = {m.ping.nonce, g_now_us};
    transmit(mq::encode(p, g_tx_seq, g_frame));
  }
}

// ---- main -------------------------------------------------------------------------------
uint32_t g_next_imu_us, g_next_battery_us, g_next_status_us;

bool due(uint32_t& next_us, uint32_t period_us) {
  if ((int32_t)(g_now_us - next_us) < 0) return false;
  next_us += period_us;
  return true;
}

void setup() {
  for (uint8_t i = 0; i < 4; ++i) {  // minimum before and after attach: never a 1500 us default pulse
    g_esc[i].writeMicroseconds(mq::kEscMinUs);
    g_esc[i].attach(kEscPins[i], mq::kEscMinUs, mq::kEscMaxUs);
    g_esc[i].writeMicroseconds(mq::kEscMinUs);
  }
  Serial.begin(kBaud);
  Wire.begin();
  Wire.setClock(400000);
#if defined(WIRE_HAS_TIMEOUT)
  Wire.setWireTimeout(3000, true);  // a stuck bus must not hang loop() (and the watchdog logic)
#endif
  send_error(mq::kErrBoot, mq::kProtocolVersion);
  g_imu_ok = imu_init();
  g_now_us = micros();
  g_next_imu_us = g_now_us;
  g_next_battery_us = g_now_us;
  g_next_status_us = g_now_us + kStatusPeriodUs / 2;
  wdt_enable(WDTO_60MS);
}

void loop() {
  wdt_reset();
  g_now_us = micros();
  while (Serial.available() > 0) g_rx.push((uint8_t)Serial.read(), on_message, nullptr);

  const bool tripped = g_watchdog.tripped(g_now_us);
  uint16_t pulses[4];
  mq::esc_pulses_us(g_cmd, tripped, pulses);
  for (uint8_t i = 0; i < 4; ++i) {
    if (pulses[i] != g_esc_us[i]) g_esc[i].writeMicroseconds(g_esc_us[i] = pulses[i]);
  }

  if (g_imu_ok && due(g_next_imu_us, kImuPeriodUs)) {
    uint32_t late_us = g_now_us - (g_next_imu_us - kImuPeriodUs);
    if (late_us > kImuPeriodUs) {  // fell a whole period behind: report and re-phase
      send_error(mq::kErrLoopOverrun, late_us > 65535 ? 65535 : (uint16_t)late_us);
      g_next_imu_us = g_now_us + kImuPeriodUs;
    }
    imu_sample();
  }
  if (due(g_next_battery_us, kBatteryPeriodUs)) send_battery();
  if (due(g_next_status_us, kStatusPeriodUs)) {
    send_status(tripped);
    if (!g_imu_ok) g_imu_ok = imu_init();
  }
}
