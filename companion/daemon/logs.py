"""Flight logs that lose nothing: every MAVLink frame, and the controller's internals per tick.

Each run gets its own folder (`open_run_logs`) holding two files (deploy/LOGS.md documents them):

- ``mavlink.tlog``: the motion capture's MAVLink frames, each as ``struct.pack(">Q", time_us) +
  raw_frame``, the format MAVProxy writes and `mavlogdump.py` / `mavutil.mavlink_connection`
  read (`TlogWriter`); the MAVLink shell opens one more `TlogWriter` per ground link
  (``gcs-<link>.tlog``, every frame in and out of that link);
- ``flight.csv``: one row per control tick, header first (`FlightLogWriter`, columns in
  `FLIGHT_LOG_COLUMNS`);
- ``flight.ulg``: the same ticks in PX4's ULog format (`UlogFlightWriter`, topics in
  `ULOG_TOPICS`, encoded by companion/links/ulog.py), which pyulog, PlotJuggler and PX4 Flight
  Review open. ``[logs] formats`` chooses which of the two a run writes (default both).

Both writers keep the rows of the current flush period in memory and hand them to the OS in
one write when `flush_s` of *log time* (the times the caller passes in; a writer never reads
a clock) has passed since the last flush, when log time steps backwards, and on `close()`. So
a ``kill -9`` loses at most the last `flush_s` of log, and the file always ends on a whole
row or frame. With ``fsync=True`` every flush is also forced to the storage (survives power
loss, costs milliseconds on an SD card); `close()` always fsyncs.
"""

from __future__ import annotations

import math
import os
import struct
import time
from pathlib import Path

from companion.flight import MODES, Telemetry
from companion.links.frames import SQRT1_2
from companion.links.ulog import Topic, UlogEncoder

TLOG_NAME = "mavlink.tlog"
FLIGHT_LOG_NAME = "flight.csv"
ULOG_NAME = "flight.ulg"
LOG_FORMATS = ("csv", "ulog")

#: The flight log's columns, in file order (units and meanings: deploy/LOGS.md).
FLIGHT_LOG_COLUMNS: tuple[str, ...] = (
    "time_s", "mode", "armed", "step_index", "phase",
    "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy", "qz", "p_rad_s", "q_rad_s", "r_rad_s",
    "sp_x_m", "sp_y_m", "sp_z_m", "sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s",
    "fold_deg", "fold_cmd_deg", "mocap_age_s", "imu_age_s", "serial_age_s", "ground_link_age_s", "battery_v",
    "mass_est_kg", "fd_x_n", "fd_y_n", "fd_z_n", "td_x_nm", "td_y_nm", "td_z_nm",
    "rotor0_rad_s", "rotor1_rad_s", "rotor2_rad_s", "rotor3_rad_s",
    "thrust0_n", "thrust1_n", "thrust2_n", "thrust3_n", "saturated",
    "true_x_m", "true_y_m", "true_z_m", "true_fold_deg",
    "failsafe", "events",
)

_STAMP = struct.Struct(">Q")
_DEG = 180.0 / math.pi
_MAX_PENDING = 100_000  # entries kept in memory at most, whatever the clock does (~250 s of rows at 400 Hz)


