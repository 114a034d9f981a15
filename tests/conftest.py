"""Test setup for the whole test run: a private, loopback-only ROS 2 environment.

Every process that may start rclpy (this pytest process, its xdist workers and any
subprocess a test starts) must run with

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: discovery never leaves the machine;
* a ``ROS_DOMAIN_ID`` private to the test: tests running at the same time (xdist workers)
  never share a domain, and consecutive tests use different domains so that a participant
  left over from one test is not discovered by the next;
* ``ROS_LOG_DIR`` in a temporary folder.

The variables are set in ``os.environ`` when this module is imported, so they hold for the
whole test run, including code that runs at collection time; the autouse fixture
``_private_ros_domain`` then gives each test its own domain id. Subprocesses should be
started with :func:`ros_subprocess_env` (or the ``ros_env`` fixture), which returns the
environment of the current test.
"""

from __future__ import annotations

import atexit
import itertools
import os
import random
import shutil
import tempfile
from collections.abc import Callable

import pytest

# Domain ids 1..101 (0 is everyone's default; ids above 101 collide with ephemeral ports on
# Linux for participant indices > 0).
_MIN_DOMAIN, _MAX_DOMAIN = 1, 101
_NUM_DOMAINS = _MAX_DOMAIN - _MIN_DOMAIN + 1


def _worker_index() -> tuple[int, int]:
    """(index, count) of this pytest-xdist worker; (0, 1) without xdist."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    try:
        index = int(worker.removeprefix("gw"))
    except ValueError:
        index = 0
    return index, max(count, 1)


_WORKER, _NUM_WORKERS = _worker_index()
# One random base per test run (xdist workers share it through the env of the controller),
# so that two test runs on the same machine are unlikely to collide either.
_BASE = int(os.environ.setdefault("CHPO_TEST_DOMAIN_BASE", str(random.randrange(_NUM_DOMAINS))))
_test_counter = itertools.count()


def _domain_for(test_index: int) -> int:
    """Domain of the ``test_index``-th test on this worker: workers take disjoint residues."""
    slot = _WORKER + _NUM_WORKERS * test_index
    return _MIN_DOMAIN + (_BASE + slot) % _NUM_DOMAINS


def _make_log_dir() -> str:
    path = tempfile.mkdtemp(prefix="chpo-roslog-")
    if not os.environ.get("CHPO_KEEP_ROS_LOGS"):
        atexit.register(shutil.rmtree, path, True)
    return path


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
os.environ["ROS_DOMAIN_ID"] = str(_domain_for(next(_test_counter)))
# Each worker gets its own log folder (a caller's ROS_LOG_DIR is only a parent for it).
_parent_log_dir = os.environ.get("ROS_LOG_DIR")
if _parent_log_dir and os.path.isdir(_parent_log_dir):
    os.environ["ROS_LOG_DIR"] = tempfile.mkdtemp(prefix="pytest-", dir=_parent_log_dir)
else:
    os.environ["ROS_LOG_DIR"] = _make_log_dir()


def ros_subprocess_env(**overrides: str) -> dict[str, str]:
    """Environment for a subprocess that starts rclpy, as the current test sees it.

    It carries the test's private ``ROS_DOMAIN_ID``, ``ROS_LOG_DIR`` and loopback-only
    discovery, plus the ROS wheels' bootstrap variables (``LD_LIBRARY_PATH``) this
    interpreter was started with. ``overrides`` are applied last, except that discovery
    stays ``LOCALHOST``.
    """
    env = dict(os.environ)
    env.update(overrides)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture(autouse=True)
def _private_ros_domain(monkeypatch: pytest.MonkeyPatch) -> int:
    """Give every test its own ROS domain id (read by ``rclpy.init`` and subprocesses)."""
    domain = _domain_for(next(_test_counter))
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return domain


@pytest.fixture
def ros_domain_id(_private_ros_domain: int) -> int:
    """The private ROS domain id of the current test."""
    return _private_ros_domain


@pytest.fixture
def ros_env() -> Callable[..., dict[str, str]]:
    """Factory for subprocess environments: ``ros_env(FOO="1") -> dict``."""
    return ros_subprocess_env
