"""One CPU for both ends of a lockstep run.

In lockstep the SITL and its client (the offboard daemon, `sitl bench`'s scripted client) take
turns: each waits for the other's datagram, so a second CPU buys nothing, and every hand-off
between two CPUs costs a wake-up of the idle one. On the project's 2-core VM a loopback UDP
round trip between two threads measured 70-85 us median across CPUs and 16 us on one CPU
(the wake-up of a halted virtual CPU goes through the hypervisor), and a lockstep period has two
hand-offs. `one_cpu` keeps the calling thread, and the threads and processes it starts, on one
CPU for the length of a run and gives the thread its CPUs back afterwards.

Which CPU: the one a pool worker claimed (`claim_worker_cpu`, one CPU per worker in turn, so that
a campaign's parallel runs never share one while another idles), else the one the thread runs on
now (where the scheduler put it). Where the platform cannot pin threads (no
`os.sched_setaffinity`), or the process may use only one CPU, nothing changes.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from contextlib import contextmanager

#: the CPU this worker process runs its lockstep runs on (`claim_worker_cpu`); None: not a worker
_worker_cpu: int | None = None
#: a worker told not to pin (`claim_worker_cpu(None)`): its runs leave placement to the OS
_worker_unpinned = False


def allowed_cpus() -> list[int]:
    """The CPUs the calling thread may run on, ascending ([] where the platform does not say)."""
    getter = getattr(os, "sched_getaffinity", None)
    return sorted(getter(0)) if getter is not None else []


def current_cpu() -> int | None:
    """The CPU the calling thread runs on now (Linux: field 39 of /proc/thread-self/stat), or
    None where that cannot be read."""
    try:
        with open("/proc/thread-self/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return None
    fields = stat[stat.rfind(b")") + 2 :].split()  # from field 3 (state) on
    try:
        return int(fields[39 - 3])
    except (IndexError, ValueError):
        return None


def claim_worker_cpu(index: int | None) -> None:
    """Make this process's lockstep runs use the `index`-th allowed CPU (modulo their count): a
    pool's initializer calls it with each worker's number. None: this worker's runs pin nothing."""
    global _worker_cpu, _worker_unpinned
    cpus = allowed_cpus()
    _worker_unpinned = index is None
    _worker_cpu = cpus[index % len(cpus)] if cpus and index is not None else None


def run_cpu() -> int | None:
    """The CPU `one_cpu` pins a run to: the worker's claimed one, else the current one; None
    where pinning would change nothing (one allowed CPU) or cannot be done."""
    cpus = allowed_cpus()
    if _worker_unpinned or len(cpus) < 2 or not hasattr(os, "sched_setaffinity"):
        return None
    if _worker_cpu is not None and _worker_cpu in cpus:
        return _worker_cpu
    cpu = current_cpu()
    return cpu if cpu in cpus else cpus[0]


@contextmanager
def one_cpu(enabled: bool = True) -> Iterator[int | None]:
    """Pin the calling thread (and what it starts inside the block: threads and processes
    inherit the mask) to `run_cpu()`; yields that CPU (None: nothing pinned). On exit the
    thread's CPUs are what they were. `enabled=False` pins nothing (the OS places the ends), nor
    does a platform that refuses the call (the run goes on unpinned)."""
    cpu = run_cpu() if enabled else None
    before: set[int] | None = None
    if cpu is not None:
        try:
            before = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
        except OSError:  # e.g. a container's seccomp policy: the run goes on, placed by the OS
            cpu, before = None, None
    try:
        yield cpu
    finally:
        if before is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, before)