class _LogFile:
    """An append-only file that reaches the OS in whole chunks, on a schedule in log time."""

    def __init__(self, path: str | os.PathLike, flush_s: float, fsync: bool) -> None:
        if not flush_s > 0.0:
            raise ValueError(f"flush_s must be positive, not {flush_s!r}")
        self.path = Path(path)
        self.flush_s = float(flush_s)
        self._fsync = fsync
        self._file = open(self.path, "xb")  # never overwrite a log
        self._pending: list[bytes] = []
        self._last = math.inf  # log time of the last flush (inf: none yet, so the first entry flushes)
        self._due = -math.inf
        self._closed = False

    def _append(self, time_s: float, entry) -> None:
        if self._closed:
            raise ValueError(f"{self.path} is closed")
        pending = self._pending
        pending.append(entry)
        if not self._last <= time_s < self._due or len(pending) >= _MAX_PENDING:
            self._last, self._due = time_s, time_s + self.flush_s
            self._write_pending()

    def _write_pending(self, sync: bool = False) -> None:
        if self._pending:
            self._file.write(b"".join(self._pending))
            self._pending.clear()
        self._file.flush()
        if sync or self._fsync:
            os.fsync(self._file.fileno())

    def flush(self) -> None:
        """Hand everything written so far to the OS now (and fsync it if asked to)."""
        if not self._closed:
            self._write_pending()

    def close(self) -> None:
        """Flush, fsync and close. Idempotent."""
        if not self._closed:
            try:
                self._write_pending(sync=True)
            finally:
                self._closed = True
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TlogWriter(_LogFile):
    """Every MAVLink frame, in and out, as a telemetry log (tlog).

    `write(time_s, frame)` stores the raw frame (header, payload, CRC, signature as on the
    wire) after a big-endian uint64 of `time_s` in microseconds. Pass Unix time for tools to
    show real dates (mavlogdump prints the stamps as local time); in SITL, the simulator's.
    """

    def __init__(self, path: str | os.PathLike, flush_s: float = 1.0, *, fsync: bool = False) -> None:
        super().__init__(path, flush_s, fsync)

    def write(self, time_s: float, frame: bytes) -> None:
        """Log one frame received or sent at `time_s` (seconds, ≥ 0)."""
        try:
            stamp = _STAMP.pack(int(time_s * 1e6 + 0.5))
        except struct.error:
            raise ValueError(f"a tlog time must be ≥ 0 s, not {time_s!r}") from None
        self._append(time_s, stamp + frame)


def _plain(text: str) -> str:
    """`text` safe for an unquoted CSV field: no commas, quotes or line breaks."""
    return text.replace(",", ";").replace('"', "'").replace("\n", " ").replace("\r", " ")


_F = "%#.9g"  # alternate form: always a decimal point, so readers see floats even for 0 or 35
_ROW = ("%.6f,%s,%d,%d,%s," + ",".join([_F] * 26)).encode()  # time … battery_v
_CONTROL = ("," + ",".join([_F] * 15) + ",%d").encode()  # mass_est_kg … saturated
_NO_CONTROL = b"," * 16
_TRUTH = ("," + ",".join([_F] * 4)).encode()
_NO_TRUTH = b",,,,"
_TEMPLATES = {(c, t): _ROW + (_CONTROL if c else _NO_CONTROL) + (_TRUTH if t else _NO_TRUTH) + b",%s,%s\n"
              for c in (True, False) for t in (True, False)}


