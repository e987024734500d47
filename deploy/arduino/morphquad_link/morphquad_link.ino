// morphquad_link.ino -- Arduino Nano (ATmega328P, 16 MHz) end of the Pi link.
//
// Specification: ../PROTOCOL.md. This file is the hardware shell only: pins, schedule, the
// pulse train on Timer1, Wire and Serial. Framing, CRC, decoding, the motor watchdog, the pulse
// widths and every unit conversion are in mq_frame.{h,cpp}, which are plain C++ tested on the
// host (tests/test_arduino_link.py). Built with `make firmware` (build/firmware/morphquad_link.hex).
//
// Safety: the ESCs get 1000 us unless the last ActuatorCommand is armed and younger than
// mq::kWatchdogTimeoutUs; the AVR hardware watchdog resets the board if loop() hangs (the
// pins then float and the ESCs lose their signal). Needs a bootloader that survives a
// watchdog reset (Optiboot, the "new bootloader" Nano); the old Nano bootloader reset-loops.
#include <Arduino.h>
#include <Wire.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "mq_frame.h"

// ---- configuration ----------------------------------------------------------------------
const uint32_t kBaud = 500000;                   // exact on 16 MHz (PROTOCOL.md section 1)
// The pulse outputs are PORTB bits 0..4: ESC outputs 0..3 on D8..D11, the fold servo on D12
// (PROTOCOL.md section 6). They are driven by the Timer1 compare interrupt below.
const uint8_t kEscMask = 0x0F;                   // PB0..PB3 = D8..D11
const uint8_t kServoMask = mq::kServoBit;        // PB4 = D12
const mq::ServoCal kFoldCal = {0, 5000, 1000, 1556};  // 0..50 deg; ~11.1 us/deg: calibrate
const uint32_t kImuPeriodUs = 2500;              // 400 Hz: the Pi's control loop runs on each sample
const uint32_t kBatteryPeriodUs = 100000;        // 10 Hz
const uint32_t kStatusPeriodUs = 100000;         // 10 Hz, offset by half a period from battery
const uint8_t kMpuAddress = 0x68;                // AD0 low
const uint8_t kBatteryVoltagePin = A0;           // through a 10k:1k divider
const uint32_t kBatteryMvPerCountX1023 = 55000;  // 5 V reference * 11 (divider), per 1023 counts
const int8_t kBatteryCurrentPin = -1;            // analog pin of an ACS712-30A, or -1 for none
const int8_t kServoFeedbackPin = A1;             // analog pin of the servo's pot (its wiper), or -1 for none
const int16_t kFeedbackAdcAt0 = 100, kFeedbackAdcAt50 = 400;  // pot counts at 0 and 50 deg

// Why the board last reset (MCUSR), saved before anything else runs: after a watchdog reset
// the watchdog stays enabled at its shortest timeout (16 ms) until it is turned off, so it is
// turned off here, first (avr-libc's documented .init3 idiom). The sketch re-enables it.
uint8_t g_reset_cause __attribute__((section(".noinit")));
void save_reset_cause(void) __attribute__((naked, used, section(".init3")));
void save_reset_cause(void) {
  g_reset_cause = MCUSR;
  MCUSR = 0;
  wdt_disable();
}

