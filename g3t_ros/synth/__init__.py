"""Synthetic TUM-style RGB-D sequences with exact ground truth (``g3t synth``).

A textured box room rendered by exact ray casting along a smooth hand-held-like loop, with a
TUM Kinect-style accelerometer.  ``render_sequence(SynthConfig(...))`` gives the sequence in
memory (frames rendered on access); ``write_tum_folder(seq, out_dir)`` writes the TUM folder.
``SynthConfig.sensor`` picks what the camera does to the exact images (``sensor.SensorModel``:
the exact sensor by default, or a Kinect v1; ``sensor_config("kinect", ...)`` with its
accelerometer); ``FAST_PATH`` makes the path as fast as TUM freiburg1_rpy's, ``RPY_LIKE`` adds
its scene depths and frame rate.
"""
from g3t_ros.synth.config import FAST_PATH, KINECT_FIELDS, RPY_LIKE, SynthConfig, sensor_config
from g3t_ros.synth.sensor import EXACT, KINECT, SENSORS, SensorModel
from g3t_ros.synth.sequence import SyntheticSequence, benchmark_render, render_sequence
from g3t_ros.synth.tum_writer import write_tum_folder

__all__ = ["EXACT", "FAST_PATH", "KINECT", "KINECT_FIELDS", "RPY_LIKE", "SENSORS", "SensorModel", "SynthConfig",
           "SyntheticSequence", "benchmark_render", "render_sequence", "sensor_config", "write_tum_folder"]
