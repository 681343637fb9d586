"""Process-wide settings of g3t_ros executables (g3t_ros.allocator): numpy huge pages off and
freed memory kept for reuse; the library itself changes nothing on import."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

HUGEPAGES = "numpy._core.multiarray._get_madvise_hugepage()"
PROBE = f"import sys, numpy; import g3t_ros.allocator as a; before = {HUGEPAGES}; " \
        f"sys.argv[1] == 'tune' and a.tune_process(); print(before, {HUGEPAGES})"


def _env_without_hugepage_setting() -> dict:
    return {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}


def _probe(mode: str, env: dict) -> str:
    return subprocess.run([sys.executable, "-c", PROBE, mode], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_importing_the_library_leaves_numpy_huge_pages_as_they_were():
    assert _probe("import", _env_without_hugepage_setting()) == "True True"  # numpy's default


@pytest.mark.parametrize("user_value, expected", [(None, "True False"), ("1", "True True"), ("0", "False False")])
def test_executables_turn_numpy_huge_pages_off_unless_the_user_asks(user_value, expected):
    env = _env_without_hugepage_setting()
    if user_value is not None:
        env["NUMPY_MADVISE_HUGEPAGE"] = user_value
    assert _probe("tune", env) == expected


def test_child_processes_of_an_executable_inherit_the_setting():
    child = "import subprocess, sys; from g3t_ros.allocator import ordinary_pages; ordinary_pages(); " \
            f"print(subprocess.run([sys.executable, '-c', 'import numpy; print({HUGEPAGES})'], " \
            "capture_output=True, text=True).stdout.strip())"
    out = subprocess.run([sys.executable, "-c", child], env=_env_without_hugepage_setting(), capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "False"


def test_release_free_heap_returns_freed_memory_to_the_kernel():
    code = ("import ctypes, numpy as np; from g3t_ros.allocator import keep_freed_memory, release_free_heap; "
            "from g3t_ros.bench.soak import rss_mb; keep_freed_memory(); "
            "blocks = [np.ones(2**20) for _ in range(20)]; del blocks; kept = rss_mb(); release_free_heap(); "
            "print(kept - rss_mb())")
    env = _env_without_malloc_settings()
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    # 20 freed 8 MiB blocks (168 MB, under the 256 MiB trim threshold) stay resident until trimmed
    assert float(out.stdout) > 120, out.stdout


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
