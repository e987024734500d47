"""The ground side off the loop thread (companion/daemon/ground.py), with real threads.

What must hold: a request from the ground thread runs on the loop thread between ticks and its
answer comes back; no more than the per-tick budget runs in one tick; a request the loop never
took is withdrawn and never runs later; every tick's row reaches the flight log in order, events
are never lost when ticks are merged, and a ground thread that falls behind loses the oldest rows,
counted, without ever blocking the loop. The FlightCore behind the proxy is the real one.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import pytest

from companion import commands as cmds
from companion.daemon.ground import QUEUE_TICKS, CoreGate, CoreProxy, GroundWorker, LoopNotAnswering
from companion.flight import FlightCore
from companion.messages import Event
from companion.mission import load_mission
from companion.params import shipped_settings


class Loop(threading.Thread):
    """A stand-in for the daemon's loop thread: serves the gate every `period_s` for `ticks` ticks."""

    def __init__(self, gate: CoreGate, ticks: int, period_s: float = 0.0025) -> None:
        super().__init__(daemon=True)
        self.gate, self.ticks, self.period_s = gate, ticks, period_s
        self.ready = threading.Event()

    def run(self) -> None:
        self.gate.loop_thread = threading.get_ident()
        self.ready.set()
        for k in range(self.ticks):
            self.gate.run_pending(k * self.period_s)
            time.sleep(self.period_s)


def core() -> FlightCore:
    s = shipped_settings()
    return FlightCore(s.vehicle, s.gains, s.flight)


def test_a_call_runs_on_the_loop_thread_and_answers() -> None:
    gate = CoreGate()
    loop = Loop(gate, 2000)
    loop.start()
    loop.ready.wait(5)
    where = gate.call(lambda now: (threading.get_ident(), now))
    assert where[0] == loop.ident and where[1] >= 0.0
    with pytest.raises(ZeroDivisionError):  # an exception comes back to the caller
        gate.call(lambda now: 1 / 0)


def test_no_more_than_the_budget_runs_in_one_tick() -> None:
    gate = CoreGate(max_per_tick=3)
    ran: list[float] = []
    callers = [threading.Thread(target=lambda: gate.call(lambda now: ran.append(now), timeout_s=10.0)) for _ in range(10)]
    gate.loop_thread = -1  # nobody may run them in place
    for c in callers:
        c.start()
    time.sleep(0.2)  # all ten queued
    for tick in range(4):
        gate.run_pending(float(tick))
    for c in callers:
        c.join(5)
    assert sorted(ran) == [0.0] * 3 + [1.0] * 3 + [2.0] * 3 + [3.0]
    assert gate.deferred == 3


def test_a_request_the_loop_never_took_is_withdrawn_and_never_runs() -> None:
    gate = CoreGate()
    gate.loop_thread = -1  # a stalled loop
    ran = []
    with pytest.raises(LoopNotAnswering, match="did not answer within 0.05 s"):
        gate.call(lambda now: ran.append(now), timeout_s=0.05)
    gate.run_pending(1.0)  # the loop comes back
    assert ran == [] and gate.withdrawn == 1


def test_the_proxy_refuses_with_a_reason_when_the_loop_is_stalled() -> None:
    gate = CoreGate()
    gate.loop_thread = -1  # a stalled loop
    flight = core()
    result = CoreProxy(flight, gate, timeout_s=0.05).command(0.0, cmds.Arm())
    assert not result.accepted and "did not answer" in result.reasons[0]
    assert flight.mode == "disarmed"


OUTSIDE = "format: morphquad-mission\nversion: 1\nname: out\nsteps:\n  - {kind: goto, position_m: [50.0, 0.0, 1.0]}\n"


def test_a_mission_is_checked_off_the_loop_and_the_core_trusts_only_its_own_envelope() -> None:
    flight = core()
    mission = load_mission(OUTSIDE)
    # Through the proxy (the ground thread): the check fails there, the core refuses with every reason.
    result = CoreProxy(flight, CoreGate()).command(0.0, cmds.StartMission(mission, "m1"))
    assert not result.accepted and len(result.reasons) >= 1 and "arm first" not in result.reasons[0], result
    # The core skips its own check only for a mission checked against the envelope it flies now.
    trusted = flight.command(0.0, cmds.StartMission(mission, "m2", flight.envelope))
    stale = flight.command(0.0, cmds.StartMission(mission, "m3", object()))
    assert trusted.reasons == ("disarmed: arm first",)  # past the envelope check: it was trusted
    assert stale.reasons != trusted.reasons and "arm first" not in stale.reasons[0]


