"""`sitl.affinity`: one CPU for both ends of a lockstep run.

Independent evidence: the kernel's own view of each thread's CPUs (`os.sched_getaffinity(0)`
asked by that thread, and /proc/self/task/<tid>/status), not the module's bookkeeping."""

from __future__ import annotations

import os
import threading

import pytest

from sitl import affinity

needs_two_cpus = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(affinity.allowed_cpus()) < 2,
    reason="pinning needs os.sched_setaffinity and at least two allowed CPUs",
)


@pytest.fixture(autouse=True)
def _no_worker_claim():
    """Every test starts and ends as a process that is not a pool worker."""
    affinity._worker_cpu, affinity._worker_unpinned = None, False
    yield
    affinity._worker_cpu, affinity._worker_unpinned = None, False


def _kernel_cpus(tid: int) -> set[int]:
    """A thread's allowed CPUs as the kernel lists them (Cpus_allowed_list, e.g. "0-1" or "1")."""
    with open(f"/proc/self/task/{tid}/status") as f:
        line = next(ln for ln in f if ln.startswith("Cpus_allowed_list:"))
    cpus: set[int] = set()
    for part in line.split(":", 1)[1].strip().split(","):
        lo, _, hi = part.partition("-")
        cpus.update(range(int(lo), int(hi or lo) + 1))
    return cpus


def test_current_cpu_is_one_the_thread_may_run_on():
    """current_cpu reads a CPU from /proc that is among the thread's allowed ones."""
    cpu = affinity.current_cpu()
    assert cpu is None or cpu in affinity.allowed_cpus()


@needs_two_cpus
def test_one_cpu_pins_the_thread_and_what_it_starts_then_restores():
    """Inside the block the calling thread and a thread started there may run on one CPU only
    (the kernel's list for each); afterwards the calling thread has all its CPUs back."""
    before = os.sched_getaffinity(0)
    seen: dict[str, set[int]] = {}

    def child():
        seen["child"] = os.sched_getaffinity(0)
        seen["child_kernel"] = _kernel_cpus(threading.get_native_id())

    with affinity.one_cpu() as cpu:
        t = threading.Thread(target=child)
        t.start()
        t.join(timeout=10.0)
        seen["caller"] = _kernel_cpus(threading.get_native_id())
    assert cpu in before
    assert seen == {"child": {cpu}, "child_kernel": {cpu}, "caller": {cpu}}
    assert os.sched_getaffinity(0) == before
    assert _kernel_cpus(threading.get_native_id()) == before


@needs_two_cpus
def test_one_cpu_restores_the_mask_when_the_run_raises():
    """A run that raises inside the block still gives the thread its CPUs back."""
    before = os.sched_getaffinity(0)
    with pytest.raises(RuntimeError), affinity.one_cpu():
        assert len(os.sched_getaffinity(0)) == 1
        raise RuntimeError("the flight failed")
    assert os.sched_getaffinity(0) == before


def test_one_cpu_disabled_pins_nothing():
    """one_cpu(False) yields None and leaves the thread's CPUs alone (the --no-pin-cpu path)."""
    before = os.sched_getaffinity(0)
    with affinity.one_cpu(False) as cpu:
        assert cpu is None
        assert os.sched_getaffinity(0) == before


@needs_two_cpus
def test_workers_claim_cpus_in_turn():
    """Pool worker k runs on the k-th allowed CPU modulo their count, so two workers on two CPUs
    never share one; a worker told None (--no-pin-cpu) pins nothing."""
    cpus = affinity.allowed_cpus()
    claimed = []
    for k in range(len(cpus) + 1):
        affinity.claim_worker_cpu(k)
        with affinity.one_cpu() as cpu:
            claimed.append(cpu)
            assert os.sched_getaffinity(0) == {cpu}
    assert claimed == cpus + cpus[:1]
    affinity.claim_worker_cpu(None)
    with affinity.one_cpu() as cpu:
        assert cpu is None
        assert len(os.sched_getaffinity(0)) == len(cpus)


@needs_two_cpus
def test_one_cpu_goes_on_unpinned_where_the_platform_refuses(monkeypatch):
    """Where setting the affinity fails (a container's policy: OSError), the block still runs,
    told None, and the thread keeps all its CPUs: a flight is never lost to its placement."""
    before = os.sched_getaffinity(0)

    def refuse(pid, cpus):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    ran = []
    with affinity.one_cpu() as cpu:
        ran.append(cpu)
    assert ran == [None]
    assert os.sched_getaffinity(0) == before
