"""Every exception the project raises on purpose lives here.

Each type carries a message that names what is wrong and how to fix it. The command line turns
any `OffboardError` into a one-line message and exit code `exit_code`, never a traceback.
Add new types here (small, specific), not in the modules that raise them.
"""

from __future__ import annotations


class OffboardError(Exception):
    """Base of all deliberate errors. `exit_code` is what the CLI exits with."""

    exit_code = 1


class ConfigError(OffboardError, ValueError):
    """A parameter or config value is wrong. Names the field and the fix."""

    exit_code = 2

    def __init__(self, field: str, problem: str, fix: str = "") -> None:
        self.field = field
        self.problem = problem
        self.fix = fix
        msg = f"{field}: {problem}"
        if fix:
            msg += f" ({fix})"
        super().__init__(msg)


class MissionError(OffboardError, ValueError):
    """A mission file is invalid. Names the file, the item (e.g. `waypoints[3].position_m`)
    and what is wrong."""

    exit_code = 2

    def __init__(self, source: str, item: str, problem: str) -> None:
        self.source = source
        self.item = item
        self.problem = problem
        where = f"{source}: {item}" if item else source
        super().__init__(f"{where}: {problem}")


class LinkError(OffboardError):
    """The MAVLink connection could not be opened or was lost."""

    exit_code = 3


class ConnectionAddressError(LinkError, ValueError):
    """A connection string could not be parsed."""

    exit_code = 2


class HeartbeatTimeout(LinkError):
    """No autopilot heartbeat arrived in time."""

    exit_code = 3


class CommandRejected(OffboardError):
    """A COMMAND_LONG was answered with a result other than ACCEPTED, or not at all."""

    exit_code = 4

    def __init__(self, command: str, result: str, hint: str = "") -> None:
        self.command = command
        self.result = result
        msg = f"{command} was not accepted: {result}"
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)


class FailsafeExit(OffboardError):
    """The daemon's supervisor stopped the flight on purpose (a failsafe). `reason` says why."""

    exit_code = 5

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"failsafe: {reason}" + (f": {detail}" if detail else ""))


class PilotTakeover(FailsafeExit):
    """Someone else (a pilot, a ground station or PX4's own failsafe) changed the mode or
    disarmed during the flight; the daemon stopped commanding at once and did not fight it."""

    exit_code = 6

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        OffboardError.__init__(self, f"{reason}: {detail}" if detail else reason)


class OffboardProtocolError(OffboardError):
    """The autopilot did not go along with the offboard protocol (mode switch, arming, landing
    not confirmed): `detail` names the step and what came back."""

    exit_code = 4


class MissionTransferError(OffboardError):
    """A mission-protocol transfer (download or upload of a mission, fence or rally plan) failed:
    `what` names the transfer, `problem` what happened and what to do, `result` the
    MAV_MISSION_RESULT name when the autopilot answered with one."""

    exit_code = 4

    def __init__(self, what: str, problem: str, result: str = "") -> None:
        self.what = what
        self.problem = problem
        self.result = result
        super().__init__(f"{what}: {problem}")


class DaemonCrash(OffboardError):
    """The daemon stopped on an unexpected internal error (a bug, not a user mistake). The
    flight log and events.log are closed and readable; the events log ends with the reason."""

    exit_code = 70

    def __init__(self, reason: str, log_dir: str = "") -> None:
        self.reason = reason
        super().__init__(f"internal error: {reason}" + (f" (logs in {log_dir})" if log_dir else ""))


class Px4SitlError(OffboardError):
    """The real PX4 SITL (`offboard bench --suite --px4-sitl`, `scripts/px4-sitl`) could not be
    started or stopped."""

    exit_code = 3

    def __init__(self, message: str, fix: str) -> None:
        super().__init__(f"PX4 SITL: {message} ({fix})")