// ---- the pulse train: Timer1 compare A, 0.5 us ticks ------------------------------------
// Each frame the interrupt raises the outputs together, then lowers each at its width. It is
// woken kLeadTicks before each edge and waits for the exact tick with interrupts off, so
// another interrupt that delays it by less than that cannot move an edge. Edges closer than
// kLeadTicks + kJoinTicks are done in the same pass. A new set of widths (g_pulse_next) is
// taken only at a frame's rise: a pulse is never cut short or stretched by a new command.
// A frame starts kFrameTicks (2.5 ms, 400 Hz) after the previous one, or earlier when new
// widths arrive once the previous frame's pulses have ended, but never sooner than
// kMinFrameTicks after it: the ESCs see a command as soon as the loop has it (PROTOCOL.md
// section 6). The servo gets a pulse in the first frame 18.75 ms or more after its last one.
const uint16_t kLeadTicks = 40;        // 20 us: longer than any other interrupt of this sketch
const uint16_t kJoinTicks = 16;        // 8 us
const uint16_t kMinFrameTicks = 4100;  // 2050 us: a 2000 us pulse and 50 us low (488 Hz at most)
const uint16_t kServoPeriodTicks = mq::kServoEveryFrames * mq::kFrameTicks - mq::kFrameTicks / 2;
mq::PulseFrame g_pulse_now, g_pulse_next;
volatile bool g_pulse_pending = false;
volatile bool g_servo_on = false;  // the servo gets pulses only after the first command
uint16_t g_frame_start;            // TCNT1 at this frame's rising edge (the next one, while g_edge is 0)
uint16_t g_last_rise;              // TCNT1 at the previous frame's rising edge
uint16_t g_last_servo_rise;        // and at the servo's last one
uint8_t g_edge = 0;                // 0: the rise; k: the k-th fall time

ISR(TIMER1_COMPA_vect) {
  for (;;) {
    if (g_edge == 0 && g_pulse_pending) {  // widths are taken at the rise: the newest command goes out
      g_pulse_now = g_pulse_next;
      g_pulse_pending = false;
    }
    const uint16_t at = g_frame_start + (g_edge == 0 ? 0 : g_pulse_now.fall_ticks[g_edge - 1]);
    // Both edges are one read-modify-write of PORTB after the wait, computed before it.
    uint8_t rise = 0, keep = 0xFF;
    if (g_edge == 0) {
      rise = kEscMask;
      if (g_servo_on && (uint16_t)(at - g_last_servo_rise) >= kServoPeriodTicks) rise |= kServoMask;
    } else {
      keep = (uint8_t)~g_pulse_now.fall_mask[g_edge - 1];
    }
    while ((int16_t)(TCNT1 - at) < 0) {
    }
    PORTB = (uint8_t)((PORTB & keep) | rise);
    if (g_edge == 0) {
      g_last_rise = at;
      if (rise & kServoMask) g_last_servo_rise = at;
    }
    if (g_edge < g_pulse_now.n) {
      ++g_edge;
    } else {  // the frame's last fall: the next rise, one frame after this one's, or as soon as
      g_edge = 0;  // allowed if new widths came during this frame
      g_frame_start = g_last_rise + (g_pulse_pending ? kMinFrameTicks : mq::kFrameTicks);
      const uint16_t soonest = TCNT1 + 2 * kLeadTicks;
      if ((int16_t)(g_frame_start - soonest) < 0) g_frame_start = soonest;
    }
    const uint16_t next = g_frame_start + (g_edge == 0 ? 0 : g_pulse_now.fall_ticks[g_edge - 1]);
    if ((int16_t)(next - TCNT1) > (int16_t)(kLeadTicks + kJoinTicks)) {
      OCR1A = next - kLeadTicks;
      return;
    }
  }
}

// Hands new widths to the interrupt; they go out in the next frame, which starts now if the
// previous frame's pulses are over and kMinFrameTicks have passed since its rise.
void set_pulses(const uint16_t esc_ticks[4], uint16_t servo_ticks) {
  mq::PulseFrame f;
  mq::build_frame(esc_ticks, servo_ticks, f);
  uint8_t sreg = SREG;
  cli();
  g_pulse_next = f;
  g_pulse_pending = true;
  const uint16_t now = TCNT1;
  if (g_edge == 0 && (int16_t)(OCR1A - now) > 8) {  // waiting for a rise whose wake-up has not come
    uint16_t want = now + 2 * kLeadTicks;  // woken kLeadTicks from now: a lead's margin for other interrupts
    if ((int16_t)(want - (uint16_t)(g_last_rise + kMinFrameTicks)) < 0) want = g_last_rise + kMinFrameTicks;
    if ((int16_t)(g_frame_start - want) > 0) {
      g_frame_start = want;
      OCR1A = want - kLeadTicks;
    }
  }
  SREG = sreg;
}

