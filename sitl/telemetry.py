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
from sitl import telemetry_kernels as tk
from sitl.link import Link
from sitl.wire import FORMATS, IFLAG_SIGNED

log = logging.getLogger("sitl")

#: message ids by name
MSG = {name: FORMATS[name].msgid for name in FORMATS}
#: AUTOPILOT_VERSION as recorded (capabilities 0xE8FF, version 1.17.0 dev)
CAPABILITIES = 0xE8FF
FLIGHT_SW_VERSION = 0x01110000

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
#: the state streams framed by `sitl.telemetry_kernels` (name -> code)
_STATE_CODES = tk.CODES
_GPI = tk.GLOBAL_POSITION_INT
_TARGET = tk.ATTITUDE_TARGET
_NO_GPI = (0, 0, 0, 0, 0, 0, 0, 0)
_NO_TARGET = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Telemetry:
    """The streams, payloads, STATUSTEXT and battery of the SITL server (see the module doc).

    A period's state streams (`sitl.telemetry_kernels.CODES`) are framed on an unsigned link in
    one compiled call per run of consecutive due ones (`_send_state_frames`), in the link's
    stream order; every other message, and each one on a signed link, one at a time through
    `_encode` (what a subclass observing `_encode` sees)."""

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
    _pl_cache: dict[str, Any]
    #: per link name: (out, scratch) of `sitl.telemetry_kernels.buffers()`
    _kbufs: dict[str, tuple[Any, Any]]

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
            batch = link.framer.signer is None
            codes = n = 0
            for name, iv in link.interval_s.items():
                due = nd[name]
                if t >= due:
                    code = _STATE_CODES.get(name) if batch else None
                    if code is None:
                        if n:  # the state frames due before it go first: the stream order
                            self._send_state_frames(link, codes, n)
                            codes = n = 0
                        link.send(encode(link, name))
                    else:
                        codes = (codes << 3) | code  # tk.pack_code, inline (per due stream)
                        n += 1
                    if name == "EXTENDED_SYS_STATE":
                        link.landed_sent = landed
                    due += iv
                    nd[name] = due if due > t else t - 1e-9 + iv
            if n:
                self._send_state_frames(link, codes, n)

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

    def _instant(self) -> dict[str, Any]:
        """The per-instant cache of payloads and kernel arguments, shared by both links
        (dropped whenever input is handled: `Sitl._handle_now` resets `_pl_t`)."""
        t = self.sim.t_s
        if self._pl_t != t:
            self._pl_cache.clear()
            self._pl_t = t
        return self._pl_cache

    def _encode(self, link: Link, name: str) -> bytes:
        """Frame of telemetry message `name` for `link`; the payload is packed once per simulated
        instant and shared by both links (cache dropped whenever input is handled)."""
        code = _STATE_CODES.get(name)
        if code is not None:
            framer = link.framer
            signer = framer.signer
            frame = self._state_frames(link, code, 1, 0 if signer is None else IFLAG_SIGNED)
            framer.seq = (framer.seq + 1) & 0xFF
            return frame if signer is None else signer.sign(frame)
        cache = self._instant()
        pl = cache.get(name)
        if pl is None:
            pl = cache[name] = self._payload(name)
        return link.framer.frame(FORMATS[name], pl)

    def _send_state_frames(self, link: Link, codes: int, n: int) -> None:
        """Frame the `n` state messages packed in `codes` into `link`'s datagram."""
        framer = link.framer
        link.send_frames(self._state_frames(link, codes, n, 0), n)
        framer.seq = (framer.seq + n) & 0xFF

    def _state_frames(self, link: Link, codes: int, n: int, incompat: int) -> bytes:
        """The frames of the `n` state messages packed in `codes` (`tk.pack_code`), from
        `link`'s sequence number on (the caller advances it), with the values of this instant."""
        bufs = self._kbufs.get(link.name)
        if bufs is None:
            bufs = self._kbufs[link.name] = tk.buffers()
        cache = self._instant()
        base = cache.get("_state")
        if base is None:
            base = cache["_state"] = self._state_values()
        gpi = target = None
        c = codes
        for _ in range(n):
            k = c & 7
            if k == _GPI:
                gpi = cache.get("_gpi")
                if gpi is None:
                    gpi = cache["_gpi"] = self._gpi_values()
            elif k == _TARGET:
                target = cache.get("_target")
                if target is None:
                    target = cache["_target"] = self._target_values()
            c >>= 3
        framer = link.framer
        out = bufs[0]
        size = tk.state_frames_kernel(
            out, bufs[1], codes, n, framer.seq, framer.sysid, framer.compid, incompat,
            *base, *(gpi or _NO_GPI), *(target or _NO_TARGET),
        )  # fmt: skip
        return out[:size].tobytes()

    def _state_values(self) -> tuple:
        """(time_boot_ms, time_usec, q NED/FRD, roll/pitch/yaw NED, p NED, v NED, omega FRD) of
        this instant, in `state_frames_kernel`'s argument order."""
        t = self.sim.t_s
        q, (r, p, y), pn, vn, om = self._cached()
        return (
            int(t * 1000.0 + 1e-6), int(t * 1e6), q[0], q[1], q[2], q[3], r, p, y,
            pn[0], pn[1], pn[2], vn[0], vn[1], vn[2], om[0], om[1], om[2],
        )  # fmt: skip

    def _gpi_values(self) -> tuple:
        """GLOBAL_POSITION_INT's integer fields (but time_boot_ms). EKF2's global position is its
        local one projected about its origin: the estimate, like LOCAL_POSITION_NED."""
        w = self.sim.wire_state
        lat, lon, alt = self._geo(w.p_enu_m)
        v = self._cached()[3]
        hdg = int(round(math.degrees(yaw_ned_from_enu(w.euler_rad[2])) * 100.0)) % 36000
        return (
            lat, lon, int(round(alt * 1000)), int(round(w.p_enu_m[2] * 1000)),
            _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100), hdg,
        )  # fmt: skip

    def _target_values(self) -> tuple:
        """ATTITUDE_TARGET's quaternion, body rates and thrust: the OFFBOARD setpoint being flown
        (as PX4 echoes it), else the autopilot's own attitude setpoint."""
        sim = self.sim
        sp = sim.last_setpoint
        if sim.mode == ap.OFFBOARD and sp is not None:
            q, thrust = sp.q_ned_frd_echo, sp.thrust_norm
            r = flu_to_frd(sp.rates_flu_rad_s) if sp.rates_flu_rad_s is not None else (0.0, 0.0, 0.0)
        else:
            q, thrust = q_ned_frd_from_q_enu_flu(sim._att_sp), (sim._thrust_sp if sim.armed else 0.0)
            r = (0.0, 0.0, 0.0)
        return (
            float(q[0]), float(q[1]), float(q[2]), float(q[3]),
            float(r[0]), float(r[1]), float(r[2]), float(thrust),
        )  # fmt: skip

    def _payload(self, name: str) -> bytes:
        """Packed payload of telemetry message `name` for the current state (link-independent)."""
        sim = self.sim
        s = sim.state
        t = sim.t_s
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
