"""Process-wide settings that g3t_ros makes on import (see g3t_ros/__init__.py)."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = "import g3t_ros, numpy; print(numpy._core.multiarray._get_madvise_hugepage())"


@pytest.mark.parametrize("user_value, expected", [(None, "False"), ("1", "True"), ("0", "False")])
def test_numpy_huge_pages_are_off_unless_the_user_asks(user_value, expected):
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    if user_value is not None:
        env["NUMPY_MADVISE_HUGEPAGE"] = user_value
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected


def test_child_processes_inherit_the_setting():
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    child = "import os, subprocess, sys; import g3t_ros; " \
            "print(subprocess.run([sys.executable, '-c', 'import numpy; print(numpy._core.multiarray._get_madvise_hugepage())'], " \
            "capture_output=True, text=True).stdout.strip())"
    out = subprocess.run([sys.executable, "-c", child], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
