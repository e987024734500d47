/* mqfw.c -- the morphquad Nano firmware in the loop: an ATmega328P in simavr and the parts the
 * board is wired to, driven step by step by the simulator (sim_bridge/firmware.py, ctypes).
 *
 * What the AVR is connected to (deploy/arduino/PROTOCOL.md section 6 has the board's pin map):
 * - UART0: bytes to and from the caller's queues (the simulator puts them on a pty). Bytes in
 *   enter the AVR's receiver at the line rate (simavr paces them at its byte time).
 * - TWI: an MPU-6050 register model at address 0x68 (WHO_AM_I, PWR_MGMT_1 sleep, CONFIG,
 *   SMPLRT_DIV, GYRO_CONFIG, ACCEL_CONFIG, the 14 data bytes from 0x3B, big-endian). The caller
 *   pushes the sensor's raw samples at 1 kHz; the chip's digital low-pass filter (DLPF_CFG) is a
 *   2nd-order Butterworth at the configured bandwidth followed by the pure delay that brings its
 *   total to the datasheet's (register map rev 4.2, CONFIG table: e.g. 188 Hz, 1.9 ms for the
 *   gyro). The data registers hold the filtered value of the chip's last sample instant (1 kHz
 *   with the DLPF on, 8 kHz off, divided by 1 + SMPLRT_DIV), scaled by the configured
 *   full-scale range and saturated to 16 bits.
 * - PORTB bits 0..4 (D8..D12): every pulse is captured as (pin, rise cycle, fall cycle).
 * - ADC0 (A0): a voltage in millivolts (the battery through its divider), AVCC = AREF = 5 V.
 * - GPIOR0: the sketch writes its loop phase there; each pass is timed in cycles.
 * - The AVR watchdog is simavr's: it resets the core; each boot is counted (the sketch clears
 *   MCUSR first thing after every reset).
 *
 * Time is the AVR's cycle counter at 16 MHz: mqfw_run(h, n) executes exactly until the counter
 * has advanced by n cycles (to the instruction boundary at or after it), so a run is a pure
 * function of its inputs and the cycles they arrive at.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "avr_adc.h"
#include "avr_ioport.h"
#include "avr_twi.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"

#define MQFW_HZ 16000000.0
#define RX_QUEUE 4096
#define TX_QUEUE 8192
#define PULSE_QUEUE 4096
#define IMU_HISTORY 512
#define MPU_ADDR 0x68
#define PINS 5
#define PHASES 7
#define PHASE_IDLE 6 /* the sketch asleep between passes: not part of a pass's length */

typedef struct {
  uint64_t rise_cycle, fall_cycle;
  int32_t pin; /* PORTB bit: 0..3 ESC outputs, 4 the fold servo */
  int32_t reserved;
} mqfw_pulse_t;

typedef struct {
  uint64_t boots;            /* starts of the firmware (power-on and every reset) */
  uint64_t passes;           /* loop() passes completed */
  uint64_t max_pass_cycles;  /* the longest pass */
  uint64_t max_pass_at_cycle;
  uint64_t max_pass_phase_cycles[PHASES]; /* that pass by phase: [1] serial, [2] pulses, [3] IMU, [4] reports, [5] serial again, [6] idle (not counted) */
  uint64_t rx_bytes_in, tx_bytes_out, rx_queue_dropped, tx_queue_dropped, pulses_dropped;
  uint64_t imu_reads;         /* 14-byte data reads served */
} mqfw_stats_t;

typedef struct {
  double time_s;
  double accel[3], gyro[3];
} imu_sample_t;

typedef struct mqfw {
  avr_t *avr;
  /* UART */
  uint8_t rx[RX_QUEUE];
  int rx_head, rx_len;
  int xoff;
  uint8_t tx[TX_QUEUE];
  int tx_len;
  /* pins */
  int level[PINS];
  uint64_t rise[PINS];
  mqfw_pulse_t pulses[PULSE_QUEUE];
  int n_pulses;
  /* MPU-6050 */
  uint8_t reg[128];
  uint8_t pointer;
  int selected, index, write_first;
  imu_sample_t imu[IMU_HISTORY]; /* the filtered samples, newest last */
  int imu_next, imu_count;
  int dlpf;                      /* the configuration the filter state below is for */
  double ca[5], cg[5];           /* filter coefficients, accel and gyro */
  double x1[6], x2[6], y1[6], y2[6];
  /* loop timing */
  uint8_t phase;
  uint64_t phase_start, pass_start;
  uint64_t pass_phase[PHASES];
  int in_pass;
  mqfw_stats_t stats;
  avr_irq_t *twi_irq;
  struct pin_ctx { struct mqfw *h; int pin; } pin_ctx[PINS];
} mqfw_t;

