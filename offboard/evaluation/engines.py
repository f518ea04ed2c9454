"""Where a campaign's runs execute: a local process pool, or Ray tasks on a Ray cluster.

An engine maps `worker(spec)` over run specs and hands each report back as it finishes
(`on_result(index, report)`), in completion order. Both engines turn a run that raises into a
not-completed report naming the exception (`failed_report`); the campaign goes on.

* `LocalEngine`: a spawned `ProcessPoolExecutor` on this machine; each worker claims one CPU in
  turn for its lockstep runs (`sitl.affinity`: a run's two ends share it, and two workers never
  share one while another CPU idles); `pin_cpus=False` leaves placement to the OS.
* `RayEngine`: every run is one Ray task (one CPU, placed by the OS: not pinned). `address`
  None starts a local Ray cluster of its own with `workers` CPUs (`ray.init(address="local")`:
  never one that `ray start` left on the machine) and stops it at the end; `auto`,
  `HOST:PORT` or `ray://HOST:PORT` joins a running one (`ray start --head`). A cluster that
  refuses the client (Ray >= 2.61 requires a token on every cluster, `ray get-auth-token`) is a
  one-line ConfigError naming the fix. A
  worker process that dies (killed, out of memory, a node lost) takes only its task with it:
  Ray re-runs that task up to `max_retries` times (Ray's own task retries; an exception raised
  by the run itself is a result, not retried), and a run that still has no result becomes a
  not-completed report whose exit_reason is Ray's error. Runs are idempotent (a report depends
  on the spec alone), so a retry is safe.

Workers need not share a disk: a mission given as a file travels with the task as its text
(`ShippedMission`) and is written to a temporary file of the same name on the worker, so the
mission's name (its `name` key, else the file's stem) and so the report are the same.

Ray is optional (extra `cluster`): imported only when the ray engine is opened; missing, it is a
ConfigError naming the flag and the extra.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import importlib
import multiprocessing
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from offboard.errors import ConfigError
from sitl.affinity import claim_worker_cpu

ENGINES = ("local", "ray")
#: Ray's retries of a task whose worker process died, by default
DEFAULT_MAX_RETRIES = 2

Worker = Callable[[Any], dict[str, Any]]
OnResult = Callable[[int, dict[str, Any]], None]


def require(module: str, flag: str, extra: str = "cluster") -> ModuleType:
    """Import an optional dependency, or a ConfigError naming `flag` and the extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ConfigError(
            flag,
            f"needs the Python package {module!r}, which is not installed",
            f"pip install 'offboard[{extra}]' (or pip install -e '.[{extra}]')",
        ) from None


def failed_report(spec: Any, reason: str) -> dict[str, Any]:
    """The report of a run that produced none: completed False, `exit_reason` "error: ..."."""
    return {
        "completed": False,
        "exit_reason": f"error: {reason}",
        "mission": spec.mission,
        "controller": spec.controller,
        "dynamics": spec.dynamics,
        "profile": spec.profile,
        "seed": spec.seed,
        "preset": spec.preset,
        "overrides": dict(spec.overrides),
    }


@dataclass(frozen=True)
class ShippedMission:
    """A mission file's name and text, sent with a task instead of a path."""

    filename: str
    text: str


def ship_mission(mission: str) -> ShippedMission | None:
    """The file's text when `mission` names an existing file; None for a bundled name."""
    path = Path(mission)
    if path.is_file():
        return ShippedMission(path.name, path.read_text(encoding="utf-8"))
    return None


def run_shipped(worker: Worker, spec: Any, shipped: ShippedMission | None) -> dict[str, Any]:
    """`worker(spec)`, with a shipped mission written to a temporary file of the same name."""
    if shipped is None:
        return worker(spec)
    with tempfile.TemporaryDirectory(prefix="offboard-mission-") as tmp:
        path = Path(tmp) / shipped.filename
        path.write_text(shipped.text, encoding="utf-8")
        return worker(dataclasses.replace(spec, mission=str(path)))


def _claim_cpu(counter: Any, pin: bool) -> None:
    """A local pool worker's initializer: the next CPU in turn for its lockstep runs."""
    if not pin:
        claim_worker_cpu(None)
        return
    with counter.get_lock():
        index = counter.value
        counter.value += 1
    claim_worker_cpu(index)


class LocalEngine:
    """A spawned process pool on this machine (`workers` processes, default the CPU count; each
    worker's lockstep runs on a CPU of its own in turn unless `pin_cpus` is False)."""

    name = "local"

    def __init__(self, workers: int | None = None, pin_cpus: bool = True) -> None:
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self.pin_cpus = pin_cpus
        self._pool: cf.ProcessPoolExecutor | None = None

    def __enter__(self) -> LocalEngine:
        ctx = multiprocessing.get_context("spawn")
        self._pool = cf.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=ctx,
            initializer=_claim_cpu,
            initargs=(ctx.Value("i", 0), self.pin_cpus),
        )
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def map(self, specs: Sequence[Any], worker: Worker, on_result: OnResult) -> None:
        assert self._pool is not None, "use the engine as a context manager"
        futures = {self._pool.submit(worker, spec): i for i, spec in enumerate(specs)}
        try:
            for fut in cf.as_completed(futures):
                i = futures[fut]
                try:
                    report = fut.result()
                except Exception as exc:
                    report = failed_report(specs[i], f"{type(exc).__name__}: {exc}")
                on_result(i, report)
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


