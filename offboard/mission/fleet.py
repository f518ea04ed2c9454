"""Fleet files: several vehicles, each with an ordinary mission, and non-cooperative traffic.

```toml
separation_m = 3.0                  # required centre-to-centre distance between any two vehicles
[[vehicles]]
start_m = [12.0, 0.0, 0.0]          # ENU in the fleet frame, where the vehicle stands at start
mission = "a.toml"                  # a mission file, relative to this file, in the fleet frame
name = "a"                          # optional (default: the mission file's stem, made unique)
[[intruders]]                       # non-cooperative traffic, announced over ADS-B by the SITL
start_m = [0.0, 45.0, 5.0]
velocity_m_s = [0.0, -5.0, 0.0]     # a straight track
radius_m = 1.0                      # added to separation_m for this aircraft
start_at_s = 0.0                    # simulated seconds after the fleet's start
duration_s = 30.0                   # optional: how long it flies (default: until the fleet ends)
```

Loading validates everything (unknown keys, types, units, every vehicle's mission with its
coordinates moved into the vehicle's own frame) and raises `MissionError` naming the file, the
key and the fix: the mission loader's treatment (exit 2 from the command line).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offboard.errors import MissionError
from offboard.mission.fields import FieldReader
from offboard.mission.model import Mission
from offboard.mission.shift import load_shifted_mission

Vec3 = tuple[float, float, float]

TOP_KEYS = {"separation_m", "vehicles", "intruders", "name"}
VEHICLE_KEYS = {"start_m", "mission", "name"}
INTRUDER_KEYS = {"start_m", "velocity_m_s", "radius_m", "start_at_s", "duration_s", "name"}
#: at most this many vehicles (system ids 1..N, SITL instances 0..N-1)
MAX_VEHICLES = 16


@dataclass(frozen=True)
class FleetVehicle:
    """One vehicle: `name`, its start in the fleet frame (ENU, m), its mission file and the
    mission moved into its own frame (origin at `start_m`)."""

    name: str
    start_m: Vec3
    mission_path: Path
    mission: Mission


@dataclass(frozen=True)
class Intruder:
    """A non-cooperative aircraft on a straight track (fleet frame, ENU): at `start_m` at
    `start_at_s` simulated seconds after the fleet's start, then at `velocity_m_s`, for
    `duration_s` (None: until the end). `radius_m` is added to the separation for it."""

    name: str
    start_m: Vec3
    velocity_m_s: Vec3
    radius_m: float = 0.0
    start_at_s: float = 0.0
    duration_s: float | None = None

    def position_at(self, t_s: float) -> Vec3 | None:
        """Where it is at fleet time `t_s` (None before it starts or after it ends)."""
        dt = t_s - self.start_at_s
        if dt < 0.0 or (self.duration_s is not None and dt > self.duration_s):
            return None
        s, v = self.start_m, self.velocity_m_s
        return (s[0] + v[0] * dt, s[1] + v[1] * dt, s[2] + v[2] * dt)


@dataclass(frozen=True)
class Fleet:
    """A loaded fleet file."""

    name: str
    source: str
    separation_m: float
    vehicles: tuple[FleetVehicle, ...]
    intruders: tuple[Intruder, ...] = ()

    def required_m(self, a: str, b: str) -> float:
        """The required distance between two members (vehicle or intruder names)."""
        r = {i.name: i.radius_m for i in self.intruders}
        return self.separation_m + r.get(a, 0.0) + r.get(b, 0.0)


def _tables(rd: FieldReader, doc: dict[str, Any], key: str) -> list[dict[str, Any]]:
    items = doc.get(key, [])
    if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
        raise rd.error(key, f"expected an array of tables ([[{key}]])")
    return items


def loads_fleet(text: str, source: str, base_dir: Path) -> Fleet:
    """A fleet from TOML text; mission paths are relative to `base_dir`."""
    rd = FieldReader(source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(source, "", f"not valid TOML: {exc}") from None
    rd.table(doc, "", TOP_KEYS, {"separation_m", "vehicles"})
    sep = rd.number(doc["separation_m"], "separation_m", positive=True, unit="m")
    vehicles: list[FleetVehicle] = []
    names: set[str] = set()
    vt = _tables(rd, doc, "vehicles")
    if not vt:
        raise rd.error("vehicles", "give at least one [[vehicles]] table")
    if len(vt) > MAX_VEHICLES:
        raise rd.error("vehicles", f"{len(vt)} vehicles; at most {MAX_VEHICLES}")
    for i, v in enumerate(vt):
        item = f"vehicles[{i}]"
        rd.table(v, item, VEHICLE_KEYS, {"start_m", "mission"})
        start = rd.vector(v["start_m"], 3, f"{item}.start_m")
        if not isinstance(v["mission"], str) or not v["mission"]:
            raise rd.error(f"{item}.mission", "expected the path of a mission file (relative to this file)")
        path = (base_dir / v["mission"]).resolve()
        name = v.get("name", path.stem)
        if not isinstance(name, str) or not name or not name.replace("-", "").replace("_", "").isalnum():
            raise rd.error(f"{item}.name", "expected a name of letters, digits, - and _")
        base, k = name, 2
        while name in names:
            if "name" in v:
                raise rd.error(f"{item}.name", f"{name!r} is already the name of another vehicle")
            name, k = f"{base}-{k}", k + 1
        names.add(name)
        if not path.exists():
            raise rd.error(f"{item}.mission", f"no such file {path} (paths are relative to the fleet file)")
        mission = load_shifted_mission(path, (start[0], start[1], start[2]))
        vehicles.append(FleetVehicle(name, (start[0], start[1], start[2]), path, mission))
    intruders: list[Intruder] = []
    for i, t in enumerate(_tables(rd, doc, "intruders")):
        item = f"intruders[{i}]"
        rd.table(t, item, INTRUDER_KEYS, {"start_m", "velocity_m_s"})
        s = rd.vector(t["start_m"], 3, f"{item}.start_m")
        vel = rd.vector(t["velocity_m_s"], 3, f"{item}.velocity_m_s")
        if math.hypot(*vel) > 100.0:
            raise rd.error(f"{item}.velocity_m_s", "faster than 100 m/s; give m/s")
        radius = rd.number(t.get("radius_m", 0.0), f"{item}.radius_m", nonneg=True, unit="m")
        at = rd.number(t.get("start_at_s", 0.0), f"{item}.start_at_s", nonneg=True, unit="s")
        dur = (
            rd.number(t["duration_s"], f"{item}.duration_s", positive=True, unit="s")
            if "duration_s" in t
            else None
        )
        name = t.get("name", f"intruder-{i}")
        if not isinstance(name, str) or name in names:
            raise rd.error(f"{item}.name", "expected a name not used by another vehicle or intruder")
        names.add(name)
        intruders.append(Intruder(name, (s[0], s[1], s[2]), (vel[0], vel[1], vel[2]), radius, at, dur))
    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise rd.error("name", "expected a string")
    return Fleet(name, source, sep, tuple(vehicles), tuple(intruders))


def load_fleet(path: str | Path) -> Fleet:
    """A fleet file (see the module docstring)."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise MissionError(str(p), "", "no such fleet file") from None
    except OSError as exc:
        raise MissionError(str(p), "", f"cannot read it: {exc}") from None
    return loads_fleet(text, str(p), p.resolve().parent)


def is_fleet_file(path: str | Path) -> bool:
    """True for a .toml file with top-level [[vehicles]] (a fleet, not a mission)."""
    p = Path(path)
    if p.suffix != ".toml" or not p.is_file():
        return False
    try:
        doc = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False
    return isinstance(doc.get("vehicles"), list)


__all__ = ["Fleet", "FleetVehicle", "Intruder", "is_fleet_file", "load_fleet", "loads_fleet"]
