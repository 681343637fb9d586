"""glibc malloc settings for g3t_ros executables, which handle megabyte-sized buffers at 30 Hz.

By default glibc serves each allocation over its dynamic mmap threshold (128 KiB at first) from
fresh pages and gives freed memory back to the kernel, so every 1 MB image taken from DDS,
every bag chunk read and every per-frame depth array faults its pages in again (one fault per
4 KiB page, plus zeroing).  ``keep_freed_memory`` serves allocations up to 32 MiB (glibc's
largest threshold) from the heap and keeps up to 256 MiB of freed heap for reuse.

Measured here: a subscriber taking 300 colour + 300 depth images and 900 IMU messages had
285,000 page faults and 1.6-1.8 CPU-s, against 18,000 and 1.1-1.2 CPU-s with these settings;
reading and converting a 1 GB ROS 1 bag took 1.5-1.8 against 1.0-1.3 CPU-s.  The price is
resident memory: up to 256 MiB of freed heap stays mapped.

Executables call it at start (the ``g3t`` command, the nodes, the player).  Settings that the
user made (``GLIBC_TUNABLES`` with ``glibc.malloc``, ``MALLOC_MMAP_THRESHOLD_``,
``MALLOC_TRIM_THRESHOLD_``) are left alone, and so is any C library other than glibc.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

MMAP_THRESHOLD_BYTES = 32 * 2**20  # glibc's maximum on 64-bit
TRIM_THRESHOLD_BYTES = 256 * 2**20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameters, <malloc.h>
USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")


def user_has_settings(environ=os.environ) -> bool:
    return any(name in environ for name in USER_SETTINGS) or "glibc.malloc" in environ.get("GLIBC_TUNABLES", "")


def keep_freed_memory() -> bool:
    """Apply the settings above to this process; True when applied, False when the user has
    their own or the C library is not glibc."""
    if user_has_settings():
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