def _ray_entry(worker: Worker, spec: Any, shipped: ShippedMission | None) -> dict[str, Any]:
    """The body of one Ray task (module level, so Ray pickles it by reference). Its runs are not
    pinned: Ray's worker processes share the node's CPUs with no turn of their own to claim, and
    two tasks pinned to the CPU each happened to be on could share one while another idles."""
    claim_worker_cpu(None)
    return run_shipped(worker, spec, shipped)


class RayEngine:
    """Ray tasks, one CPU each, on a local cluster (`address` None) or a running one."""

    name = "ray"

    def __init__(
        self,
        workers: int | None = None,
        address: str | None = None,
        max_retries: int = DEFAULT_MAX_RETRIES,
        poll_s: float = 1.0,
    ) -> None:
        if not (isinstance(max_retries, int) and 0 <= max_retries <= 20):
            raise ConfigError("--retries", f"{max_retries!r} is not a count in 0..20", "e.g. --retries 2")
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self.address = address
        self.max_retries = max_retries
        self.poll_s = poll_s
        self._owned = False
        self._ray: ModuleType | None = None
        self._remote: Any = None

    def __enter__(self) -> RayEngine:
        ray = require("ray", "--engine ray")
        self._ray = ray
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "logging_level": "warning"}
            refused = getattr(ray.exceptions, "AuthenticationError", ())  # Ray >= 2.61
            try:
                if self.address:
                    ray.init(address=self.address, **kw)
                else:
                    # "local": a cluster of our own, never one `ray start` left on the machine
                    # (nor RAY_ADDRESS's)
                    ray.init(address="local", num_cpus=self.workers, **kw)
            except refused as exc:
                raise refused_error(self.address, exc) from None
            self._owned = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", self.workers)))
        self._remote = ray.remote(num_cpus=1, max_retries=self.max_retries, retry_exceptions=False)(
            _ray_entry
        )
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._owned and self._ray is not None:
            self._ray.shutdown()
        self._owned = False

    def map(self, specs: Sequence[Any], worker: Worker, on_result: OnResult) -> None:
        ray = self._ray
        assert ray is not None and self._remote is not None, "use the engine as a context manager"
        from ray.exceptions import RayError, RayTaskError  # lazy: ray is optional (extra `cluster`)

        refs = {
            self._remote.remote(worker, spec, ship_mission(spec.mission)): i for i, spec in enumerate(specs)
        }
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=self.poll_s)
                for ref in ready:
                    i = refs[ref]
                    try:
                        report = ray.get(ref)
                    except RayTaskError as exc:  # the run raised: its own exception
                        cause = exc.cause if exc.cause is not None else exc
                        report = failed_report(specs[i], f"{type(cause).__name__}: {cause}")
                    except RayError as exc:  # worker died (after the retries), node lost, ...
                        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                        report = failed_report(
                            specs[i], f"{type(exc).__name__} after {self.max_retries} retries: {first}"
                        )
                    on_result(i, report)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise


def refused_error(address: str | None, exc: BaseException) -> ConfigError:
    """The one-line error for a Ray cluster that refused this client (token authentication,
    Ray >= 2.61: every cluster requires a token, and the client must hold the same one)."""
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    reason = first.split(". ")[0].rstrip(".")
    return ConfigError(
        "--address",
        f"the Ray cluster at {address or 'this machine'} refused this client ({reason})",
        "copy the cluster's token (`ray get-auth-token` on its head node) to ~/.ray/auth_token "
        "here, or point RAY_AUTH_TOKEN_PATH at it; a new cluster needs `ray get-auth-token "
        "--generate` before `ray start --head`",
    )


def open_engine(
    name: str,
    workers: int | None = None,
    address: str | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
    pin_cpus: bool = True,
) -> LocalEngine | RayEngine:
    """The engine `name` (not yet entered): `with open_engine(...) as engine: engine.map(...)`.
    `pin_cpus`: the local engine's workers each on a CPU of their own (`LocalEngine`)."""
    if name not in ENGINES:
        raise ConfigError("--engine", f"unknown engine {name!r}", "choose local or ray")
    if name == "local":
        if address is not None:
            raise ConfigError(
                "--address",
                "joins a Ray cluster, so it needs --engine ray",
                "add --engine ray, or drop --address",
            )
        return LocalEngine(workers, pin_cpus)
    return RayEngine(workers, address, max_retries)
