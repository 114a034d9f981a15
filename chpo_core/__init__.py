"""chpo_core: constrained hybrid-action tasks and algorithms, with no ROS dependency.

Importing this package registers the Gymnasium ids ``chpo/Moving-v0``, ``chpo/Sliding-v0``,
``chpo/HardMove-v0`` and ``chpo/Parking-v0``.

Importing it first caps the spin of torch's OpenMP threads, unless the user set it
(:mod:`chpo_core._openmp`).
"""

from chpo_core import _openmp  # noqa: F401  (before anything loads torch)
from chpo_core.tasks import TASK_NAMES, HybridVectorEnv, make_task

__all__ = ["TASK_NAMES", "HybridVectorEnv", "make_task"]

from chpo_core import gym_envs as _gym_envs

_gym_envs.register_envs()
