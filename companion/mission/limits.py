"""What a mission may hold at all, whoever wrote it: sizes, counts, lengths and durations.

These bounds are not the vehicle's envelope (``envelope.py``: geofence, speeds, fold range);
they say what no mission of this vehicle can sensibly be (a flight pack lasts minutes, a lab
mission has tens of steps), so that a hostile or mistaken file, upload or MAVLink plan is
refused with a clear reason instead of being parsed for minutes or flown for 10^300 s.
The loader applies them where a value is read (with its line); ``check_limits`` applies them
to a ``Mission`` from any source (the envelope check calls it), so every way in is bounded.

Pure: no I/O.
"""

from __future__ import annotations

from .schema import Circle, Mission, MissionError

MAX_MISSION_BYTES = 128 * 1024
"""A mission file or upload: the shipped ones are a few kB (this is about 3 000 lines)."""

MAX_STEPS = 1000
"""Steps in one mission (a MAVLink plan is bounded by MAX_ITEMS of mavlink_mission.py too)."""

MAX_DURATION_S = 3600.0
"""Any one duration (hover, hold, circle period, all laps of a circle) and any at_s: an hour,
far beyond any flight pack."""

MAX_LAPS = 100.0
"""Laps of one circle step."""

MAX_NAME_CHARS = 100
"""The mission's name and the name of an object or gap."""

MAX_DESCRIPTION_CHARS = 4000
"""The mission's description."""

MAX_NAMED = 100
"""Entries of ``objects:`` and of ``gaps:``."""


def check_limits(mission: Mission) -> list[MissionError]:
    """Every way ``mission`` exceeds the limits above (empty: within them)."""
    errors: list[MissionError] = []

    def add(path: str, message: str) -> None:
        ref = mission.source.ref(path)
        errors.append(MissionError(mission.source.file, ref.line, ref.field, message))

    if len(mission.steps) > MAX_STEPS:
        add("steps", f"{len(mission.steps)} steps; at most {MAX_STEPS} (MAX_STEPS)")
    if len(mission.name) > MAX_NAME_CHARS:
        add("name", f"{len(mission.name)} characters; at most {MAX_NAME_CHARS} (MAX_NAME_CHARS)")
    if len(mission.description) > MAX_DESCRIPTION_CHARS:
        add("description", f"{len(mission.description)} characters; at most {MAX_DESCRIPTION_CHARS} "
                           "(MAX_DESCRIPTION_CHARS)")
    for section, items in (("objects", mission.objects), ("gaps", mission.gaps)):
        if len(items) > MAX_NAMED:
            add(section, f"{len(items)} entries; at most {MAX_NAMED} (MAX_NAMED)")
        for item in items:
            if len(item.name) > MAX_NAME_CHARS:
                add(section, f"a name of {len(item.name)} characters; at most {MAX_NAME_CHARS} (MAX_NAME_CHARS)")
    for k, step in enumerate(mission.steps):
        path = f"steps[{k}]"
        durations = [("at_s", step.at_s)]
        durations += [(name, getattr(step, name)) for name in ("duration_s", "hold_s", "period_s") if hasattr(step, name)]
        for name, value in durations:
            if value is not None and not value <= MAX_DURATION_S:
                add(f"{path}.{name}", f"{value:g} s is longer than {MAX_DURATION_S:g} s (MAX_DURATION_S)")
        if isinstance(step, Circle):
            if not step.laps <= MAX_LAPS:
                add(f"{path}.laps", f"{step.laps:g} laps; at most {MAX_LAPS:g} (MAX_LAPS)")
            elif not step.laps * step.period_s <= MAX_DURATION_S:
                add(f"{path}.laps", f"laps × period_s = {step.laps * step.period_s:g} s is longer than "
                                    f"{MAX_DURATION_S:g} s (MAX_DURATION_S)")
    return errors


__all__ = ["MAX_DESCRIPTION_CHARS", "MAX_DURATION_S", "MAX_LAPS", "MAX_MISSION_BYTES", "MAX_NAMED", "MAX_NAME_CHARS",
           "MAX_STEPS", "check_limits"]