void start_pulses(const uint16_t esc_ticks[4], uint16_t servo_ticks) {
  mq::build_frame(esc_ticks, servo_ticks, g_pulse_now);
  PORTB &= (uint8_t)~(kEscMask | kServoMask);
  DDRB |= kEscMask | kServoMask;  // low until the first frame; the servo stays low until a command
  TCCR1A = 0;                     // normal mode, outputs disconnected: the interrupt drives the pins
  TCCR1B = _BV(CS11);             // clk/8: 0.5 us
  TIMSK1 = 0;
  g_frame_start = TCNT1 + 1000;   // first rise in 500 us
  g_last_rise = g_frame_start - mq::kFrameTicks;
  g_last_servo_rise = g_frame_start - kServoPeriodTicks;
  OCR1A = g_frame_start - kLeadTicks;
  TIFR1 = _BV(OCF1A);
  TIMSK1 = _BV(OCIE1A);
}

// ---- state ------------------------------------------------------------------------------
uint16_t g_esc_ticks[4];  // the widths handed to the pulse train
uint16_t g_servo_ticks = 2 * 1000;       // the fold servo's width from the last command
uint16_t g_pulse_servo_ticks = 2 * 1000;  // the servo width handed to the pulse train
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
            && mpu_write(0x1A, 0x03)              // CONFIG: DLPF 44/42 Hz (4.9/4.8 ms), gyro at 1 kHz: the
                                                  // anti-aliasing filter of the 400 Hz read (PROTOCOL.md section 8)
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
    g_servo_ticks = (uint16_t)(mq::kTicksPerUs * mq::servo_pulse_us(m.actuator.fold_cdeg, kFoldCal));
    g_servo_on = true;  // no servo pulses, so no servo motion, before the first command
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
  mq::ActuatorCommand off = {{0, 0, 0, 0}, 0, false};
  mq::esc_pulses_ticks(off, true, g_esc_ticks);  // minimum from the first pulse on
  start_pulses(g_esc_ticks, g_servo_ticks);
  TCCR2A = 0;                      // Timer2: the idle alarm (idle_until_due), normal mode
  TCCR2B = _BV(CS22) | _BV(CS20);  // clk/128: 8 us
  TIMSK2 = 0;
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

// Where loop() is, written to GPIOR0 (a spare I/O register: one cycle, no effect on the pins)
// so that the emulator harness can time each part of a pass (make bench, PROTOCOL.md).
// 1 starts a pass (and its serial input); 5 is the serial input again later in the pass.
// 6 is the CPU asleep between passes (idle_until_due), which the harness leaves out of a pass.
enum LoopPhase : uint8_t { kPhaseSerial = 1, kPhasePulses = 2, kPhaseImu = 3, kPhaseReports = 4, kPhaseSerialAgain = 5,
                          kPhaseIdle = 6 };
inline void phase(LoopPhase p) { GPIOR0 = p; }

// Reads the downlink and hands the pulse train the widths it implies. Called several times a
// pass, so a command reaches the pins within about one I2C read of arriving, not one pass.
bool g_tripped = true;
void service_link(LoopPhase where) {
  phase(where);
  g_now_us = micros();
  while (Serial.available() > 0) g_rx.push((uint8_t)Serial.read(), on_message, nullptr);

  phase(kPhasePulses);
  const bool tripped = g_tripped = g_watchdog.tripped(g_now_us);
  uint16_t pulses[4];
  mq::esc_pulses_ticks(g_cmd, tripped, pulses);
  bool changed = g_servo_ticks != g_pulse_servo_ticks;
  for (uint8_t i = 0; i < 4; ++i) changed = changed || pulses[i] != g_esc_ticks[i];
  if (changed) {
    for (uint8_t i = 0; i < 4; ++i) g_esc_ticks[i] = pulses[i];
    g_pulse_servo_ticks = g_servo_ticks;
    set_pulses(g_esc_ticks, g_servo_ticks);
  }
}

