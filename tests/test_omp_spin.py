"""The OpenMP spin cap (chpo_core/_openmp.py) reaches libgomp in every console script, and
a user's own setting is kept.

libgomp prints the settings it read (``OMP_DISPLAY_ENV=VERBOSE``) when torch loads it, so
these tests check what libgomp uses, not only what ``os.environ`` says afterwards.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT_MODULES = sorted({target.split(":")[0] for target in tomllib.loads(
    (ROOT / "pyproject.toml").read_text())["project"]["scripts"].values()})


def _spin_count_read_by_libgomp(module: str, **overrides: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    env.update(overrides, OMP_DISPLAY_ENV="VERBOSE")
    # The module first (as its console script does), then torch if the module did not load it.
    return subprocess.Popen([sys.executable, "-c", f"import {module}; import torch"], env=env,
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _reported(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    found = re.search(r"GOMP_SPINCOUNT = '(\d+)'", out + err)
    assert found, "libgomp printed no GOMP_SPINCOUNT"
    return found.group(1)


def test_every_console_script_caps_the_spin_before_torch_loads() -> None:
    assert "chpo_ros.nodes.policy_node" in SCRIPT_MODULES  # the node whose torch came first
    procs = {module: _spin_count_read_by_libgomp(module) for module in SCRIPT_MODULES}
    reported = {module: _reported(proc) for module, proc in procs.items()}
    assert reported == dict.fromkeys(SCRIPT_MODULES, "1000")


@pytest.mark.parametrize(("overrides", "expected"), [
    ({"GOMP_SPINCOUNT": "300000"}, "300000"),
    ({"GOMP_SPINCOUNT": "12345"}, "12345"),
    ({"OMP_WAIT_POLICY": "ACTIVE"}, "30000000000"),  # libgomp's count for ACTIVE
])
def test_a_users_setting_is_kept(overrides: dict[str, str], expected: str) -> None:
    assert _reported(_spin_count_read_by_libgomp("chpo_core", **overrides)) == expected


def test_nothing_is_set_once_torch_is_loaded() -> None:
    code = ("import os, torch, chpo_core._openmp as m; "
            "print(m.cap_openmp_spin(), os.environ.get('GOMP_SPINCOUNT'))")
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    # chpo_core's own import ran after torch's: it set nothing, and a second call neither.
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["False", "None"]