class FlightLogWriter(_LogFile):
    """The controller's internals, one CSV row per tick (columns: `FLIGHT_LOG_COLUMNS`).

    Floats carry 9 significant digits (time: microseconds), booleans are 0/1, text has no
    commas. The controller's columns (mass_est_kg … saturated) are empty on ticks without a
    controller output (disarmed, idle); the truth columns are empty unless `truth` is given.
    """

    def __init__(self, path: str | os.PathLike, flush_s: float = 1.0, *, fsync: bool = False) -> None:
        super().__init__(path, flush_s, fsync)
        self._names: dict[str, bytes] = {}
        self._file.write((",".join(FLIGHT_LOG_COLUMNS) + "\n").encode())
        self._file.flush()  # a log always has its header

    def _name(self, text: str) -> bytes:
        names = self._names
        value = names.get(text)
        if value is None:
            if len(names) > 1000:
                names.clear()
            value = names[text] = _plain(text).encode()
        return value

    def write(self, telemetry: Telemetry, truth: tuple[float, float, float, float] | None = None,
              events: tuple = ()) -> None:
        """Log one tick. `truth` (simulation only): the true (x_m, y_m, z_m, fold_rad) of the centre frame;
        `events`: the tick's `companion.messages.Event`s (the `events` column: "severity: text", " | " between)."""
        t, est, c = telemetry, telemetry.estimate, telemetry.control
        names = self._names
        p, v, q, w = est.position_w_m, est.velocity_w_m_s, est.attitude_wxyz, est.rate_b_rad_s
        sp, sv = t.setpoint_w_m, t.setpoint_velocity_w_m_s
        values = (t.time_s, names.get(t.mode) or self._name(t.mode), t.armed, t.step_index,
                  names.get(t.phase) or self._name(t.phase), p[0], p[1], p[2], v[0], v[1], v[2], q[0], q[1], q[2], q[3],
                  w[0], w[1], w[2], sp[0], sp[1], sp[2], sv[0], sv[1], sv[2], t.fold_rad * _DEG,
                  t.fold_command_rad * _DEG, t.mocap_age_s, t.imu_age_s, t.serial_age_s, t.ground_link_age_s,
                  t.battery_v)
        if c is not None:
            fd, td, n, f = c.force_disturbance_w_n, c.torque_disturbance_b_nm, c.rotor_speed_rad_s, c.rotor_thrust_n
            values += (c.mass_estimate_kg, fd[0], fd[1], fd[2], td[0], td[1], td[2], n[0], n[1], n[2], n[3],
                       f[0], f[1], f[2], f[3], c.saturated)
        if truth is not None:
            values += (truth[0], truth[1], truth[2], truth[3] * _DEG)
        text = _plain(" | ".join(f"{e.severity}: {e.text}" for e in events)).encode() if events else b""
        values += (names.get(t.failsafe) or self._name(t.failsafe), text)
        self._append(t.time_s, _TEMPLATES[c is not None, truth is not None] % values)


FAILSAFE_ACTIONS = ("none", "warn", "hold", "land", "descend", "terminate")  # companion/safety.py Action, in order

#: The ULog topics (deploy/LOGS.md): ours, in the core's frames (world ENU z up, body FLU) with the
#: CSV's column names, and two of PX4's (NED/FRD, converted by companion/links/frames.py) so that
#: Flight Review and PX4 tools plot position and attitude as they do for PX4.
ULOG_TOPICS: tuple[Topic, ...] = (
    Topic.of("mq_state", "float x_m;float y_m;float z_m;float vx_m_s;float vy_m_s;float vz_m_s;float[4] q_wxyz;"
                         "float p_rad_s;float q_rad_s;float r_rad_s;float sp_x_m;float sp_y_m;float sp_z_m;"
                         "float sp_vx_m_s;float sp_vy_m_s;float sp_vz_m_s;float fold_deg;float fold_cmd_deg;"
                         "int16_t step_index;uint8_t mode;bool armed;uint8_t failsafe"),
    Topic.of("mq_links", "float mocap_age_s;float imu_age_s;float serial_age_s;float ground_link_age_s;float battery_v"),
    Topic.of("mq_control", "float mass_est_kg;float[3] fd_n;float[3] td_nm;float[4] rotor_rad_s;float[4] thrust_n;"
                           "bool saturated"),
    Topic.of("mq_truth", "float x_m;float y_m;float z_m;float fold_deg"),
    Topic.of("vehicle_local_position", "float x;float y;float z;float vx;float vy;float vz"),
    Topic.of("vehicle_attitude", "float[4] q"),
)
_MODE_INDEX = {m: i for i, m in enumerate(MODES)}
_FAILSAFE_INDEX = {a: i for i, a in enumerate(FAILSAFE_ACTIONS)}
_INF32 = 3.4e38
_F32_OVERFLOW = 2.0 ** 128 - 2.0 ** 103  # the smallest double that float32 rounds to inf
_MAX_US = 2.0 ** 64  # a timestamp past uint64 (only from a time of ~585 000 years) is written as the largest
_S = SQRT1_2  # enu_flu_to_ned_frd written out in UlogFlightWriter.write (one call less per tick)


def _f32(v: float) -> float:
    """An age or a value as a float32 can hold it (inf stays inf; a huge finite age becomes inf)."""
    return v if -_INF32 < v < _INF32 or v != v else (math.inf if v > 0 else -math.inf)


