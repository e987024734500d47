"""Missions: the file format (``schema``), its loader and the flight-envelope check.

Pure: no I/O, no clock. The ground station imports this package too, so it depends on nothing
but the standard library, numpy and PyYAML. Typical use::

    mission = load_and_validate(text, "lab.yaml", envelope)   # raises MissionRejected
"""

from .envelope import Envelope, load_and_validate, validate
from .loader import load_mission, parse_mission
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
    "load_and_validate", "load_mission", "parse_mission", "validate",
]