/* ---- UART ---------------------------------------------------------------------------------- */

static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  mqfw_t *h = (mqfw_t *)param;
  if (h->tx_len < TX_QUEUE) {
    h->tx[h->tx_len++] = (uint8_t)value;
    h->stats.tx_bytes_out++;
  } else {
    h->stats.tx_queue_dropped++;
  }
}

static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value;
  ((mqfw_t *)param)->xoff = 0;
}

static void uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  ((mqfw_t *)param)->xoff = value ? 1 : 0;
}

static void uart_feed(mqfw_t *h) {
  avr_irq_t *in = avr_io_getirq(h->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  /* A few bytes at a time: simavr delivers them to the receiver one byte time apart. */
  int budget = 8;
  while (h->rx_len > 0 && !h->xoff && budget-- > 0) {
    uint8_t b = h->rx[h->rx_head];
    h->rx_head = (h->rx_head + 1) % RX_QUEUE;
    h->rx_len--;
    avr_raise_irq(in, b);
    h->stats.rx_bytes_in++;
  }
}

/* ---- MPU-6050 --------------------------------------------------------------------------- */

/* The DLPF (register map rev 4.2, CONFIG): DLPF_CFG 0..7, bandwidth in Hz and delay in ms. */
static const double kAccelBandHz[8] = {260, 184, 94, 44, 21, 10, 5, 260};
static const double kAccelDelayMs[8] = {0.0, 2.0, 3.0, 4.9, 8.5, 13.8, 19.0, 0.0};
static const double kGyroBandHz[8] = {256, 188, 98, 42, 20, 10, 5, 2100};
static const double kGyroDelayMs[8] = {0.98, 1.9, 2.8, 4.8, 8.3, 13.4, 18.6, 0.17};
#define PUSH_HZ 1000.0 /* mqfw_imu_push's rate: the simulator's sensor samples */

/* 2nd-order Butterworth low-pass at fc for samples at PUSH_HZ (bilinear transform). */
static void butterworth(double fc, double c[5]) {
  if (fc > 0.45 * PUSH_HZ) fc = 0.45 * PUSH_HZ;
  double k = tan(M_PI * fc / PUSH_HZ), q = M_SQRT2, n = 1.0 / (1.0 + q * k + k * k);
  c[0] = k * k * n;                 /* b0 */
  c[1] = 2.0 * c[0];                /* b1 */
  c[2] = c[0];                      /* b2 */
  c[3] = 2.0 * (k * k - 1.0) * n;   /* a1 */
  c[4] = (1.0 - q * k + k * k) * n; /* a2 */
}

/* The pure delay to add after the filter: the datasheet's total less the filter's own (its
 * group delay at low frequency, sqrt(2) / (2 pi fc)), never negative. */
static double extra_delay_s(double total_ms, double fc) {
  if (fc > 0.45 * PUSH_HZ) fc = 0.45 * PUSH_HZ;
  double own = M_SQRT2 / (2.0 * M_PI * fc);
  double extra = total_ms / 1000.0 - own;
  return extra > 0.0 ? extra : 0.0;
}

static const imu_sample_t *imu_at(const mqfw_t *h, double t_s) {
  /* the newest sample taken at or before t_s (the oldest kept if none) */
  const imu_sample_t *best = NULL;
  for (int k = 1; k <= h->imu_count; ++k) {
    const imu_sample_t *s = &h->imu[(h->imu_next - k + IMU_HISTORY) % IMU_HISTORY];
    best = s;
    if (s->time_s <= t_s + 1e-12) return s;
  }
  return best;
}

static void put16(uint8_t *p, double v) {
  long r = lround(v);
  if (r > 32767) r = 32767;
  if (r < -32768) r = -32768;
  uint16_t u = (uint16_t)(int16_t)r;
  p[0] = (uint8_t)(u >> 8);
  p[1] = (uint8_t)(u & 0xFF);
}

/* Fills the data registers with the sample of the chip's latest sample instant. */
static void mpu_latch(mqfw_t *h) {
  uint8_t *r = h->reg;
  if (r[0x6B] & 0x40) return; /* asleep: the registers keep their reset value */
  int dlpf = r[0x1A] & 7;
  double gyro_rate = (dlpf == 0 || dlpf == 7) ? 8000.0 : 1000.0;
  double rate = gyro_rate / (1.0 + r[0x19]);
  double now_s = (double)h->avr->cycle / MQFW_HZ;
  double instant = floor(now_s * rate) / rate;
  double accel_lsb_per_g = 16384.0 / (double)(1 << ((r[0x1C] >> 3) & 3));
  double gyro_lsb_per_dps = 131.0 / (double)(1 << ((r[0x1B] >> 3) & 3));
  const imu_sample_t *a = imu_at(h, instant - extra_delay_s(kAccelDelayMs[dlpf], kAccelBandHz[dlpf]));
  const imu_sample_t *g = imu_at(h, instant - extra_delay_s(kGyroDelayMs[dlpf], kGyroBandHz[dlpf]));
  for (int i = 0; i < 3; ++i) {
    put16(r + 0x3B + 2 * i, a ? a->accel[i] / 9.80665 * accel_lsb_per_g : (i == 2 ? accel_lsb_per_g : 0.0));
    put16(r + 0x43 + 2 * i, g ? g->gyro[i] * (180.0 / M_PI) * gyro_lsb_per_dps : 0.0);
  }
  put16(r + 0x41, (25.0 - 36.53) * 340.0); /* 25 degC */
}

static void mpu_reset(mqfw_t *h) {
  memset(h->reg, 0, sizeof h->reg);
  h->reg[0x6B] = 0x40; /* PWR_MGMT_1: sleep */
  h->reg[0x75] = 0x68; /* WHO_AM_I */
  h->pointer = 0;
}

static void twi_reply(mqfw_t *h, uint8_t msg, uint8_t data) {
  avr_raise_irq(h->twi_irq + TWI_IRQ_INPUT, avr_twi_irq_msg(msg, (uint8_t)h->selected, data));
}

static void twi_in(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  mqfw_t *h = (mqfw_t *)param;
  avr_twi_msg_irq_t v;
  v.u.v = value;
  if (v.u.twi.msg & TWI_COND_STOP) h->selected = 0;
  if (v.u.twi.msg & TWI_COND_START) {
    h->selected = 0;
    if ((v.u.twi.addr >> 1) == MPU_ADDR) {
      h->selected = v.u.twi.addr;
      h->write_first = 1;
      if (v.u.twi.addr & 1) { /* a read starts: the chip's shadow registers are latched */
        mpu_latch(h);
        if (h->pointer == 0x3B) h->stats.imu_reads++;
      }
      twi_reply(h, TWI_COND_ACK, 1);
    }
  }
  if (!h->selected) return;
  if (v.u.twi.msg & TWI_COND_WRITE) {
    twi_reply(h, TWI_COND_ACK, 1);
    if (h->write_first) {
      h->pointer = v.u.twi.data & 0x7F;
      h->write_first = 0;
    } else {
      uint8_t p = h->pointer;
      if (p == 0x6B && (v.u.twi.data & 0x80)) mpu_reset(h); /* DEVICE_RESET */
      else if (p != 0x75 && (p < 0x3B || p > 0x48)) h->reg[p] = v.u.twi.data;
      h->pointer = (uint8_t)((p + 1) & 0x7F);
    }
  }
  if (v.u.twi.msg & TWI_COND_READ) {
    uint8_t data = h->reg[h->pointer];
    h->pointer = (uint8_t)((h->pointer + 1) & 0x7F);
    twi_reply(h, TWI_COND_READ, data);
  }
}

/* ---- pins, phases, boots ---------------------------------------------------------------- */

static void pin_changed(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  mqfw_t *h = ((struct pin_ctx *)param)->h;
  int pin = ((struct pin_ctx *)param)->pin;
  int level = value ? 1 : 0;
  if (level == h->level[pin]) return;
  h->level[pin] = level;
  if (level) {
    h->rise[pin] = h->avr->cycle;
  } else if (h->rise[pin]) {
    if (h->n_pulses < PULSE_QUEUE) {
      mqfw_pulse_t *p = &h->pulses[h->n_pulses++];
      p->rise_cycle = h->rise[pin];
      p->fall_cycle = h->avr->cycle;
      p->pin = pin;
      p->reserved = 0;
    } else {
      h->stats.pulses_dropped++;
    }
  }
}

static void gpior0_write(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
  mqfw_t *h = (mqfw_t *)param;
  avr->data[addr] = v;
  uint64_t now = avr->cycle;
  if (h->phase < PHASES) h->pass_phase[h->phase] += now - h->phase_start;
  if (v == 1) { /* a pass begins: the previous one ended */
    if (h->in_pass) {
      uint64_t len = now - h->pass_start - h->pass_phase[PHASE_IDLE];
      h->stats.passes++;
      if (len > h->stats.max_pass_cycles) {
        h->stats.max_pass_cycles = len;
        h->stats.max_pass_at_cycle = h->pass_start;
        memcpy(h->stats.max_pass_phase_cycles, h->pass_phase, sizeof h->pass_phase);
      }
    }
    memset(h->pass_phase, 0, sizeof h->pass_phase);
    h->pass_start = now;
    h->in_pass = 1;
  }
  h->phase = v < PHASES ? v : 0;
  h->phase_start = now;
}

static void mcusr_write(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
  mqfw_t *h = (mqfw_t *)param;
  /* The sketch clears MCUSR once per boot; a watchdog reset keeps WDRF set until then. */
  avr->data[addr] = v;
  if (v == 0) {
    h->stats.boots++;
    h->in_pass = 0;
    for (int i = 0; i < PINS; ++i) { /* the pins floated during the reset: no pulse spans it */
      h->level[i] = 0;
      h->rise[i] = 0;
    }
    mpu_reset(h); /* not true of a real board (the chip keeps power), but the sketch re-configures it */
  }
}

/* ---- API (sim_bridge/firmware.py) ------------------------------------------------------- */

/* simavr's messages: errors to stderr, the rest (ELF loading notes, traces) dropped, so that the
 * simulator's stdout stays its own. */
static void quiet_logger(avr_t *avr, const int level, const char *format, va_list ap) {
  (void)avr;
  if (level <= LOG_ERROR) vfprintf(stderr, format, ap);
}

/* The sketch sleeps between passes. simavr then skips to its next timer event, and in its raw
 * mode it would also usleep() to keep the sleep in real time: the caller keeps time here. */
static void no_sleep(avr_t *avr, avr_cycle_count_t how_long) {
  (void)avr;
  (void)how_long;
}

/* A timer at the end of a run: a sleeping AVR skips no further than that (it does not wake). */
static avr_cycle_count_t run_end(avr_t *avr, avr_cycle_count_t when, void *param) {
  (void)avr;
  (void)when;
  (void)param;
  return 0;
}

mqfw_t *mqfw_open(const char *elf_path, char *err, int err_len) {
  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  avr_global_logger_set(quiet_logger);
  if (elf_read_firmware(elf_path, &fw) != 0) {
    snprintf(err, (size_t)err_len, "cannot read the firmware ELF %s", elf_path);
    return NULL;
  }
  avr_t *avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) {
    snprintf(err, (size_t)err_len, "simavr has no atmega328p core");
    return NULL;
  }
  avr_init(avr);
  avr->frequency = (uint32_t)MQFW_HZ;
  avr->log = 0;  /* quiet: the caller reports */
  avr_load_firmware(avr, &fw);
  avr->frequency = (uint32_t)MQFW_HZ;
  avr->vcc = avr->avcc = avr->aref = 5000;

  mqfw_t *h = (mqfw_t *)calloc(1, sizeof *h);
  h->avr = avr;
  mpu_reset(h);

  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(uint32_t)AVR_UART_FLAG_STDIO;
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out, h);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon, h);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff, h);

  static const char *twi_names[2] = {"8>mpu6050.out", "32<mpu6050.in"};
  h->twi_irq = avr_alloc_irq(&avr->irq_pool, 0, 2, twi_names);
  avr_irq_register_notify(h->twi_irq + TWI_IRQ_OUTPUT, twi_in, h);
  avr_connect_irq(h->twi_irq + TWI_IRQ_INPUT, avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT));
  avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT), h->twi_irq + TWI_IRQ_OUTPUT);

  for (int i = 0; i < PINS; ++i) {
    h->pin_ctx[i].h = h;
    h->pin_ctx[i].pin = i;
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), i), pin_changed, &h->pin_ctx[i]);
  }
  avr->sleep = no_sleep;
  avr_register_io_write(avr, 0x3E, gpior0_write, h); /* GPIOR0 (I/O 0x1E) */
  avr_register_io_write(avr, 0x54, mcusr_write, h);  /* MCUSR (I/O 0x34) */
  return h;
}

