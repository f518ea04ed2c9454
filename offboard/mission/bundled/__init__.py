"""Missions shipped with the package (copies of `examples/missions/*.toml`).

``bundled_mission_path("default")`` is the file `offboard sim` flies when given no mission.
"""

from __future__ import annotations

from pathlib import Path

from offboard.errors import MissionError

_HERE = Path(__file__).resolve().parent


def bundled_mission_names() -> tuple[str, ...]:
    """Names of the bundled missions (file stems), sorted."""
    return tuple(sorted(p.stem for p in _HERE.glob("*.toml")))


def bundled_mission_path(name: str = "default") -> Path:
    """Path of a bundled mission by name (``"default"``, ``"paper"``, ...; ``.toml`` optional)."""
    stem = name[:-5] if name.endswith(".toml") else name
    path = _HERE / f"{stem}.toml"
    if stem not in bundled_mission_names():
        raise MissionError(
            name, "", f"no bundled mission of that name (bundled: {', '.join(bundled_mission_names())})"
        )
    return path
