"""The emulated PX4's commander: the HEARTBEAT encoding of mode, arming and status; arming,
mode and take-off/land commands with PX4's rules and texts; the hold target; and the
supervisor that runs at outer_hz (offboard-loss failsafe, take-off and land detection,
auto-disarm). The rules are listed in `sitl.autopilot`'s docstring."""

from __future__ import annotations

import math

from offboard.control.baselines.px4 import Px4PositionState, Px4RateState
from sitl.px4_modes import (
    AUTO_LAND,
    AUTO_LOITER,
    AUTO_TAKEOFF,
    BASE_ARMED,
    BASE_AUTO,
    BASE_CUSTOM,
    BASE_GUIDED,
    BASE_MANUAL_INPUT,
    BASE_STABILIZE,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_POSCTL,
    MANUAL_MODES,
    MODE_NAMES,
    OFFBOARD,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_TEMPORARILY_REJECTED,
    SEV_CRITICAL,
    SEV_INFO,
    STATUS_ACTIVE,
    STATUS_CRITICAL,
    STATUS_STANDBY,
    STATUS_UNINIT,
    SUPPORTED_MODES,
    TEXT_ARM_DENIED,
)
from sitl.sim_state import SimulationState


class Commander(SimulationState):
    """Modes, arming, failsafes and landed state."""

    # ------------------------------------------------------------------ heartbeat encoding
    def offboard_signal(self) -> bool:
        sp = self.last_setpoint
        # lost once COM_OF_LOSS_T has elapsed since the last accepted setpoint
        return sp is not None and (self.t_s - sp.t_s) < self.params["COM_OF_LOSS_T"] - 1e-9

    def custom_mode(self) -> int:
        main, sub = self.mode
        return (main << 16) | (sub << 24)

    def base_mode(self) -> int:
        # recorded: OFFBOARD, disarmed, no setpoint ever received -> 1 (after a flight: 17)
        if self.mode == OFFBOARD and not self.armed and self.last_setpoint is None:
            return BASE_CUSTOM
        b = BASE_CUSTOM | BASE_STABILIZE
        if self.mode[0] == MAIN_AUTO:
            b |= BASE_GUIDED | BASE_AUTO
        elif self.mode in MANUAL_MODES:
            b |= BASE_MANUAL_INPUT
        if self.armed:
            b |= BASE_ARMED
        return b

    def system_status(self) -> int:
        if self.t_s < self.cfg.boot_s:
            return STATUS_UNINIT
        if self.failsafe and self.armed:
            return STATUS_CRITICAL
        if self.armed:
            return STATUS_ACTIVE
        if self.mode == OFFBOARD and not self.offboard_signal():
            return STATUS_UNINIT
        return STATUS_STANDBY

    # ------------------------------------------------------------------ commands
    def _arm_allowed(self) -> bool:
        if self.t_s < self.cfg.boot_s:
            return False
        if self.mode == OFFBOARD and not self.offboard_signal():
            return False
        if self.mode in MANUAL_MODES:  # no RC in the SITL
            return False
        return True

    def arm_disarm(self, arm: bool, force: bool) -> int:
        if arm:
            if self.armed:
                return RESULT_ACCEPTED
            if not force and not self._arm_allowed():
                self.say(SEV_CRITICAL, TEXT_ARM_DENIED)
                return RESULT_TEMPORARILY_REJECTED
            self._arm()
            self.say(SEV_INFO, "Armed by external command")
            return RESULT_ACCEPTED
        if not self.armed:
            return RESULT_ACCEPTED
        if not force and not (self.state.on_ground or self.landed_state == LANDED_ON_GROUND):
            self.say(SEV_CRITICAL, "Disarming denied: not landed")
            return RESULT_TEMPORARILY_REJECTED
        self._disarm()
        self.say(SEV_INFO, "Disarmed by external command")
        return RESULT_ACCEPTED

    def _arm(self) -> None:
        self.armed = True
        self._sensors_armed(True)
        self.armed_at_s = self.t_s
        self._takeoff_announced = False
        self._was_airborne = False
        self._ground_since_s = None
        self._landed_at_s = None
        self._pos_state = Px4PositionState()
        self._rate_state = Px4RateState()
        s = self.wire_state  # PX4 sets home, and holds, on its estimate
        self.home_enu_m = s.p_enu_m
        self._capture_hold()
        if self.mode == AUTO_TAKEOFF:
            self._start_takeoff()

    def _sensors_armed(self, armed: bool) -> None:
        """SIH's sensor noise has an armed and a disarmed level (gyro and, in the estimate, the
        accelerometer)."""
        self.gyro.set_armed(armed)
        est = self.estimator
        if est is not None:
            est.set_armed(armed)

    def _disarm(self) -> None:
        self.armed = False
        self.disarmed_at_s = self.t_s
        self._sensors_armed(False)
        self.failsafe = False
        self.landed_state = LANDED_ON_GROUND if self.state.on_ground else self.landed_state
        self._landed_at_s = None

    def set_mode(self, base_mode: int, main: int, sub: int) -> int:
        if not int(base_mode) & BASE_CUSTOM:
            return RESULT_DENIED
        main, sub = int(main), int(sub)
        if main != MAIN_AUTO:
            sub = 0
        target = (main, sub)
        name = MODE_NAMES.get(target, f"mode {main}.{sub}")
        if target not in SUPPORTED_MODES:
            self.say(SEV_CRITICAL, f"Switching to {name} is currently not available")
            return RESULT_DENIED
        if self.armed:
            if target == OFFBOARD and not self.offboard_signal():
                self.say(SEV_CRITICAL, "Switching to Offboard is currently not available")
                return RESULT_TEMPORARILY_REJECTED
            if target in MANUAL_MODES:
                self.say(SEV_CRITICAL, f"Switching to {name} is currently not available")
                return RESULT_TEMPORARILY_REJECTED
        self._enter_mode(target, user=True)
        return RESULT_ACCEPTED

    def _enter_mode(self, target: tuple[int, int], user: bool) -> None:
        prev = self.mode
        if prev == OFFBOARD and target != OFFBOARD:
            self.left_offboard_at_s = self.t_s
        self.mode = target
        if target != prev:
            self._xi_hist.clear()  # a new setpoint source: no finite differences across it
        if user:
            self.failsafe = False
            if target not in (AUTO_LAND, AUTO_TAKEOFF):
                self.user_mode = target
        if target != prev or target in (AUTO_LOITER,):
            self._capture_hold()
        if target == AUTO_TAKEOFF and self.armed:
            self._start_takeoff()
        if target == AUTO_LAND and self.armed and self.landed_state == LANDED_IN_AIR:
            self.landed_state = LANDED_LANDING

    def takeoff(self, alt_amsl_m: float, home_alt_amsl_m: float) -> int:
        if math.isfinite(alt_amsl_m):
            self._takeoff_alt_m = max(alt_amsl_m - home_alt_amsl_m, 0.5)
        else:
            self._takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"]
        self._enter_mode(AUTO_TAKEOFF, user=True)
        return RESULT_ACCEPTED

    def land(self) -> int:
        self._enter_mode(AUTO_LAND, user=True)
        return RESULT_ACCEPTED

    def _start_takeoff(self) -> None:
        if self._takeoff_alt_m <= 0.0:
            self._takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"]
        p = self.wire_state.p_enu_m
        self._hold_target = (p[0], p[1], max(self.home_enu_m[2] + self._takeoff_alt_m, p[2]))

    def _capture_hold(self) -> None:
        """Hold target: the stopping point from the current velocity (braking at 3 m/s^2
        horizontally, 2 m/s^2 vertically), as PX4's Hold stops first and then holds (on its
        estimate)."""
        s = self.wire_state
        p, v = s.p_enu_m, s.v_enu_m_s
        if s.on_ground:
            self._hold_target = p
        else:
            self._hold_target = (
                p[0] + v[0] * abs(v[0]) / 6.0,
                p[1] + v[1] * abs(v[1]) / 6.0,
                p[2] + v[2] * abs(v[2]) / 4.0,
            )
        self._hold_yaw = s.euler_rad[2]

    # ------------------------------------------------------------------ supervisor (outer_hz)
    def _supervise(self) -> None:
        t = self.t_s
        p = self.params
        if self.armed and self.mode == OFFBOARD and not self.offboard_signal():
            self.say(SEV_CRITICAL, "Failsafe activated")
            self.failsafe = True
            act = int(p["COM_OBL_RC_ACT"])
            if act in (6, 7):
                self._disarm()
            elif act in (3, 4):
                self._enter_mode(AUTO_LAND, user=False)
            elif act == 5:
                self._enter_mode(AUTO_LOITER, user=False)
            else:
                self._enter_mode(((MAIN_POSCTL, MAIN_ALTCTL, MAIN_MANUAL)[act], 0), user=False)
        if not self.armed:
            if self.landed_state != LANDED_ON_GROUND and self.state.on_ground:
                self.landed_state = LANDED_ON_GROUND  # e.g. after a forced disarm in the air
            return
        s = self.state
        since = t - self.armed_at_s
        if not self._takeoff_announced and since >= 0.1:
            self._takeoff_announced = True
            self.say(SEV_INFO, "Takeoff detected")
        if self.landed_state == LANDED_ON_GROUND and since >= 0.15 and self._landed_at_s is None:
            self.landed_state = LANDED_LANDING if self.mode == AUTO_LAND else LANDED_IN_AIR
        if not s.on_ground and s.p_enu_m[2] > 0.1:
            self._was_airborne = True
        # land detector
        if self.landed_state in (LANDED_IN_AIR, LANDED_LANDING) and (
            self._was_airborne or self.mode == AUTO_LAND
        ):
            resting = s.on_ground and abs(s.v_enu_m_s[2]) < 0.2
            if resting:
                if self._ground_since_s is None:
                    self._ground_since_s = t
                elif t - self._ground_since_s >= self.cfg.land_detect_s:
                    self.landed_state = LANDED_ON_GROUND
                    self._landed_at_s = t
                    self.say(SEV_INFO, "Landing detected")
            else:
                self._ground_since_s = None
        if self._landed_at_s is not None:
            delay = p["COM_DISARM_LAND"]
            if delay >= 0.0 and t - self._landed_at_s >= delay:
                revert = self.mode in (AUTO_LAND, AUTO_TAKEOFF) or self.failsafe or self.mode in MANUAL_MODES
                self._disarm()
                self.say(SEV_INFO, "Disarmed by landing")
                if revert:  # back to the last user-selected mode that allows arming (recorded)
                    self.mode = self.user_mode
                return
        prflt = p["COM_DISARM_PRFLT"]
        if not self._was_airborne and prflt >= 0.0 and since >= prflt and s.on_ground:
            self._disarm()
            self.landed_state = LANDED_ON_GROUND
            self.say(SEV_INFO, "Disarmed by auto preflight disarming")