void mqfw_close(mqfw_t *h) {
  if (!h) return;
  avr_terminate(h->avr);
  free(h->avr);
  free(h);
}

uint64_t mqfw_cycle(const mqfw_t *h) { return h->avr->cycle; }

/* Runs the AVR until its cycle counter reaches `until_cycle`; returns simavr's state (1 running). */
int mqfw_run_until(mqfw_t *h, uint64_t until_cycle) {
  int state = h->avr->state;
  if (until_cycle > h->avr->cycle) avr_cycle_timer_register(h->avr, until_cycle - h->avr->cycle, run_end, h);
  while (h->avr->cycle < until_cycle) {
    if (h->rx_len && !h->xoff) uart_feed(h);
    state = avr_run(h->avr);
    if (state == cpu_Done || state == cpu_Crashed) break;
  }
  avr_cycle_timer_cancel(h->avr, run_end, h);
  return state;
}

int mqfw_uart_write(mqfw_t *h, const uint8_t *data, int n) {
  int taken = 0;
  for (; taken < n; ++taken) {
    if (h->rx_len >= RX_QUEUE) {
      h->stats.rx_queue_dropped += (uint64_t)(n - taken);
      break;
    }
    h->rx[(h->rx_head + h->rx_len) % RX_QUEUE] = data[taken];
    h->rx_len++;
  }
  return taken;
}

