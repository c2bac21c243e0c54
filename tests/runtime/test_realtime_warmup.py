"""A realtime loop must not meet a lazy allocation of the numerical libraries.

OpenBLAS maps a 32 MB buffer on a thread's first matrix product; under
``mlockall(MCL_FUTURE)`` the kernel populates it at once, 11-18 ms on this machine. An
8-joint realtime session met it mid-run, in the cycle of its first envelope QP solve
(a 17-19 ms cycle, then an OVER_SPEED fault). :func:`realtime_os` maps it before the
lock (:func:`warm_numerics`). Watched without timing anything: the locked memory
(``VmLck``) must not grow by the buffer at the first product inside the block.

Each case runs in a fresh interpreter: the test process has long done its first
product, so the buffer would be there already and nothing could fail.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

#: the first product inside the block, and what it added to the locked memory (kB)
_CHILD = """
import sys
import numpy as np
from exo_hil.runtime import clock

def locked_kb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmLck:"):
                return int(line.split()[1])
    return None

if sys.argv[1] == "broken":  # the mutation: no warm-up before the lock
    clock.warm_numerics = lambda: None
g = np.random.default_rng(0).random((32, 16))
pg = g.T / 2.0  # a transposed operand, as the QP's G P^-1 G^T
with clock.realtime_os("master", priority=0, lock_memory=True, affinity=False,
                       warn=lambda line: None) as applied:
    before = locked_kb()
    if "mlockall" not in applied or before is None:
        print("unlocked")
        raise SystemExit(0)
    h = g @ pg
    print(locked_kb() - before)
"""

_BUFFER_KB = 16 * 1024  # OpenBLAS's is 32 MB; anything near it is the lazy mapping


def _growth_kb(variant: str) -> int:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, variant],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout.strip()
    if out == "unlocked":
        pytest.skip("mlockall is not permitted here (or no VmLck in /proc/self/status)")
    return int(out)


def test_the_first_matrix_product_in_a_locked_loop_maps_no_new_memory() -> None:
    broken = _growth_kb("broken")
    if broken < _BUFFER_KB:
        pytest.skip(f"this BLAS maps no lazy buffer at its first product ({broken} kB)")
    assert _growth_kb("warmed") < 1024, "the loop's first product mapped (and locked) memory"
