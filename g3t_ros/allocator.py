"""Process-wide memory settings for g3t_ros executables, which handle megabyte-sized buffers at
30 Hz.  Only executables apply them (the ``g3t`` command, the nodes, benchmark child processes):
importing the library changes nothing.  ``tune_process`` applies both settings below.

**numpy huge pages.**  numpy asks the kernel for transparent huge pages on large arrays
(``NUMPY_MADVISE_HUGEPAGE``).  Under the common THP setting ``defrag=madvise`` each fresh
~100 MB chunk array then waits for memory compaction: 0.1-3 s of kernel time per 25-frame chunk
measured here, against 0.05 s with ordinary pages.  The arrays of a chunk live for one chunk, so
``ordinary_pages`` turns it off (for this process and its children) unless the user has set
``NUMPY_MADVISE_HUGEPAGE``.

**glibc malloc.**
By default glibc serves each allocation over its dynamic mmap threshold (128 KiB at first) from
fresh pages and gives freed memory back to the kernel, so every 1 MB image taken from DDS,
every bag chunk read and every per-frame depth array faults its pages in again (one fault per
4 KiB page, plus zeroing).  ``keep_freed_memory`` serves allocations up to 32 MiB (glibc's
largest threshold) from the heap and keeps up to 256 MiB of freed heap for reuse.

Measured here: a subscriber taking 300 colour + 300 depth images and 900 IMU messages had
285,000 page faults and 1.6-1.8 CPU-s, against 18,000 and 1.1-1.2 CPU-s with these settings;
reading and converting a 1 GB ROS 1 bag took 1.5-1.8 against 1.0-1.3 CPU-s.  The price is
resident memory: up to 256 MiB of freed heap stays mapped.

Settings that the user made (``GLIBC_TUNABLES`` with ``glibc.malloc``, ``MALLOC_MMAP_THRESHOLD_``,
``MALLOC_TRIM_THRESHOLD_``) are left alone, and so is any C library other than glibc.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os

import numpy as np

MMAP_THRESHOLD_BYTES = 32 * 2**20  # glibc's maximum on 64-bit
TRIM_THRESHOLD_BYTES = 256 * 2**20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameters, <malloc.h>
USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
HUGEPAGE_VARIABLE = "NUMPY_MADVISE_HUGEPAGE"


def tune_process() -> None:
    """What every g3t_ros executable calls first: ``ordinary_pages`` and ``keep_freed_memory``."""
    ordinary_pages()
    keep_freed_memory()


def ordinary_pages() -> bool:
    """numpy without huge-page advice, here and in child processes, unless the user set
    ``NUMPY_MADVISE_HUGEPAGE``; True when the advice is off."""
    if os.environ.setdefault(HUGEPAGE_VARIABLE, "0").strip() != "0":
        return False
    np._core.multiarray._set_madvise_hugepage(False)
    return True


@functools.cache
def _libc():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


def user_has_settings(environ=os.environ) -> bool:
    return any(name in environ for name in USER_SETTINGS) or "glibc.malloc" in environ.get("GLIBC_TUNABLES", "")


def keep_freed_memory() -> bool:
    """Apply the settings above to this process; True when applied, False when the user has
    their own or the C library is not glibc."""
    mallopt = getattr(_libc(), "mallopt", None)
    if user_has_settings() or mallopt is None:
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


def release_free_heap() -> None:
    """Hand the C heap's free pages back to the kernel (glibc ``malloc_trim``; a no-op elsewhere).
    Long-running mappers call it after each chunk: inserting its cloud and a batch solve's map
    merge allocate and free map-sized temporaries, which glibc would otherwise keep resident (in
    the 2,000-keyframe soak resident memory grew 1.12-1.37x with the live heap flat)."""
    trim = getattr(_libc(), "malloc_trim", None)
    if trim is not None:
        trim(0)
