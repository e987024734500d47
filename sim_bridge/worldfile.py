"""World files (`deploy/worlds/*.toml`): the truth the simulator knows and the mission does not.

    duration_s = 18.0
    start_position_m = [0.0, 0.0, 0.23]
    [[payload]]               # an object on the floor; its mass is never in a mission
    name = "box"; position_m = [0, 0, 0]; size_m = [0.12, 0.15, 0.19]; mass_kg = 0.077
    [[wall]]                  # a wall across the passage direction with a vertical gap
    name = "wall"; gap_centre_m = [1, 0, 1]; gap_width_m = 0.43; normal_deg = 0; thickness_m = 0.05
    [mismatch]                # the real airframe is not the nominal model (sim_bridge/config.py)
    thrust_scale = 0.97; cog_offset_c_m = [0.004, -0.003, 0.0]
    [[faults]]                # failures to inject (sim_bridge/faults.py)
    kind = "mocap_dropout"; at_s = 8.0; duration_s = 1.0
    [battery]                 # the flight pack (sim_bridge/battery.py BatteryConfig)
    capacity_ah = 1.3; initial_charge = 1.0

Unknown or mistyped keys are rejected with file, line and key (companion/config_file.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from companion.config_file import ConfigError, TomlDocument, bind, parse_toml, read_text_file
from sim_bridge.config import Mismatch
from sim_bridge.battery import Battery, BatteryConfig
from sim_bridge.faults import Fault, faults_from_doc
from sim_bridge.world import PayloadSpec, World, wall_with_gap

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class PayloadEntry:
    name: str
    position_m: Vec3
    size_m: Vec3
    mass_kg: float


@dataclass(frozen=True, slots=True)
class WallEntry:
    name: str
    gap_centre_m: Vec3
    gap_width_m: float
    normal_rad: float = 0.0
    thickness_m: float = 0.05
    gap_height_m: float | None = None


@dataclass(frozen=True, slots=True)
class WorldFile:
    duration_s: float
    start_position_m: Vec3
    start_yaw_rad: float = 0.0
    payload: tuple[PayloadEntry, ...] = ()
    wall: tuple[WallEntry, ...] = ()
    mismatch: Mismatch = Mismatch()  # how the flying airframe differs from the nominal model
    faults: tuple[Fault, ...] = ()  # failures to inject, [[faults]] tables (sim_bridge/faults.py)
    battery: BatteryConfig = BatteryConfig()  # the flight pack (sim_bridge/battery.py)

    def ground_position_m(self) -> Vec3:
        """Where the vehicle waits on the floor: under its start point, or beside it (0.6 m
        back along x) when a payload stands there, so it never takes off from on top of one."""
        sx, sy, _ = self.start_position_m
        for p in self.payload:
            if math.hypot(p.position_m[0] - sx, p.position_m[1] - sy) < 0.4:
                return (sx - 0.6, sy, 0.0)
        return (sx, sy, 0.0)

    def world(self) -> World:
        obstacles = []
        for w in self.wall:
            obstacles.extend(wall_with_gap(w.name, w.gap_centre_m, w.gap_width_m, w.normal_rad, w.thickness_m,
                                           gap_height_m=w.gap_height_m))
        return World(obstacles=tuple(obstacles),
                     payloads=tuple(PayloadSpec(p.name, p.position_m, p.size_m, p.mass_kg) for p in self.payload))


#: What a world file may say at all (each a bound no real airframe or lab is near): a value
#: outside is an error with file, line and key, not a crash (inertia_scale = 0) in the plant.
MISMATCH_SCALE_RANGE = (0.1, 10.0)  # mass_scale, thrust_scale, inertia_scale, motor_tau_scale, servo_speed_scale
MAX_COG_OFFSET_M = 0.1  # |cog_offset_c_m| per axis: a CoG 10 cm off the centre is another airframe
MAX_WORLD_DURATION_S = 7 * 86400.0  # duration_s: the demo world runs for a day of real time
MAX_WORLD_EXTENT_M = 100.0  # |x|, |y|, |z| of every position in the file
MAX_WORLD_ENTRIES = 100  # [[payload]] and [[wall]] tables
MAX_PAYLOAD_MASS_KG = 10.0
MAX_PAYLOAD_SIZE_M = 10.0


def _world_problems(world: WorldFile):
    """(key, message) of every bound above that ``world`` breaks."""
    lo, hi = MISMATCH_SCALE_RANGE
    for name in ("mass_scale", "thrust_scale", "inertia_scale", "motor_tau_scale", "servo_speed_scale"):
        value = getattr(world.mismatch, name)
        if not lo <= value <= hi:
            yield f"mismatch.{name}", f"must be within {lo:g}..{hi:g} (MISMATCH_SCALE_RANGE), got {value:g}"
    if not all(abs(c) <= MAX_COG_OFFSET_M for c in world.mismatch.cog_offset_c_m):
        yield "mismatch.cog_offset_c_m", (f"each axis within ±{MAX_COG_OFFSET_M:g} m (MAX_COG_OFFSET_M), got "
                                          f"{list(world.mismatch.cog_offset_c_m)}")
    if not 0.0 < world.duration_s <= MAX_WORLD_DURATION_S:
        yield "duration_s", f"must be within (0, {MAX_WORLD_DURATION_S:g}] s (MAX_WORLD_DURATION_S), got {world.duration_s:g}"
    for table in ("payload", "wall"):
        if len(getattr(world, table)) > MAX_WORLD_ENTRIES:
            yield table, f"{len(getattr(world, table))} [[{table}]] tables; at most {MAX_WORLD_ENTRIES} (MAX_WORLD_ENTRIES)"
    points = [("start_position_m", world.start_position_m)]
    points += [("payload", p.position_m) for p in world.payload] + [("wall", w.gap_centre_m) for w in world.wall]
    for key, point in points:
        if not all(abs(c) <= MAX_WORLD_EXTENT_M for c in point):
            yield key, f"position {list(point)} is beyond ±{MAX_WORLD_EXTENT_M:g} m (MAX_WORLD_EXTENT_M)"
    for k, p in enumerate(world.payload):
        if not (0.0 < p.mass_kg <= MAX_PAYLOAD_MASS_KG and 0.0 < min(p.size_m) and max(p.size_m) <= MAX_PAYLOAD_SIZE_M):
            yield "payload", (f"payload[{k}] '{p.name}' needs a mass within (0, {MAX_PAYLOAD_MASS_KG:g}] kg "
                              f"(MAX_PAYLOAD_MASS_KG) and sizes within (0, {MAX_PAYLOAD_SIZE_M:g}] m (MAX_PAYLOAD_SIZE_M)")
    for k, w in enumerate(world.wall):
        if not (0.0 < w.gap_width_m <= MAX_WORLD_EXTENT_M and 0.0 < w.thickness_m <= MAX_WORLD_EXTENT_M
                and (w.gap_height_m is None or 0.0 < w.gap_height_m <= MAX_WORLD_EXTENT_M)):
            yield "wall", f"wall[{k}] '{w.name}': gap_width_m, gap_height_m and thickness_m must be positive"


def load_world(path: str) -> WorldFile:
    """Load a world file; errors carry file, line and key."""
    return parse_world(read_text_file(path), str(path))


def parse_world(text: str, file: str) -> WorldFile:
    """A world file's text; errors carry file, line and key."""
    doc = parse_toml(text, file)
    faults = faults_from_doc(doc, text) if "faults" in doc.data else ()
    data = {k: v for k, v in doc.data.items() if k != "faults"}
    world = replace(bind(WorldFile, data, TomlDocument(doc.file, data, doc.lines)), faults=faults)
    for key, message in _world_problems(world):
        raise doc.error(key, message)
    try:
        Battery(world.battery)
    except ValueError as exc:
        raise doc.error("battery", str(exc)) from None
    return world


__all__ = ["ConfigError", "WorldFile", "load_world", "parse_world"]
