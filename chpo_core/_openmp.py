"""Caps how long torch's idle OpenMP threads spin before they sleep, before torch loads.

torch runs its CPU kernels on libgomp's thread pool, whose idle threads spin 300,000 times
before they sleep. On a machine whose cores other processes also use (a sweep, a robot's
nodes, a second training), the spinning takes the cores from the thread that has work: the
demo's 2-thread training beside two single-thread trainings ran at about 40 env steps/s with
libgomp's default and 619 with a spin of 1,000 (``benchmarks/bench_omp_wait.py``,
docs/speed.md, "Sharing the cores"). The spin count changes no arithmetic.

libgomp reads its settings once, when torch loads it, so this runs first in ``chpo_core``,
``chpo_ros`` and ``sim_nodes`` (each package's ``__init__``), and does nothing when torch is
already loaded or the user set ``GOMP_SPINCOUNT`` or ``OMP_WAIT_POLICY``.
"""

from __future__ import annotations

import os
import sys

SPIN_COUNT = "1000"
"""``GOMP_SPINCOUNT`` set when the user set neither it nor ``OMP_WAIT_POLICY``."""


def cap_openmp_spin() -> bool:
    """Set ``GOMP_SPINCOUNT`` for libgomp if it can still take effect; returns whether it did."""
    if "torch" in sys.modules:  # libgomp has read its settings already
        return False
    if "GOMP_SPINCOUNT" in os.environ or "OMP_WAIT_POLICY" in os.environ:
        return False
    os.environ["GOMP_SPINCOUNT"] = SPIN_COUNT
    return True


cap_openmp_spin()
