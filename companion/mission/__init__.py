"""Missions: the file format (``schema``), its loader and the flight-envelope check.

Pure: no I/O, no clock, except ``read_mission_file`` (one size-limited read). The ground station
imports this package too, so it depends on nothing but the standard library, numpy, PyYAML and
companion.config_file. ``limits`` bounds what a mission may hold at all. Typical use::

    text = read_mission_file("lab.yaml")                    # raises MissionRejected
    mission = load_and_validate(text, "lab.yaml", envelope)   # raises MissionRejected
"""

from .envelope import Envelope, load_and_validate, validate
from .limits import (
    MAX_DESCRIPTION_CHARS,
    MAX_DURATION_S,
    MAX_LAPS,
    MAX_MISSION_BYTES,
    MAX_NAME_CHARS,
    MAX_NAMED,
    MAX_STEPS,
    check_limits,
)
from .loader import load_mission, parse_mission, read_mission_file
from .schema import (
    FORMAT,
    STEP_KINDS,
    STEP_TYPES,
    VERSION,
    Circle,
    Direction,
    FoldPreset,
    Gap,
    Goto,
    Grasp,
    Hover,
    Land,
    Mission,
    MissionDefaults,
    MissionError,
    MissionObject,
    MissionRejected,
    Morph,
    Release,
    SourceMap,
    SourceRef,
    Step,
    Takeoff,
    TraverseGap,
)

__all__ = [
    "FORMAT", "STEP_KINDS", "STEP_TYPES", "VERSION",
    "Circle", "Direction", "Envelope", "FoldPreset", "Gap", "Goto", "Grasp", "Hover", "Land", "Mission",
    "MissionDefaults", "MissionError", "MissionObject", "MissionRejected", "Morph", "Release", "SourceMap",
    "SourceRef", "Step", "Takeoff", "TraverseGap",
    "MAX_DESCRIPTION_CHARS", "MAX_DURATION_S", "MAX_LAPS", "MAX_MISSION_BYTES", "MAX_NAMED", "MAX_NAME_CHARS", "MAX_STEPS",
    "check_limits", "load_and_validate", "load_mission", "parse_mission", "read_mission_file", "validate",
]
