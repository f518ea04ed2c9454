"""`offboard compile`: compile the numba kernels ahead of time (`offboard.jit`).

The law's and the plant's hot paths are compiled at their first use and cached on disk; the first
flight after an install pays the compilation (~20 s on a 2-core machine), later ones ~1 s to load
the cache. This command does it now, for every kernel the daemon and the SITL use, and prints how
long it took: run it once after installing (CI does), or let the first run do it.
"""

from __future__ import annotations

import argparse
import sys

import offboard.control.interface  # noqa: F401 (imported: registers the law's warm-up)
import sitl.inner_loop  # noqa: F401 (imported: registers the plant's warm-up)
from offboard.jit import compiled, warm_up


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "compile",
        help="compile the control law's and the SITL's kernels ahead of time (numba cache)",
        description=(
            "Compile (or load from the on-disk cache) every numba kernel the daemon and the "
            "bundled SITL run: the outer law's prediction, rows and shortcuts, PX4's inner loop on "
            "the rotor model, the rigid-body RK4. The first run after an install compiles "
            "(~20 s on 2 cores); later ones load the cache (~1 s). Prints the seconds it took. "
            "With NUMBA_DISABLE_JIT=1 nothing is compiled (the kernels run interpreted)."
        ),
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    seconds = warm_up()
    if compiled():
        print(
            f"offboard compile: kernels compiled or loaded from the cache in {seconds:.1f} s", file=sys.stderr
        )
    else:
        print(
            f"offboard compile: NUMBA_DISABLE_JIT is set: kernels run interpreted ({seconds:.1f} s)",
            file=sys.stderr,
        )
    return 0