def _packable(v):
    """A value of a tick ``struct`` refused, as float32 holds it: a finite float that rounds beyond
    float32's largest (IEEE round to nearest: at or above 2¹²⁸ − 2¹⁰³) as ±inf, the rest as they are."""
    if type(v) is float and not -_F32_OVERFLOW < v < _F32_OVERFLOW and v == v:
        return math.inf if v > 0 else -math.inf
    return v


def _pack(packer: struct.Struct, values: tuple) -> bytes:
    try:
        return packer.pack(*values)
    except (struct.error, OverflowError):  # a finite float beyond float32's range: ±inf, as for an age
        return packer.pack(*map(_packable, values))


class UlogFlightWriter(_LogFile):
    """The controller's internals per tick as ULog (`ULOG_TOPICS`), with the same flush guarantee as
    the CSV: whole messages reach the OS every `flush_s` of log time, so a killed run's file ends
    on a whole message. Events become ULog logged strings (their severity as the level). The header
    and definitions go out with the first tick (ULog's start time is that tick's time).

    The four topics of every tick are packed by one precompiled struct (`DataPacker`), mq_control
    by another: 33 000 instructions a tick instead of 101 000 (4.2 µs instead of 11.6 µs of CPU on
    the development machine, hover-morph ticks). A value struct cannot pack (a finite float beyond
    float32's range, for which the per-topic packing lost the tick's row) is written as ±inf, and
    a NaN or infinite time as 0 or the largest timestamp: every tick's row is kept."""

    def __init__(self, path: str | os.PathLike, flush_s: float = 1.0, *, fsync: bool = False,
                 info: dict[str, str] | None = None) -> None:
        super().__init__(path, flush_s, fsync)
        self._enc = UlogEncoder(ULOG_TOPICS)
        self._info = {"sys_name": "morphquad", "ver_sw": "0.1.0",
                      "mq_modes": ",".join(MODES), "mq_failsafes": ",".join(FAILSAFE_ACTIONS)} | (info or {})
        self._started = False
        tick, control, truth = (self._enc.packer(names) for names in (
            ("mq_state", "mq_links", "vehicle_local_position", "vehicle_attitude"), ("mq_control",), ("mq_truth",)))
        self._tick, self._tick_headers = tick.struct, tick.headers
        self._control, self._control_header = control.struct, control.headers[0]
        self._truth, self._truth_header = truth.struct, truth.headers[0]

    def write(self, telemetry: Telemetry, truth: tuple[float, float, float, float] | None = None,
              events: tuple = ()) -> None:
        """Log one tick (the arguments of `FlightLogWriter.write`)."""
        t, est, c = telemetry, telemetry.estimate, telemetry.control
        x = t.time_s * 1e6 + 0.5
        us = int(x) if 0.0 < x < _MAX_US else (0xFFFF_FFFF_FFFF_FFFF if x >= _MAX_US else 0)
        if not self._started:
            self._started = True
            self._file.write(self._enc.start(us, self._info))
            self._file.flush()
        p, v, q, w = est.position_w_m, est.velocity_w_m_s, est.attitude_wxyz, est.rate_b_rad_s
        sp, sv = t.setpoint_w_m, t.setpoint_velocity_w_m_s
        hs, hl, hp, ha = self._tick_headers
        step = t.step_index
        # mq_state, mq_links, vehicle_local_position (NED: enu_to_ned), vehicle_attitude (enu_flu_to_ned_frd)
        values = (hs, us, p[0], p[1], p[2], v[0], v[1], v[2], q[0], q[1], q[2], q[3], w[0], w[1], w[2],
                  sp[0], sp[1], sp[2], sv[0], sv[1], sv[2], t.fold_rad * _DEG, t.fold_command_rad * _DEG,
                  -32768 if step < -32768 else 32767 if step > 32767 else step, _MODE_INDEX.get(t.mode, 255),
                  bool(t.armed), _FAILSAFE_INDEX.get(t.failsafe, 255),
                  hl, us, _f32(t.mocap_age_s), _f32(t.imu_age_s), _f32(t.serial_age_s), _f32(t.ground_link_age_s),
                  t.battery_v,
                  hp, us, p[1], p[0], -p[2], v[1], v[0], -v[2],
                  ha, us, _S * (q[0] + q[3]), _S * (q[1] + q[2]), _S * (q[1] - q[2]), _S * (q[0] - q[3]))
        try:
            data = self._tick.pack(*values)
        except (struct.error, OverflowError):
            data = _pack(self._tick, values)
        if c is not None:
            fd, td, n, f = c.force_disturbance_w_n, c.torque_disturbance_b_nm, c.rotor_speed_rad_s, c.rotor_thrust_n
            data += _pack(self._control, (self._control_header, us, c.mass_estimate_kg, fd[0], fd[1], fd[2],
                                          td[0], td[1], td[2], n[0], n[1], n[2], n[3], f[0], f[1], f[2], f[3],
                                          bool(c.saturated)))
        if truth is not None:
            data += _pack(self._truth, (self._truth_header, us, truth[0], truth[1], truth[2], truth[3] * _DEG))
        for e in events:
            data += self._enc.text(e.severity, us, e.text)
        self._append(t.time_s, data)


