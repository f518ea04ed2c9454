"""The daemon's traffic picture: reports from the wire (`offboard.link.traffic`) turned into the
law's tracks (`offboard.control.traffic.TrafficTrack`) in the vehicle's local frame.

* The local frame's geodetic origin comes from the vehicle itself: the first GLOBAL_POSITION_INT
  of its own autopilot taken while it is slow (< 0.5 m/s), paired with its latest local position
  (PX4 computes one from the other about its EKF origin: the pair gives the origin back to the
  projection's precision; the SITL does the same). Reports before that are counted and held off.
* Geodetic -> local: `offboard.frames.project_ne` (PX4's azimuthal-equidistant projection),
  altitude as AMSL minus the origin's.
* Each report is stamped on the vehicle's clock (the last state sample's time, plus the
  report's own age: ADS-B's tslc). A track not refreshed for `timeout_s` is dropped with a log
  line; until then the law inflates it with its age (`growth_m_s`).
* Ignored and counted: the vehicle's own system id (a vehicle that reports itself), reports that
  decode to nothing usable (`offboard.link.traffic`).
* Cooperative: a vehicle whose system id is in `cooperative` (other daemons of this project, e.g.
  an `offboard fleet`'s) shares the avoidance (share 1/2, `TrafficParams.reciprocal`); any other
  aircraft gets share 1.

Pure: reports and times in, tracks and log lines out.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from offboard import frames
from offboard.control.traffic import TrafficParams, TrafficTrack
from offboard.link.traffic import TrafficReport


class TrafficPicture:
    """Tracks by key; `events` collects log lines for the daemon's event log."""

    def __init__(self, params: TrafficParams, own_sysid: int, cooperative: Iterable[int] = ()) -> None:
        self.params = params
        self.own_sysid = int(own_sysid)
        self.cooperative = frozenset(int(s) for s in cooperative)
        self.origin: tuple[float, float, float] | None = None
        self._tracks: dict[str, TrafficTrack] = {}
        self.events: list[str] = []
        self.counters: dict[str, int] = {}

    def _count(self, what: str) -> None:
        self.counters[what] = self.counters.get(what, 0) + 1

    def own_position(
        self,
        lat_deg: float,
        lon_deg: float,
        alt_amsl_m: float,
        p_enu_m: tuple[float, float, float],
        v_enu_m_s: tuple[float, float, float],
    ) -> None:
        """The vehicle's own geodetic position with its local one at (about) the same time: sets
        the origin once, at the first pair taken below 0.5 m/s."""
        if self.origin is not None:
            return
        if not all(math.isfinite(x) for x in (lat_deg, lon_deg, alt_amsl_m, *p_enu_m, *v_enu_m_s)):
            return
        if math.hypot(*v_enu_m_s) > 0.5:
            return
        lat0, lon0 = frames.unproject_ne(-p_enu_m[1], -p_enu_m[0], lat_deg, lon_deg)
        self.origin = (lat0, lon0, alt_amsl_m - p_enu_m[2])
        self.events.append(f"traffic: local origin {lat0:.7f}, {lon0:.7f}, {self.origin[2]:.2f} m AMSL")

    def to_local(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
        """ENU metres about the origin (which must be set)."""
        assert self.origin is not None
        lat0, lon0, alt0 = self.origin
        n, e = frames.project_ne(lat_deg, lon_deg, lat0, lon0)
        return (e, n, alt_amsl_m - alt0)

    def report(self, rep: TrafficReport | None, t_own_s: float) -> None:
        """Take one report received when the vehicle's clock read `t_own_s`."""
        if rep is None:
            self._count("unusable")
            return
        if rep.sysid is not None and rep.sysid == self.own_sysid:
            self._count("own vehicle")
            return
        if self.origin is None:
            self._count("before the local origin")
            return
        p = self.to_local(rep.lat_deg, rep.lon_deg, rep.alt_amsl_m)
        vn, ve, vd = rep.v_ned_m_s
        tp = self.params
        coop = rep.sysid is not None and rep.sysid in self.cooperative and tp.reciprocal
        radius = tp.separation_m + tp.margin_m + (rep.radius_m or 0.0)
        stamp = t_own_s - rep.age_s
        old = self._tracks.get(rep.key)
        if old is not None and stamp < old.t_s:
            self._count("older than the track")
            return
        self._tracks[rep.key] = TrafficTrack(
            f"traffic:{rep.key}", p, (ve, vn, -vd), stamp, radius, 0.5 if coop else 1.0, tp.growth_m_s
        )
        if old is None:
            kind = "cooperative" if coop else "non-cooperative"
            self.events.append(
                f"traffic: new track {rep.key} ({kind}) at {p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f} m ENU, "
                f"{math.hypot(ve, vn):.1f} m/s"
            )

    def tracks(self, t_own_s: float) -> tuple[TrafficTrack, ...]:
        """The live tracks at `t_own_s`; those not refreshed for `timeout_s` are dropped here."""
        timeout = self.params.timeout_s
        stale = [k for k, tr in self._tracks.items() if t_own_s - tr.t_s > timeout]
        for k in stale:
            age = t_own_s - self._tracks.pop(k).t_s
            self.events.append(f"traffic: dropped {k}: no report for {age:.1f} s (timeout {timeout:g} s)")
        return tuple(self._tracks.values())


__all__ = ["TrafficPicture"]
