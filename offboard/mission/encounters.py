"""Random encounters: a fleet drawn from a seed, for campaigns (`offboard campaign encounters`).

Per seed (numpy's PCG64 seeded with it): 2 to 4 vehicles; each starts on a circle of radius
12-20 m about the origin at a random bearing (at least 6 m from every other start) and flies at
1-3 m/s, 5 m up, to a goal across the circle: its start's antipode turned by up to +-40 deg, so
that the straight lines cross near the centre (a conflict by construction, which the same
fleet flown with `--no-deconfliction` shows). Written as an ordinary fleet file and its
missions, then loaded (`offboard.mission.fleet.load_fleet`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from offboard.mission.fleet import Fleet, load_fleet

#: the campaign mission name that draws an encounter per seed
ENCOUNTERS = "encounters"
SEPARATION_M = 3.0
ALTITUDE_M = 5.0


def encounter_fleet_text(seed: int) -> tuple[str, dict[str, str]]:
    """(fleet file text, {mission file name: text}) of the encounter drawn from `seed`."""
    rng = np.random.default_rng(int(seed))
    n = int(rng.integers(2, 5))
    starts: list[tuple[float, float]] = []
    while len(starts) < n:
        r = float(rng.uniform(12.0, 20.0))
        a = float(rng.uniform(0.0, 2.0 * math.pi))
        p = (r * math.cos(a), r * math.sin(a))
        if all(math.dist(p, q) >= 6.0 for q in starts):
            starts.append(p)
    missions: dict[str, str] = {}
    vehicles = []
    for i, (x, y) in enumerate(starts):
        turn = math.radians(float(rng.uniform(-40.0, 40.0)))
        gx, gy = -x, -y
        c, s = math.cos(turn), math.sin(turn)
        gx, gy = c * gx - s * gy, s * gx + c * gy
        speed = float(rng.uniform(1.0, 3.0))
        name = f"enc{seed}_{i}.toml"
        missions[name] = (
            f'name = "encounter-{seed}-{i}"\nframe = "enu"\non_complete = "hold"\nspeed_m_s = {speed:.3f}\n'
            f"[[waypoints]]\nposition_m = [{x:.3f}, {y:.3f}, {ALTITUDE_M}]\n"
            f"[[waypoints]]\nposition_m = [{gx:.3f}, {gy:.3f}, {ALTITUDE_M}]\n"
        )
        vehicles.append(
            f'[[vehicles]]\nname = "v{i}"\nstart_m = [{x:.3f}, {y:.3f}, 0.0]\nmission = "{name}"\n'
        )
    fleet = f'name = "encounter-{seed}"\nseparation_m = {SEPARATION_M}\n' + "\n".join(vehicles)
    return fleet, missions


def encounter_fleet(seed: int, directory: str | Path) -> Fleet:
    """The encounter of `seed`, written into `directory` and loaded."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    fleet_text, missions = encounter_fleet_text(seed)
    for name, text in missions.items():
        (d / name).write_text(text)
    path = d / f"encounter-{seed}.toml"
    path.write_text(fleet_text)
    return load_fleet(path)


__all__ = ["ENCOUNTERS", "encounter_fleet", "encounter_fleet_text"]
