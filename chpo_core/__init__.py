"""chpo_core: constrained hybrid-action tasks and algorithms, with no ROS dependency.

Importing this package registers the Gymnasium ids ``chpo/Moving-v0``, ``chpo/Sliding-v0``,
``chpo/HardMove-v0`` and ``chpo/Parking-v0``.

Importing it also caps how long torch's idle OpenMP threads spin before they sleep
(``GOMP_SPINCOUNT=1000``; libgomp's default is 300,000), unless the environment already sets
``GOMP_SPINCOUNT`` or ``OMP_WAIT_POLICY``. On a machine whose cores other processes also use
(a sweep, a robot's nodes, a second training), long-spinning threads take the cores from the
thread that has work: the demo's 2-thread training beside two single-thread trainings ran at
about 40 env steps/s with libgomp's default and 619 with the cap; alone the cap measured
0.82-1.02 of the default (``benchmarks/bench_omp_wait.py``, docs/speed.md). The spin count
changes no arithmetic. It acts only if torch is not yet imported.
"""

import os as _os

if "GOMP_SPINCOUNT" not in _os.environ and "OMP_WAIT_POLICY" not in _os.environ:
    _os.environ["GOMP_SPINCOUNT"] = "1000"

from chpo_core.tasks import TASK_NAMES, HybridVectorEnv, make_task

__all__ = ["TASK_NAMES", "HybridVectorEnv", "make_task"]

from chpo_core import gym_envs as _gym_envs

_gym_envs.register_envs()
