"""The real PX4 as a development tool: a PX4 SITL process with its SIH plant, started headless.

`Px4Sitl(build_dir, instance)` runs PX4's own SITL binary (`build_dir/bin/px4`, the
`build/px4_sitl_default` folder of a PX4 checkout built as PX4's documentation says) with the
SIH quadrotor (airframe 10040 `sihsim_quadx`, every parameter at its default), in a fresh working
directory per start (PX4 keeps parameters, dataman and logs there: a reused one would carry a
previous run's parameters), and stops it cleanly (SIGINT to its process group, SIGKILL after a
timeout). Instance N (`px4 -i N`) has its own ports and system id, as PX4's ROMFS sets them:

* offboard link: PX4 on UDP 14580+N, sending to 14540+N (where `offboard run` listens);
* ground-station link: PX4 on 18570+N, sending to 14550+N;
* MAV_SYS_ID N+1.

Before starting, the ports PX4 will bind and the ones the caller will listen on are checked
free, so a second PX4 of the same instance, or a ground station holding 14550, is named in the
error instead of leaving a half-started PX4. Readiness is PX4's own console line "Ready for
takeoff!" (preflight checks passed, home set), read from its output by a reader thread that also
writes `px4.log` in the working directory.

This module is the I/O edge (processes, sockets, files, clocks); nothing in the control core
imports it. CI has no PX4: the tests that use it are behind `pytest -m px4` with PX4_SITL_DIR.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from offboard.errors import ConfigError, Px4SitlError

#: PX4's console line once the vehicle can arm (commander's preflight checks passed)
READY_LINE = "Ready for takeoff"
#: PX4's SIH quadrotor airframe (ROMFS init.d-posix/airframes/10040_sihsim_quadx)
SIH_MODEL = "sihsim_quadx"


@dataclass(frozen=True, slots=True)
class Px4Ports:
    """The UDP ports of PX4 SITL instance N (PX4's ROMFS px4-rc.mavlink)."""

    instance: int

    @property
    def offboard_px4(self) -> int:
        return 14580 + self.instance

    @property
    def offboard_client(self) -> int:
        return 14540 + self.instance

    @property
    def gcs_px4(self) -> int:
        return 18570 + self.instance

    @property
    def gcs_client(self) -> int:
        return 14550 + self.instance

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def offboard_url(self) -> str:
        """What `offboard run --connect` takes to fly this instance."""
        return f"udpin://0.0.0.0:{self.offboard_client}"

    @property
    def gcs_url(self) -> str:
        return f"udpin://0.0.0.0:{self.gcs_client}"


def check_build_dir(build_dir: str | Path, flag: str = "--px4-sitl") -> Path:
    """`build_dir` as a Path if it holds a PX4 SITL build (bin/px4 and etc/), else a ConfigError
    naming `flag` and what to give."""
    d = Path(build_dir).expanduser()
    px4 = d / "bin" / "px4"
    if not d.is_dir():
        raise ConfigError(flag, f"{str(d)!r} is not a directory", "give PX4's build/px4_sitl_default folder")
    if not (px4.is_file() and os.access(px4, os.X_OK)):
        raise ConfigError(
            flag,
            f"{str(d)!r} has no executable bin/px4",
            "give the build/px4_sitl_default folder of a PX4 checkout built for SITL (see the README)",
        )
    if not (d / "etc" / "init.d-posix").is_dir():
        raise ConfigError(
            flag, f"{str(d)!r} has no etc/init.d-posix", "the SITL build is incomplete: rebuild it"
        )
    return d


def check_instance(instance: int, flag: str = "--px4-instance") -> int:
    if isinstance(instance, bool) or not isinstance(instance, int) or not 0 <= instance <= 9:
        raise ConfigError(flag, f"{instance!r} is not an instance number 0..9", "give e.g. 0")
    return instance


def udp_port_free(port: int, host: str = "0.0.0.0") -> bool:
    """True if UDP `port` can be bound on `host` now (nothing else holds it)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError:
        return False
    finally:
        s.close()
    return True


def busy_ports(ports: Px4Ports) -> list[tuple[int, str]]:
    """The ports of `ports` that something holds already, with what they are for."""
    wanted = (
        (ports.offboard_px4, "PX4's offboard link"),
        (ports.gcs_px4, "PX4's ground-station link"),
        (ports.offboard_client, "the offboard client's port"),
        (ports.gcs_client, "the ground-station client's port"),
    )
    return [(p, what) for p, what in wanted if not udp_port_free(p)]


def check_home(home: Sequence[float] | None) -> tuple[float, float, float] | None:
    """A home (lat_deg, lon_deg, alt_m) checked; Px4SitlError naming the fix otherwise."""
    if home is None:
        return None
    try:
        lat, lon, alt = (float(x) for x in home)
    except (TypeError, ValueError):
        raise Px4SitlError(
            f"home {home!r} is not LAT,LON,ALT", "give degrees, degrees, metres AMSL"
        ) from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise Px4SitlError(
            f"home {lat}, {lon}, {alt} is not on the earth", "give degrees, degrees, metres AMSL"
        )
    return (lat, lon, alt)


class Px4Sitl:
    """One PX4 SITL process (see the module docstring). Use as a context manager, or call
    `start()` and `stop()`; `stop()` is safe to call twice and after a failed start."""

    def __init__(
        self,
        build_dir: str | Path,
        instance: int = 0,
        workdir: str | Path | None = None,
        ready_timeout_s: float = 60.0,
        home: tuple[float, float, float] | None = None,
    ) -> None:
        self.build_dir = check_build_dir(build_dir)
        #: (lat_deg, lon_deg, alt_m AMSL) where SIH puts the vehicle (PX4_HOME_LAT / _LON / _ALT,
        #: which PX4's px4-rc.sihsim sets SIH_LOC_LAT0 / _LON0 / _H0 from); None: PX4's default
        self.home = check_home(home)
        self.instance = check_instance(instance)
        self.ports = Px4Ports(self.instance)
        self._own_workdir = workdir is None
        self.workdir = Path(workdir) if workdir is not None else None
        self.ready_timeout_s = float(ready_timeout_s)
        self._proc: subprocess.Popen[bytes] | None = None
        self._reader: threading.Thread | None = None
        self._ready = threading.Event()
        self._exited = threading.Event()
        self._settled = threading.Event()
        self.log_path: Path | None = None
        self._tail: list[str] = []

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> Px4Sitl:
        """Start PX4 and wait until it is ready to arm; Px4SitlError if it cannot."""
        if self._proc is not None:
            raise Px4SitlError("already started", "stop() it first")
        busy = busy_ports(self.ports)
        if busy:
            names = ", ".join(f"UDP {p} ({what})" for p, what in busy)
            raise Px4SitlError(
                f"instance {self.instance}: {names} already in use",
                "stop the other PX4 or ground station, or pick another --px4-instance",
            )
        if self.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix=f"px4-sitl-{self.instance}-"))
        else:
            if self.workdir.exists():
                shutil.rmtree(self.workdir)
            self.workdir.mkdir(parents=True)
        self.log_path = self.workdir / "px4.log"
        env = self.environment()
        cmd = [
            str(self.build_dir / "bin" / "px4"),
            "-d",
            "-i",
            str(self.instance),
            "-w",
            str(self.workdir),
            str(self.build_dir / "etc"),
        ]
        self._proc = subprocess.Popen(
            cmd,
            cwd=self.workdir,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: stop() signals PX4 and its children
        )
        assert self._proc.stdout is not None
        self._reader = threading.Thread(
            target=self._read_output, args=(self._proc.stdout, self.log_path), daemon=True
        )
        self._reader.start()
        self._settled.wait(self.ready_timeout_s)  # ready, or its output ended (it exited)
        if not self._ready.is_set():
            exited = self._exited.is_set()
            self.stop()
            tail = " | ".join(self._tail[-3:])
            raise Px4SitlError(
                ("it exited before it was ready" if exited else f"not ready after {self.ready_timeout_s:g} s")
                + (f": {tail}" if tail else ""),
                f"see {self.log_path}",
            )
        return self

    def environment(self) -> dict[str, str]:
        """PX4's environment: headless SIH, and the home when one was given."""
        env = dict(os.environ, HEADLESS="1", PX4_SIMULATOR="sihsim", PX4_SIM_MODEL=SIH_MODEL)
        for k in ("PX4_HOME_LAT", "PX4_HOME_LON", "PX4_HOME_ALT"):
            env.pop(k, None)
        if self.home is not None:
            lat, lon, alt = self.home
            env.update(PX4_HOME_LAT=f"{lat:.7f}", PX4_HOME_LON=f"{lon:.7f}", PX4_HOME_ALT=f"{alt:.2f}")
        return env

    def _read_output(self, stream: IO[bytes], log_path: Path) -> None:
        with open(log_path, "wb") as log:
            for raw in iter(stream.readline, b""):
                log.write(raw)
                log.flush()
                line = raw.decode("utf-8", "replace").strip()
                if line:
                    self._tail = (self._tail + [line])[-20:]
                if READY_LINE in line:
                    self._ready.set()
                    self._settled.set()
        self._exited.set()
        self._settled.set()

    def wait(self, timeout_s: float) -> int | None:
        """Wait up to `timeout_s` for PX4 to exit; its exit status, or None if still running."""
        proc = self._proc
        if proc is None:
            return None
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT to PX4's process group (PX4 shuts its modules down), SIGKILL if it has not
        exited after `timeout_s`; returns its exit status (None if it was not started)."""
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(timeout_s)
        if self._reader is not None:
            self._reader.join(timeout_s)
        self._proc = None
        return proc.returncode

    def remove_workdir(self) -> None:
        """Delete the working directory if this object created it (after `stop`)."""
        if self._own_workdir and self.workdir is not None and self._proc is None:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> Px4Sitl:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


# -------------------------------------------------------------------------------------------
# scripts/px4-sitl: start one PX4 SITL (SIH) and keep it running until Ctrl-C
# -------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="px4-sitl",
        description=(
            "Start PX4's own SITL with its SIH quadrotor (airframe 10040, all parameters at their "
            "defaults) headless in a fresh working directory, print where to connect, and stop it "
            "cleanly on Ctrl-C. DIR is the build/px4_sitl_default folder of a PX4 checkout built "
            "for SITL as PX4's developer guide says (the README names the commit its figures "
            "used). Nothing is built here."
        ),
    )
    p.add_argument("build_dir", metavar="DIR", help="PX4's build/px4_sitl_default folder")
    p.add_argument(
        "--instance",
        type=int,
        default=0,
        metavar="N",
        help="PX4 instance (px4 -i N): offboard link UDP 14540+N, ground-station link 14550+N, "
        "system id N+1; default 0",
    )
    p.add_argument(
        "--workdir",
        default=None,
        metavar="W",
        help="PX4's working directory (parameters, dataman, logs), emptied first; default: a new "
        "temporary directory, removed on exit",
    )
    p.add_argument(
        "--ready-timeout-s",
        type=float,
        default=60.0,
        metavar="S",
        help="how long to wait for PX4's 'Ready for takeoff!' (seconds, default 60)",
    )
    p.add_argument(
        "--home",
        default=None,
        metavar="LAT,LON,ALT",
        help="where SIH puts the vehicle (degrees, degrees, metres AMSL; PX4_HOME_LAT/_LON/_ALT): "
        "give each instance of a multi-vehicle run its own; default: PX4's (47.397742, 8.545594, 488)",
    )
    return p


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # SIGINT (Ctrl-C, `kill -INT`) and SIGTERM stop PX4 and exit 0, also when this was started
    # in the background, where the shell hands it SIGINT ignored (Python then installs no
    # handler of its own, and a supervisor's SIGINT would be lost)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        check_build_dir(args.build_dir, "DIR")
        home = None if args.home is None else tuple(x.strip() for x in args.home.split(","))
        px4 = Px4Sitl(args.build_dir, args.instance, args.workdir, args.ready_timeout_s, home)
        print(
            f"px4-sitl: starting PX4 SITL instance {px4.instance} (SIH) from {px4.build_dir} ...",
            file=sys.stderr,
        )
        px4.start()
    except (ConfigError, Px4SitlError) as exc:
        print(f"px4-sitl: {exc}", file=sys.stderr)
        return exc.exit_code
    ports = px4.ports
    try:
        print(
            f"px4-sitl: ready (system id {ports.sysid}); fly it with\n"
            f"  offboard run --connect {ports.offboard_url} --mission default --arm\n"
            f"ground station: {ports.gcs_url}; PX4's console log: {px4.log_path}\n"
            "Ctrl-C stops it.",
            file=sys.stderr,
            flush=True,
        )
        while px4.running:
            px4.wait(1.0)
        print("px4-sitl: PX4 exited on its own; see its log", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        return 0
    finally:
        status = px4.stop()
        px4.remove_workdir()
        print(f"px4-sitl: stopped (exit status {status})", file=sys.stderr)
