"""The preflight checklist: what the vehicle checks before arming, and what the ground station sees.

Pure: ``checklist(view, now_s)`` turns a ``VehicleView`` (fleet.py) into rows, green or red, and
says whether the panel's Arm button is enabled. The vehicle's own rows come from its ``arming``
messages (zenoh_contract ``ArmingStatus``), with its reasons word for word; the panel adds what
only the ground sees: whether those checks are fresh, and the Zenoh link's health. The input ages,
battery, fold and position from the telemetry annotate the vehicle's rows. The Arm button is
enabled only when every row is green and the vehicle is disarmed; the vehicle still decides.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass

import companion.links.zenoh_contract as zc

LINK_STALE_S = 1.0  # telemetry older than this (wall clock): the Zenoh link is not healthy
ARMING_STALE_S = 2.0  # arming checks this far behind the telemetry (8 missed at 4 Hz) are not the vehicle's word any more
GREEN, RED = "#1a7f37", "#cf222e"


@dataclass(frozen=True, slots=True)
class CheckRow:
    """One line of the checklist: ``name``, pass or fail, and what to show (a reason when red)."""

    name: str
    ok: bool
    detail: str
    source: str  # "vehicle": one of its arming checks; "ground": seen by this station


@dataclass(frozen=True, slots=True)
class Checklist:
    rows: tuple[CheckRow, ...]
    arm_enabled: bool
    summary: str

    @property
    def failing(self) -> tuple[CheckRow, ...]:
        return tuple(r for r in self.rows if not r.ok)


def fmt_age(age_s: float) -> str:
    if not math.isfinite(age_s):
        return "never"
    return f"{age_s * 1000:.0f} ms" if age_s < 1.0 else f"{age_s:.1f} s"


def _annotation(name: str, t: zc.Telemetry | None) -> str:
    """What the telemetry says about a vehicle check (shown when the check passes)."""
    if t is None:
        return ""
    if name.startswith("mocap fresh"):
        return f"newest pose {fmt_age(t.mocap_age_s)} old"
    if name.startswith("IMU"):
        return f"newest sample {fmt_age(t.imu_age_s)} old"
    if name.startswith("serial"):
        return f"newest frame {fmt_age(t.serial_age_s)} old"
    if name == "battery":
        if math.isnan(t.battery_v):
            return "voltage unknown"
        left = "" if math.isnan(t.battery_remaining) else f" ({t.battery_remaining * 100:.0f} %)"
        return f"{t.battery_v:.2f} V{left}"
    if name.startswith("fold"):
        return f"fold {math.degrees(t.fold_rad):.0f}° (command {math.degrees(t.fold_command_rad):.0f}°)"
    if name.startswith("inside the geofence"):
        p = t.position_w_m
        return f"at ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m"
    return ""


def checklist(view, now_s: float) -> Checklist:
    """The rows for ``view`` (a fleet ``VehicleView`` or None) at monotonic time ``now_s``."""
    if view is None:
        return Checklist((CheckRow("vehicle", False, "no vehicle selected", "ground"),), False, "no vehicle")
    t = view.telemetry
    rows: list[CheckRow] = []
    link_age = max(0.0, now_s - view.seen_s) if t is not None else math.inf
    if t is None:
        rows.append(CheckRow("Zenoh link", False, "no telemetry from the vehicle yet", "ground"))
    else:
        rows.append(CheckRow("Zenoh link", link_age <= LINK_STALE_S,
                             f"newest telemetry {fmt_age(link_age)} old ({view.telemetry_count} samples)", "ground"))
        ground = t.ground_link_age_s
        rows.append(CheckRow("vehicle hears a ground station", math.isfinite(ground) and ground <= 2.0,
                             f"newest ground message {fmt_age(ground)} old (by the vehicle)", "ground"))
    arming = view.arming
    arming_age = max(0.0, now_s - view.arming_seen_s)
    if arming is None:
        rows.append(CheckRow("arming checks", False, "the vehicle has published no arming checks yet "
                             "(software without the arming key: its reasons come only with a refused arm)", "ground"))
    else:
        # Stale on the vehicle's clock (a simulator may run slower than the wall), or heard nothing for long.
        behind = t.time_s - arming.time_s if t is not None else 0.0
        fresh = behind <= ARMING_STALE_S and arming_age <= 5.0 * ARMING_STALE_S
        rows.append(CheckRow("arming checks", fresh, f"from the vehicle {fmt_age(max(0.0, behind))} before its newest "
                             f"telemetry (heard {fmt_age(arming_age)} ago)", "ground"))
        for name, reason in zip(arming.check_names, arming.check_reasons):
            rows.append(CheckRow(name, not reason, reason or _annotation(name, t), "vehicle"))
    armed = t is not None and t.armed
    all_green = all(r.ok for r in rows if r.name != "vehicle hears a ground station")
    enabled = all_green and not armed and arming is not None and bool(arming.ready)
    if armed:
        summary = f"armed (mode {t.mode})"
    elif enabled:
        summary = "ready to arm"
    else:
        summary = f"not ready: {sum(1 for r in rows if not r.ok)} check(s) red"
    return Checklist(tuple(rows), enabled, summary)


def checklist_html(c: Checklist, vehicle_id: str) -> str:
    """The checklist as HTML: one line per check, a green or red dot and text (text escaped)."""
    lines = [f'<div data-checklist="{html.escape(vehicle_id)}" style="font-size:0.85em;line-height:1.45;padding:0 0.75em">',
             f'<div style="font-weight:600;margin-bottom:2px">{html.escape(vehicle_id)}: {html.escape(c.summary)}</div>']
    for r in c.rows:
        colour = GREEN if r.ok else RED
        mark = "●" if r.ok else "✖"
        detail = f" — {html.escape(r.detail)}" if r.detail else ""
        lines.append(f'<div data-check="{html.escape(r.name)}" data-ok="{int(r.ok)}" style="color:{colour}">'
                     f'{mark} <b>{html.escape(r.name)}</b>{detail}</div>')
    lines.append("</div>")
    return "".join(lines)