int mqfw_uart_pending(const mqfw_t *h) { return h->rx_len; }

int mqfw_uart_read(mqfw_t *h, uint8_t *out, int max) {
  int n = h->tx_len < max ? h->tx_len : max;
  memcpy(out, h->tx, (size_t)n);
  memmove(h->tx, h->tx + n, (size_t)(h->tx_len - n));
  h->tx_len -= n;
  return n;
}

/* One raw sample of the sensor (the simulator's, at PUSH_HZ), through the chip's DLPF. */
void mqfw_imu_push(mqfw_t *h, double time_s, const double *accel_b_m_s2, const double *gyro_b_rad_s) {
  int dlpf = h->reg[0x1A] & 7;
  if (dlpf != h->dlpf || h->imu_count == 0) { /* a new configuration: restart the filter here */
    h->dlpf = dlpf;
    butterworth(kAccelBandHz[dlpf], h->ca);
    butterworth(kGyroBandHz[dlpf], h->cg);
    for (int i = 0; i < 6; ++i) {
      double x = i < 3 ? accel_b_m_s2[i] : gyro_b_rad_s[i - 3];
      h->x1[i] = h->x2[i] = h->y1[i] = h->y2[i] = x;
    }
  }
  imu_sample_t *s = &h->imu[h->imu_next];
  s->time_s = time_s;
  for (int i = 0; i < 6; ++i) {
    const double *c = i < 3 ? h->ca : h->cg;
    double x = i < 3 ? accel_b_m_s2[i] : gyro_b_rad_s[i - 3];
    double y = c[0] * x + c[1] * h->x1[i] + c[2] * h->x2[i] - c[3] * h->y1[i] - c[4] * h->y2[i];
    h->x2[i] = h->x1[i];
    h->x1[i] = x;
    h->y2[i] = h->y1[i];
    h->y1[i] = y;
    if (i < 3) s->accel[i] = y; else s->gyro[i - 3] = y;
  }
  h->imu_next = (h->imu_next + 1) % IMU_HISTORY;
  if (h->imu_count < IMU_HISTORY) h->imu_count++;
}

void mqfw_set_adc_mv(mqfw_t *h, int channel, uint32_t millivolts) {
  avr_raise_irq(avr_io_getirq(h->avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + channel), millivolts);
}

int mqfw_pulses(mqfw_t *h, mqfw_pulse_t *out, int max) {
  int n = h->n_pulses < max ? h->n_pulses : max;
  memcpy(out, h->pulses, (size_t)n * sizeof *out);
  memmove(h->pulses, h->pulses + n, (size_t)(h->n_pulses - n) * sizeof *out);
  h->n_pulses -= n;
  return n;
}

void mqfw_stats(const mqfw_t *h, mqfw_stats_t *out) { *out = h->stats; }

int mqfw_pin_level(const mqfw_t *h, int pin) { return (pin >= 0 && pin < PINS) ? h->level[pin] : -1; }
