"""chpo_core caps OpenMP's spin before torch loads, and leaves a user's own setting alone."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = ("import os, chpo_core, torch; "
         "print(os.environ.get('GOMP_SPINCOUNT'), os.environ.get('OMP_WAIT_POLICY'))")


def _imported_env(**overrides: str) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    env.update(overrides)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                         text=True, check=True)
    return out.stdout.strip()


def test_import_caps_the_spin_count_by_default() -> None:
    assert _imported_env() == "1000 None"


@pytest.mark.parametrize(("overrides", "expected"), [
    ({"GOMP_SPINCOUNT": "300000"}, "300000 None"),
    ({"OMP_WAIT_POLICY": "ACTIVE"}, "None ACTIVE"),
])
def test_a_users_setting_is_kept(overrides: dict[str, str], expected: str) -> None:
    assert _imported_env(**overrides) == expected