// Between passes with nothing due for a while the CPU sleeps in idle mode (the timers, the
// UART and the TWI keep running; any interrupt wakes it within a few cycles) instead of spinning
// on micros(): a byte in, a pulse edge and Timer0's millis tick (every 1.024 ms) wake it, and
// Timer2 compare A wakes it kIdleLeadUs before the next report is due, which loop() then spins
// to. Timer2 is the sketch's alarm clock (normal mode, 8 us ticks; no analogWrite uses it), so
// the pulse train's Timer1 is never touched. The motor watchdog is checked as often as ever.
// (The emulated board runs such idle time at once, not cycle by cycle: sim_bridge/harness.)
const uint32_t kIdleLeadUs = 50;
const uint32_t kIdleMaxUs = 2000;  // within one wrap of Timer2 (256 ticks of 8 us)
ISR(TIMER2_COMPA_vect) {}  // the idle alarm: only wakes the CPU

void idle_until_due() {
  uint32_t next = g_next_status_us;
  if ((int32_t)(g_next_battery_us - next) < 0) next = g_next_battery_us;
  if (g_imu_ok && (int32_t)(g_next_imu_us - next) < 0) next = g_next_imu_us;
  phase(kPhaseIdle);
  cli();
  int32_t left = (int32_t)(next - micros()) - (int32_t)kIdleLeadUs;  // micros() keeps interrupts off
  if (left > (int32_t)kIdleMaxUs) left = kIdleMaxUs;
  if (left < 16 || Serial.available() > 0) {  // two ticks at least: a compare at TCNT2 itself is a wrap away
    sei();
    return;
  }
  OCR2A = (uint8_t)(TCNT2 + (uint8_t)(left / 8));  // 8 us ticks
  TIFR2 = _BV(OCF2A);
  TIMSK2 = _BV(OCIE2A);
  set_sleep_mode(SLEEP_MODE_IDLE);
  sleep_enable();
  sei();
  sleep_cpu();  // the instruction after sei runs before any interrupt: a wake-up cannot be missed
  sleep_disable();
  TIMSK2 = 0;
}

void loop() {
  wdt_reset();
  service_link(kPhaseSerial);

#ifdef MQ_TEST_HANG_AFTER_MS
  // Test builds only (tests/test_firmware.py): loop() stops once, MQ_TEST_HANG_AFTER_MS after
  // a power-on, so that the AVR watchdog must reset the board; it does not stop again after
  // the watchdog reset.
  if (!(g_reset_cause & _BV(WDRF)) && millis() > (uint32_t)MQ_TEST_HANG_AFTER_MS) {
    for (;;) {
    }
  }
#endif

  phase(kPhaseImu);
  if (g_imu_ok && due(g_next_imu_us, kImuPeriodUs)) {
    uint32_t late_us = g_now_us - (g_next_imu_us - kImuPeriodUs);
    if (late_us > kImuPeriodUs) {  // fell a whole period behind: report and re-phase
      send_error(mq::kErrLoopOverrun, late_us > 65535 ? 65535 : (uint16_t)late_us);
      g_next_imu_us = g_now_us + kImuPeriodUs;
    }
    imu_sample();
    service_link(kPhaseSerialAgain);
  }
  phase(kPhaseReports);
  if (due(g_next_battery_us, kBatteryPeriodUs)) send_battery();
  if (due(g_next_status_us, kStatusPeriodUs)) {
    send_status(g_tripped);
    if (!g_imu_ok) g_imu_ok = imu_init();
  }
  service_link(kPhaseSerialAgain);
  idle_until_due();
}
