"""g3t_ros: gravity-aligned 3-D mapping from camera streams (G3T / G3T-Long) for ROS 2.

Layout: pure-Python libraries that know nothing of ROS (geometry, io, synth, backends,
model, mapping, eval) and thin ROS 2 adapters in ``g3t_ros.ros``.

numpy asks the kernel for transparent huge pages on large arrays (``NUMPY_MADVISE_HUGEPAGE``).
Under the common THP setting ``defrag=madvise`` each fresh ~100 MB chunk array then waits for
memory compaction: 0.1-3 s of kernel time per 25-frame chunk measured here, against 0.05 s with
ordinary pages.  The arrays of a chunk live for one chunk, so g3t_ros turns it off (for numpy
imported after g3t_ros, and for child processes) unless ``NUMPY_MADVISE_HUGEPAGE`` is set.
"""
import os as _os

_os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")

__version__ = "0.1.0"
