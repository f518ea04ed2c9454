"""The one switch between compiled and interpreted hot paths: `njit`.

The plant's and the law's inner arithmetic (scalar code over floats and small float64 arrays) is
written once, in plain Python, and compiled by numba (nopython mode, the on-disk cache so that a
compilation is paid once per install). The same source runs
interpreted for debugging with ``NUMBA_DISABLE_JIT=1`` (numba then hands back the Python function
itself); `tests/sitl/test_kernels.py` checks that both give the same outputs.

Compiled: the px4-sih inner loop (`sitl.px4_sih`), the rigid plant's RK4 and step
(`sitl.dynamics.rigid`), the gyro (`sitl.sensors`), the actuators' limits, SIH's damper and drag,
and the rotor model's whole inner step, several a call on the rigid plant (`sitl.plant_kernels`),
PX4's attitude controller (`offboard.control.baselines.px4`), the offset-free law's state update
and prediction and its whole step when no traffic is near (`offboard.control.lag_kernel`), the
outer law's rows and shortcuts (`offboard.control.rows`), the exact projection's loops
(`offboard.control.qp_kernels`), the attitude setpoint (`offboard.control.setpoint`,
`offboard.frames.rotmat_elements_to_quat`), other aircraft's prediction, right-of-way offset,
rows and smoother (`offboard.control.traffic`), the EKF2 error model (`sitl.ekf2_model`), the SITL's
state streams' MAVLink framing (`sitl.telemetry_kernels`) and the polygon distance
(`offboard.geometry`).

Kept to IEEE semantics (no ``fastmath``) and Python's error model (a division by zero raises), so
that a compiled kernel computes what its source says, operation for operation.

The GIL is kept while a kernel runs (no ``nogil``): a kernel is a few microseconds, and releasing
the GIL for it would offer the interpreter to the other thread at every call (with the SITL in a
thread of the daemon's process, ``offboard sim`` in lockstep, the two ends alternate anyway, so
there is nothing to run in parallel).

numba is imported, and every kernel handed to it, at the first call of any kernel: importing numba
costs ~0.6 s, which a command that flies nothing (``offboard check``, ``--help``) should not pay.
A program that flies calls `warm_up()` before it flies: the first call of a kernel compiles it
(several seconds after an install, the cache then written) or loads it from the cache (~1 s for
all of them, LLVM's start), and neither may fall into a control loop (a 1.5 s stall is a
telemetry-loss failsafe). The daemon and the SITL warm up as they start; ``offboard compile``
fills the cache ahead of time.
Each kernel's name is then rebound to numba's dispatcher in its own module and in every module of
the project that imported it (so kernels calling kernels see compiled functions, and a call from
the law costs the dispatcher alone); a reference held elsewhere (a test's ``from m import
kernel`` taken before) goes through the thin `_Lazy` forwarder, one Python call more."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

_PENDING: list[_Lazy] = []
#: the packages whose modules get their imported kernels rebound to the compiled dispatchers
_PACKAGES = ("offboard", "sitl")
_WARMERS: list[Callable[[], None]] = []
_WARM: set[Callable[[], None]] = set()


class _Lazy:
    # A kernel not yet handed to numba; the first call of any kernel hands them all over.
    __slots__ = ("__doc__", "__name__", "__wrapped__", "_compiled", "py_func")

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.py_func = fn
        self.__name__ = fn.__name__
        self.__doc__ = fn.__doc__
        self.__wrapped__ = fn
        self._compiled: Callable[..., Any] | None = None

    def __call__(self, *args: Any) -> Any:
        c = self._compiled
        if c is None:
            _bind_all()
            c = self._compiled
            assert c is not None
        return c(*args)


def _bind_all() -> None:
    # lazy: numba's import (~0.6 s) is paid by the first kernel call, not by every command
    import numba

    for k in _PENDING:
        if k._compiled is None:
            k._compiled = numba.njit(cache=True)(k.py_func)
    # module globals that name a kernel: its own module's, and every module of the project that
    # imported one (`from offboard.control.lag_kernel import predict_kernel`), so that a call
    # from there costs the dispatcher alone, not the forwarder too
    spaces = {id(k.py_func.__globals__): k.py_func.__globals__ for k in _PENDING}
    for name, mod in list(sys.modules.items()):
        if name.split(".", 1)[0] in _PACKAGES and mod is not None:
            spaces.setdefault(id(mod.__dict__), mod.__dict__)
    for g in spaces.values():
        for name, value in list(g.items()):
            if isinstance(value, _Lazy) and value._compiled is not None:
                g[name] = value._compiled


def njit(fn: F) -> F:
    """Compile `fn` with numba in nopython mode (cached on disk), at first use."""
    lazy = _Lazy(fn)
    _PENDING.append(lazy)
    return cast(F, lazy)


def warmer(fn: Callable[[], None]) -> Callable[[], None]:
    """Register `fn` (no arguments) as a warm-up: it calls its module's kernels the way flight
    does (the same argument types), so that `warm_up()` compiles or loads them ahead of time."""
    _WARMERS.append(fn)
    return fn


#: modules whose kernels a first run compiles in a second process, beside the others (the
#: projection's loops: ~45 % of all the compilation, and no other warm-up calls them)
_SPLIT = ("offboard.control.qp", "offboard.control.rows")
#: the modules that define those kernels (whose cache entries say whether this is a first run)
_SPLIT_KERNELS = ("offboard.control.qp_kernels", "offboard.control.rows")
_CHILD_ENV = "OFFBOARD_JIT_SPLIT_CHILD"


def warm_up() -> float:
    """Run every registered warm-up not yet run in this process (those of the modules imported
    so far); returns the seconds it took. Cheap once done. The first run after an install
    compiles everything (~50 s on one core of the development machine): when the `_SPLIT`
    modules' kernels are not in the cache yet, a second process compiles them at the same time
    (the cache is shared), and this one then loads them from it."""
    t0 = time.perf_counter()
    child = _start_split() if compiled() else None
    try:
        for fn in list(_WARMERS):
            if fn not in _WARM and (child is None or fn.__module__ not in _SPLIT):
                fn()
                _WARM.add(fn)
    finally:
        if child is not None:
            try:
                child.wait(timeout=600)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
    for fn in list(_WARMERS):
        if fn not in _WARM:
            fn()
            _WARM.add(fn)
    return time.perf_counter() - t0


def _start_split() -> subprocess.Popen[bytes] | None:
    """The second compiling process of a first run (see `warm_up`), or None when the `_SPLIT`
    modules are not imported here, their warm-ups have run, or their kernels are cached."""
    if os.environ.get(_CHILD_ENV):
        return None  # this is the second process: it compiles, it does not split again
    mods = [m for m in _SPLIT if m in sys.modules]
    pending = [fn for fn in _WARMERS if fn not in _WARM and fn.__module__ in mods]
    if not pending:
        return None
    _bind_all()
    try:
        cold = any(
            not os.path.exists(k._compiled._cache._cache_file._index_path)  # type: ignore[attr-defined]
            for k in _PENDING
            if k.py_func.__module__ in _SPLIT_KERNELS and k._compiled is not None
        )
    except AttributeError:  # numba's cache layout is not what this expects: compile here
        return None
    if not cold:
        return None
    code = "import importlib, sys\nfor m in sys.argv[1:]: importlib.import_module(m)\nfrom offboard.jit import warm_up\nwarm_up()"
    env = dict(os.environ, **{_CHILD_ENV: "1"})
    return subprocess.Popen(
        [sys.executable, "-c", code, *mods], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env
    )


def compiled() -> bool:
    """True when kernels are compiled (False under ``NUMBA_DISABLE_JIT=1``)."""
    return os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")
