"""Process-wide settings: numpy huge pages (made on import, g3t_ros/__init__.py) and the malloc
settings of g3t_ros executables (g3t_ros.allocator)."""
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


FAULTS = """
import resource, sys
from g3t_ros.allocator import keep_freed_memory
applied = keep_freed_memory() if sys.argv[1] == "tuned" else False
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image
raw = [serialize_message(Image(height=480, width=640, encoding="rgb8", step=1920, data=bytes(921_600))),
       serialize_message(Image(height=480, width=640, encoding="32FC1", step=2560, data=bytes(1_228_800)))]
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(100):  # a colour and a depth image taken per frame, as the inference node does
    for data in raw:
        msg = deserialize_message(data, Image)
print(applied, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _page_faults(mode: str, env: dict) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", FAULTS, mode], env=env, capture_output=True, text=True, check=True)
    applied, faults = out.stdout.split()
    return applied, int(faults)


def _env_without_malloc_settings() -> dict:
    from g3t_ros.allocator import USER_SETTINGS

    return {k: v for k, v in os.environ.items() if k not in USER_SETTINGS and k != "GLIBC_TUNABLES"}


def test_taken_images_reuse_freed_memory_instead_of_faulting_in_fresh_pages():
    env = _env_without_malloc_settings()
    applied, tuned = _page_faults("tuned", env)
    _, default = _page_faults("default", env)
    assert applied == "True"
    # 200 images of 0.9-1.2 MB: by default their buffers fault in ~50,000 fresh pages (measured
    # 56,000); reused heap needs almost none (measured 300)
    assert default > 20_000, default
    assert tuned < default / 10, (tuned, default)


@pytest.mark.parametrize("name, value", [("MALLOC_TRIM_THRESHOLD_", "131072"),
                                         ("GLIBC_TUNABLES", "glibc.malloc.mmap_threshold=131072")])
def test_the_users_malloc_settings_are_kept(name, value):
    env = dict(_env_without_malloc_settings(), **{name: value})
    applied, _ = _page_faults("tuned", env)
    assert applied == "False"
