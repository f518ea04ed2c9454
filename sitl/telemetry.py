"""The SITL's telemetry: the streams each link carries (PX4's "onboard" rates on the offboard link,
"normal" on the ground-station link, per simulated second), the payloads of every streamed
message from the simulation's state (NED/FRD on the wire; every timestamp simulated time),
STATUSTEXT chunking, and the battery model behind SYS_STATUS / BATTERY_STATUS.

`Telemetry` is the telemetry half of `sitl.server.Sitl` (a base class, so that a subclass can
observe `_encode` as `offboard.robustness.reliability.ObservedSitl` does). It reads the server's
`sim`, `cfg`, `faults`, `links`, `offboard`, `_consumed_mah`, `_statustext_id` and the per-instant
caches `_cache_t` / `_cache` / `_pl_t` / `_pl_cache`, which `Sitl.__init__` sets.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from offboard.frames import (
    enu_to_ned,
    euler_zyx_to_quat,
    flu_to_frd,
    q_ned_frd_from_q_enu_flu,
    unproject_ne,
    yaw_ned_from_enu,
)
from sitl import autopilot as ap
from sitl.link import Link
from sitl.wire import FORMATS

log = logging.getLogger("sitl")

#: message ids by name
MSG = {name: FORMATS[name].msgid for name in FORMATS}
#: AUTOPILOT_VERSION as recorded (capabilities 0xE8FF, version 1.17.0 dev)
CAPABILITIES = 0xE8FF
FLIGHT_SW_VERSION = 0x01110000
NAN = float("nan")

#: default streams, Hz per simulated second (PX4 "onboard" on the offboard link, "normal" on GCS)
ONBOARD_RATES = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "ATTITUDE_TARGET": 10.0,
    "VFR_HUD": 10.0,
    "GPS_RAW_INT": 8.0,
    # PX4 feeds a Remote ID transponder its own location on every link (mavlink_main.cpp)
    "OPEN_DRONE_ID_LOCATION": 1.0,
}
NORMAL_RATES = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "ATTITUDE_TARGET": 50.0,
    "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "GPS_RAW_INT": 5.0,
    "VFR_HUD": 4.0,
    "EXTENDED_SYS_STATE": 1.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "OPEN_DRONE_ID_LOCATION": 1.0,
}
STREAMABLE = set(ONBOARD_RATES) | set(NORMAL_RATES)


class Telemetry:
    """The streams, payloads, STATUSTEXT and battery of the SITL server (see the module doc)."""

    # set by `sitl.server.Sitl.__init__` / `start` (declared here for the type checker)
    sim: Any
    cfg: Any
    faults: Any
    links: list[Link]
    offboard: Link
    _consumed_mah: float
    _statustext_id: int
    _lat0: float
    _cache_t: float | None
    _cache: Any
    _pl_t: float | None
    _pl_cache: dict[str, bytes]

    def _emit_telemetry(self) -> None:
        t = self.sim.t_s + 1e-9
        landed = self.sim.landed_state
        encode = self._encode
        fc = self.faults
        frozen_link = self.offboard if fc is not None and fc.frozen(self.sim.t_s) else None
        for link in self.links:
            nd = link.next_due
            if link is frozen_link:  # telemetry freeze: only HEARTBEAT goes out
                for name, iv in link.interval_s.items():
                    if t >= nd[name]:
                        if name == "HEARTBEAT":
                            link.send(encode(link, name))
                        due = nd[name] + iv
                        nd[name] = due if due > t else t - 1e-9 + iv
                continue
            if landed != link.landed_sent and "EXTENDED_SYS_STATE" in link.interval_s:
                nd["EXTENDED_SYS_STATE"] = t - 1e-9  # a landed-state change goes out at once
            if t < min(nd.values(), default=t + 1.0):
                continue
            for name, iv in link.interval_s.items():
                due = nd[name]
                if t >= due:
                    link.send(encode(link, name))
                    if name == "EXTENDED_SYS_STATE":
                        link.landed_sent = landed
                    due += iv
                    nd[name] = due if due > t else t - 1e-9 + iv

    def _flush_statustext(self) -> None:
        texts = self.sim.statustexts
        if not texts:
            return
        targets = [l for l in self.links if l.gcs_heard]
        for sev, text in texts:
            raw = text.encode()
            if len(raw) <= 50:
                chunks, sid = [raw], 0
            else:
                self._statustext_id = self._statustext_id % 65535 + 1
                sid = self._statustext_id
                chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
            for seq, chunk in enumerate(chunks):
                for link in targets:
                    link.send(link.framer.pack("STATUSTEXT", sev, chunk, sid, seq))
            log.info("STATUSTEXT %d %s", sev, text)
        texts.clear()

    def _geo(self, p_enu):
        # PX4's map projection about the origin (frames.unproject_ne: azimuthal equidistant,
        # radius 6,371,000 m), the one the daemon and PX4 itself project with
        lat, lon = unproject_ne(p_enu[1], p_enu[0], self.cfg.home_lat_deg, self.cfg.home_lon_deg)
        return int(round(lat * 1e7)), int(round(lon * 1e7)), self.cfg.home_alt_m + p_enu[2]

    def _cached(self):
        """NED/FRD views of the state on the wire, computed once per simulated instant:
        (q_ned_frd, (roll, pitch, yaw) NED, p_ned, v_ned, omega_frd)."""
        sim = self.sim
        if self._cache_t != sim.t_s:
            s = sim.wire_state  # the estimate (sitl.estimator) when the profile has one, else truth
            roll, pitch, yaw = s.euler_rad
            # R_ned_frd = Rz(pi/2 - yaw_enu) Ry(-pitch_enu) Rx(roll): see offboard.frames
            yaw_ned = 0.5 * math.pi - yaw
            if yaw_ned >= math.pi:
                yaw_ned -= 2.0 * math.pi
            eul = (roll, -pitch, yaw_ned)
            q = euler_zyx_to_quat(roll, -pitch, yaw_ned)
            pe, ve = s.p_enu_m, s.v_enu_m_s
            om = sim.omega_meas
            self._cache = (q, eul, (pe[1], pe[0], -pe[2]), (ve[1], ve[0], -ve[2]), (om[0], -om[1], -om[2]))
            self._cache_t = sim.t_s
        return self._cache

    def _encode(self, link: Link, name: str) -> bytes:
        """Frame of telemetry message `name` for `link`; the payload is packed once per simulated
        instant and shared by both links (cache dropped whenever input is handled)."""
        t = self.sim.t_s
        if self._pl_t != t:
            self._pl_cache.clear()
            self._pl_t = t
        pl = self._pl_cache.get(name)
        if pl is None:
            pl = self._pl_cache[name] = self._payload(name)
        return link.framer.frame(FORMATS[name], pl)

    def _payload(self, name: str) -> bytes:
        """Packed payload of telemetry message `name` for the current state (link-independent)."""
        sim = self.sim
        s = sim.state
        t = sim.t_s
        ms = int(t * 1000.0 + 1e-6)
        if name == "ATTITUDE":
            q, (r, p, y), _, _, om = self._cached()
            return _P("ATTITUDE", ms, r, p, y, om[0], om[1], om[2])
        if name == "LOCAL_POSITION_NED":
            _, _, p, v, _ = self._cached()
            return _P("LOCAL_POSITION_NED", ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if name == "ATTITUDE_QUATERNION":
            q, _, _, _, om = self._cached()
            return _P(
                "ATTITUDE_QUATERNION", ms, q[0], q[1], q[2], q[3], om[0], om[1], om[2], 0.0, 0.0, 0.0, 0.0
            )
        if name == "ODOMETRY":
            q, _, p, v, om = self._cached()
            cov = (NAN,) * 21
            return _P(
                "ODOMETRY",
                int(t * 1e6),
                p[0],
                p[1],
                p[2],
                q[0],
                q[1],
                q[2],
                q[3],
                v[0],
                v[1],
                v[2],
                om[0],
                om[1],
                om[2],
                *cov,
                *cov,
                1,
                1,
                0,
                8,
                100,
            )
        if name == "GLOBAL_POSITION_INT":
            # EKF2's global position is its local one projected about its origin: the estimate,
            # like LOCAL_POSITION_NED (it was the truth here: the two disagreed by EKF2's error)
            w = sim.wire_state
            lat, lon, alt = self._geo(w.p_enu_m)
            v = self._cached()[3]
            hdg = int(round(math.degrees(yaw_ned_from_enu(w.euler_rad[2])) * 100.0)) % 36000
            return _P(
                "GLOBAL_POSITION_INT",
                ms,
                lat,
                lon,
                int(round(alt * 1000)),
                int(round(w.p_enu_m[2] * 1000)),
                _i16(v[0] * 100),
                _i16(v[1] * 100),
                _i16(v[2] * 100),
                hdg,
            )
        if name == "OPEN_DRONE_ID_LOCATION":
            # the vehicle's own location for a Remote ID transponder, as PX4 sends it: empty
            # id_or_mac, geodetic altitude, direction/speeds from the estimate
            w = sim.wire_state
            lat, lon, alt = self._geo(w.p_enu_m)
            ve, vn, vu = w.v_enu_m_s
            spd = math.hypot(ve, vn)
            direction = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000 if spd > 0.05 else 36100
            airborne = not s.on_ground
            return _P(
                "OPEN_DRONE_ID_LOCATION",
                lat,
                lon,
                -1000.0,
                float(alt),
                float(w.p_enu_m[2] - sim.home_enu_m[2]),
                float(t % 3600.0),
                direction,
                min(int(round(spd * 100.0)), 25425),
                max(-6200, min(6200, int(round(vu * 100.0)))),
                0,
                0,
                *([0] * 20),
                2 if airborne else 1,
                1,
                0,
                0,
                0,
                0,
                0,
            )
        if name == "HEARTBEAT":
            return _P("HEARTBEAT", sim.custom_mode(), 2, 12, sim.base_mode(), sim.system_status(), 3)
        if name == "SYS_STATUS":
            v_mv, cur_ca, rem = self._battery()
            return _P(
                "SYS_STATUS", 50348079, 50413615, 320915519, 120, v_mv, cur_ca, 0, 0, 0, 0, 0, 0, rem, 0, 0, 1
            )
        if name == "EXTENDED_SYS_STATE":
            return _P("EXTENDED_SYS_STATE", 0, sim.landed_state)
        if name == "BATTERY_STATUS":
            v_mv, cur_ca, rem = self._battery()
            volts = (v_mv,) + (65535,) * 9
            return _P(
                "BATTERY_STATUS",
                int(self._consumed_mah),
                -1,
                32767,
                *volts,
                cur_ca,
                0,
                1,
                1,
                rem,
                0,
                1,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if name == "HOME_POSITION":
            lat, lon, alt = self._geo(sim.home_enu_m)
            h = enu_to_ned(sim.home_enu_m)
            tu = getattr(self, "_home_time_us", 0)
            return _P(
                "HOME_POSITION",
                lat,
                lon,
                int(round(alt * 1000)),
                h[0],
                h[1],
                h[2],
                1.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                tu,
            )
        if name == "ATTITUDE_TARGET":
            sp = sim.last_setpoint
            if sim.mode == ap.OFFBOARD and sp is not None:
                q, thrust = sp.q_ned_frd_echo, sp.thrust_norm
                r = flu_to_frd(sp.rates_flu_rad_s) if sp.rates_flu_rad_s is not None else (0.0, 0.0, 0.0)
            else:
                q, thrust = q_ned_frd_from_q_enu_flu(sim._att_sp), (sim._thrust_sp if sim.armed else 0.0)
                r = (0.0, 0.0, 0.0)
            return _P("ATTITUDE_TARGET", ms, q[0], q[1], q[2], q[3], r[0], r[1], r[2], thrust, 0)
        if name == "VFR_HUD":
            v = s.v_enu_m_s
            hdg = int(round(math.degrees(yaw_ned_from_enu(s.euler_rad[2])))) % 360
            thr = int(round(sim._thrust_sp * 100)) if sim.armed else 0
            return _P(
                "VFR_HUD", 0.0, math.hypot(v[0], v[1]), self.cfg.home_alt_m + s.p_enu_m[2], v[2], hdg, thr
            )
        if name == "GPS_RAW_INT":
            lat, lon, alt = self._geo(s.p_enu_m)
            v = s.v_enu_m_s
            vel = int(round(math.hypot(v[0], v[1]) * 100))
            cog = int(round(math.degrees(math.atan2(v[0], v[1])) * 100)) % 36000 if vel > 0 else 65535
            return _P(
                "GPS_RAW_INT",
                int(t * 1e6),
                lat,
                lon,
                int(round(alt * 1000)),
                70,
                110,
                min(vel, 65534),
                cog,
                3,
                10,
                int(round(alt * 1000)),
                900,
                1780,
                400,
                0,
                0,
            )
        raise KeyError(name)

    def _battery(self) -> tuple[int, int, int]:
        soc = max(0.0, 1.0 - self._consumed_mah / self.cfg.battery_capacity_mah)
        v = 14.0 + 2.2 * soc - 0.01 * self._current_a()
        return int(round(v * 1000)), int(round(self._current_a() * 100)), int(round(soc * 100))

    def _current_a(self) -> float:
        s = self.sim
        return 0.5 + (s._thrust_sp * s.model.thrust_max_n if s.armed else 0.0)

    def _autopilot_version(self, link: Link) -> bytes:
        uid = 0x5349544C00000000 | self.cfg.instance  # "SITL" + instance
        custom = bytes(8)
        return link.framer.pack(
            "AUTOPILOT_VERSION",
            CAPABILITIES,
            uid,
            FLIGHT_SW_VERSION,
            FLIGHT_SW_VERSION,
            0,
            1,
            0,
            0,
            *custom,
            *custom,
            *custom,
            *bytes(18),
        )


def _P(name: str, *values) -> bytes:
    return FORMATS[name].struct.pack(*values)


def _i16(x: float) -> int:
    x = int(round(x))
    return -32768 if x < -32768 else (32767 if x > 32767 else x)
