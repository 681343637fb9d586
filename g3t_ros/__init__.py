"""g3t_ros: gravity-aligned 3-D mapping from camera streams (G3T / G3T-Long) for ROS 2.

Layers, each importing only those below it: ``frame``, ``chunk``, ``counting``, ``allocator``;
``geometry``; ``io``; ``model``, ``synth``; ``backends``; ``inference``, ``mapping``; ``eval``;
``ros`` (the ROS 2 adapters); ``bench``, ``cli`` (the executables).  Only executables change
process-wide settings (``g3t_ros.allocator``).
"""

__version__ = "0.1.0"
