"""Geometry core (no ROS, no torch): Sim(3) / Sim_y(3), Procrustes, robust pointmap alignment, gravity.

``simy3`` holds the Sim_y(3) group on parameter arrays (the pose graph's values), vectorised.

Transforms are named ``T_dst_src`` (``x_dst = s R x_src + t``); gravity frames are OpenCV-style
with y pointing down along gravity.
"""
from g3t_ros.geometry import simy3
from g3t_ros.geometry.align import AlignmentDiagnostics, AlignmentResult, align_pointmaps
from g3t_ros.geometry.errors import (
                                     DegenerateInputError,
                                     GeometryError,
                                     InsufficientPointsError,
                                     NonFiniteInputError,
                                     ShapeMismatchError,
)
from g3t_ros.geometry.gravity import (
                                     R_grav_cam_from_down,
                                     R_grav_cam_from_up,
                                     roll_pitch_of,
                                     rotation_error_deg,
                                     up_from_accel,
)
from g3t_ros.geometry.procrustes import Moments, ga_procrustes, procrustes
from g3t_ros.geometry.sim3 import Sim3, SimY3, skew
from g3t_ros.geometry.simy3 import rot_y, yaw_of

__all__ = [
    "AlignmentDiagnostics", "AlignmentResult", "DegenerateInputError", "GeometryError",
    "InsufficientPointsError", "Moments", "NonFiniteInputError", "R_grav_cam_from_down",
    "R_grav_cam_from_up", "ShapeMismatchError", "Sim3", "SimY3", "align_pointmaps", "ga_procrustes",
    "procrustes", "roll_pitch_of", "rot_y", "rotation_error_deg", "simy3", "skew", "up_from_accel",
    "yaw_of",
]
