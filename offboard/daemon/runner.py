"""`run_mission`: open the connection, run the daemon, close everything, return the `Result`."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Any

from offboard.daemon.core import Daemon, DaemonOptions, Result
from offboard.link.address import ConnectionSpec, parse_connection
from offboard.link.signing import secure_transport
from offboard.link.transport import Link, MavlinkTransport


def open_link(
    connection: str | ConnectionSpec, options: DaemonOptions, tlog_path: Path | None
) -> MavlinkTransport:
    """The daemon's transport: locked to the autopilot's address once it is found (datagrams
    from any other source are dropped and counted), signing everything and requiring valid
    signatures when `options.signing_key` is set (offboard.link.signing)."""
    spec = parse_connection(connection) if isinstance(connection, str) else connection
    return secure_transport(
        spec,
        options.signing_key,
        source_system=options.source_system,
        source_component=options.source_component,
        tlog_path=tlog_path,
        connect_timeout_s=options.heartbeat_timeout_s,
    )


def run_mission(
    connection: str | ConnectionSpec | Link,
    mission: Any,
    controller: Any = None,
    options: DaemonOptions = DaemonOptions(),
    controller_params: Any = None,
    controller_factory: Any = None,
    handle_signals: bool = False,
    on_daemon: Any = None,
    autopilot_plan: Any = None,
) -> Result:
    """Fly `mission` over `connection` (a connection string, a `ConnectionSpec`, or an open
    `Link`, which is then left open). `controller`: any object with
    `update(state, ref) -> ControlOutput`; None builds `PredictiveController` from
    `controller_params` (a `ControllerParams`, default preset when None) with the autopilot's
    MPC_THR_HOVER / MPC_TILTMAX_AIR. With `options.log_dir`, writes `flight.csv`, `events.log`
    and `flight.tlog` there. `handle_signals`: SIGINT/SIGTERM ask for hold and a clean exit; a
    second one leaves at once (KeyboardInterrupt; only from the main thread). `on_daemon(daemon)` is called before the run starts (e.g. to
    keep a handle for `request_stop()` from another thread). `autopilot_plan`: the
    `AutopilotPlan` `mission` was downloaded from (live fence updates; see `Daemon`)."""
    log_dir = Path(options.log_dir) if options.log_dir is not None else None
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
    tlog = log_dir / "flight.tlog" if log_dir is not None else None
    own_link = isinstance(connection, (str, ConnectionSpec))
    link = (
        open_link(connection, options, tlog) if isinstance(connection, (str, ConnectionSpec)) else connection
    )
    previous: dict[signal.Signals, Any] = {}
    try:
        daemon = Daemon(
            link,
            mission,
            controller,
            options,
            controller_params=controller_params,
            controller_factory=controller_factory,
            tlog_path=tlog if own_link else None,
            autopilot_plan=autopilot_plan,
        )
        if on_daemon is not None:
            on_daemon(daemon)
        if handle_signals and threading.current_thread() is threading.main_thread():
            signals_seen = []

            def on_signal(signum: int, _frame: Any) -> None:
                signals_seen.append(signum)
                if len(signals_seen) > 1:
                    raise KeyboardInterrupt  # a second Ctrl-C: leave now, without the hold
                daemon.request_stop()

            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, on_signal)
        return daemon.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if own_link:
            link.close()