class FlightLogs:
    """The flight log in every format a run writes (`[logs] formats`): one `write` per tick to each."""

    def __init__(self, writers: list) -> None:
        self.writers = writers

    def write(self, telemetry: Telemetry, truth=None, events: tuple = ()) -> None:
        for w in self.writers:
            w.write(telemetry, truth, events)

    def flush(self) -> None:
        for w in self.writers:
            w.flush()

    def close(self) -> None:
        for w in self.writers:
            w.close()

    @property
    def closed(self) -> bool:
        return all(w.closed for w in self.writers)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_label(time_s: float, vehicle_id: str) -> str:
    """A run folder's name from a Unix time (UTC) and the vehicle: ``2026-12-12T10-00-00_mq1``."""
    return time.strftime("%Y-%m-%dT%H-%M-%S", time.gmtime(time_s)) + "_" + vehicle_id


def open_run_logs(directory: str | os.PathLike, now_label: str, flush_s: float = 1.0, *,
                  fsync: bool = False, formats: tuple[str, ...] = LOG_FORMATS) -> tuple[TlogWriter, FlightLogs, Path]:
    """Make a new folder ``directory/now_label`` (``-2``, ``-3``, … appended if taken) and open the logs in it:
    the tlog, and the flight log in each of `formats` ("csv": flight.csv, "ulog": flight.ulg).

    Nothing is ever overwritten: the folder is created exclusively, and so are the files.
    """
    if not now_label or now_label in (".", "..") or "/" in now_label or (os.altsep and os.altsep in now_label):
        raise ValueError(f"a run label must be a plain folder name, not {now_label!r}")
    base = Path(directory)
    base.mkdir(parents=True, exist_ok=True)
    run_dir, n = base / now_label, 1
    while True:
        try:
            run_dir.mkdir()
            break
        except FileExistsError:
            n += 1
            run_dir = base / f"{now_label}-{n}"
    unknown = [f for f in formats if f not in LOG_FORMATS]
    if unknown or not formats:
        raise ValueError(f"log formats must be some of {', '.join(LOG_FORMATS)}, got {formats!r}")
    tlog = TlogWriter(run_dir / TLOG_NAME, flush_s, fsync=fsync)
    writers: list = []
    try:
        if "csv" in formats:
            writers.append(FlightLogWriter(run_dir / FLIGHT_LOG_NAME, flush_s, fsync=fsync))
        if "ulog" in formats:
            writers.append(UlogFlightWriter(run_dir / ULOG_NAME, flush_s, fsync=fsync,
                                            info={"mq_run": now_label}))
    except BaseException:
        tlog.close()
        for w in writers:
            w.close()
        raise
    return tlog, FlightLogs(writers), run_dir
