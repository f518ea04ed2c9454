"""The offboard daemon, usable without the command line.

    from offboard.daemon import run_mission, DaemonOptions
    result = run_mission("udpin://0.0.0.0:14540", mission, options=DaemonOptions(arm=True))
    result.completed, result.exit_reason, result.latency.p99_us, result.log_path

`run_mission(connection, mission, controller=None, options=DaemonOptions(), ...) -> Result`
opens the connection (a string, a `ConnectionSpec`, or any `Link`, e.g. an in-process one),
waits for the autopilot, flies the mission and returns a `Result` (never raises for a failsafe:
`exit_reason` / `exit_code` say what happened). `Daemon` is the same with the link already open.
"""

from offboard.daemon.core import Daemon, DaemonOptions, Result, Stats
from offboard.daemon.plan import FlightPlan, TakeoffSettings
from offboard.daemon.runner import run_mission

__all__ = ["Daemon", "DaemonOptions", "FlightPlan", "Result", "Stats", "TakeoffSettings", "run_mission"]