@dataclass
class Out:
    telemetry: int
    events: tuple


def test_every_row_is_written_in_order_and_no_event_is_lost() -> None:
    rows, serviced = [], []
    worker = GroundWorker(lambda t, ev: rows.append(t), lambda now, out: serviced.append((now, out.events)),
                          log=lambda text: None, inline=False)
    worker.start()
    for k in range(2000):
        worker.publish(k * 0.0025, Out(k, (Event(k * 0.0025, "info", f"e{k}"),) if k % 7 == 0 else ()))
        if k % 50 == 0:
            time.sleep(0.002)
    worker.stop()
    assert rows == list(range(2000))
    texts = [e.text for _, events in serviced for e in events]
    assert texts == [f"e{k}" for k in range(0, 2000, 7)]
    assert worker.stats.dropped_rows == 0 and worker.stats.rows == 2000


def test_a_ground_thread_that_falls_behind_loses_the_oldest_rows_counted_and_never_blocks_the_loop() -> None:
    release = threading.Event()
    rows = []

    def slow(t, events):
        release.wait(10)
        rows.append(t)

    worker = GroundWorker(slow, lambda now, out: None, log=lambda text: None, inline=False)
    worker.start()
    worker.publish(0.0, Out(-1, ()))  # the ground thread takes this one and hangs in it
    time.sleep(0.1)
    start = time.perf_counter()
    for k in range(QUEUE_TICKS + 500):
        worker.publish(k * 0.0025, Out(k, ()))
    publish_s = time.perf_counter() - start
    release.set()
    worker.stop()
    assert worker.stats.dropped_rows == 500
    assert rows == [-1] + list(range(500, QUEUE_TICKS + 500))
    assert publish_s < 1.0  # 1300 hand-overs while the ground thread hung: none waited for it


def test_the_mocap_tlog_is_written_on_the_ground_thread_every_frame_in_order_and_a_backlog_is_counted() -> None:
    """The loop hands each mocap datagram over (`frame`) instead of writing the tlog itself: a
    file write, its flush once a second (an fsync if configured) is I/O the loop must not wait for."""
    frames, rows = [], []
    release = threading.Event()

    def write_frame(t, data):
        release.wait(10)
        frames.append((t, data, threading.get_ident()))

    worker = GroundWorker(lambda t, ev: rows.append(t), lambda now, out: None, log=lambda text: None,
                          inline=False, write_frame=write_frame)
    worker.start()
    for k in range(300):
        worker.frame(k * 0.01, bytes([k % 256]))
        worker.publish(k * 0.01, Out(k, ()))
    release.set()
    worker.stop()
    assert [(t, d) for t, d, _ in frames] == [(k * 0.01, bytes([k % 256])) for k in range(300)]
    writers = {ident for *_, ident in frames}
    assert len(writers) == 1 and threading.get_ident() not in writers  # the ground thread, not the loop's
    assert rows == list(range(300)) and worker.stats.dropped_frames == 0
    # A ground thread stuck in a write: the loop's hand-overs never wait, the excess is counted.
    release.clear()
    worker = GroundWorker(lambda t, ev: None, lambda now, out: None, log=lambda text: None, inline=False,
                          write_frame=write_frame)
    worker.start()
    worker.frame(0.0, b"x")
    worker.publish(0.0, Out(0, ()))
    time.sleep(0.1)
    for k in range(QUEUE_TICKS * 4 + 100):
        worker.frame(k * 0.001, b"y")
    release.set()
    worker.stop()
    assert worker.stats.dropped_frames == 100


def test_inline_mode_works_in_place_on_the_calling_thread() -> None:
    seen = []
    worker = GroundWorker(lambda t, ev: seen.append(("row", t, threading.get_ident())),
                          lambda now, out: seen.append(("service", out.telemetry, threading.get_ident())),
                          log=lambda text: None, inline=True)
    worker.start()
    worker.publish(0.0, Out(1, ()))
    me = threading.get_ident()
    assert seen == [("row", 1, me), ("service", 1, me)]
