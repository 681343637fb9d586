"""G3T as published (g3t-paper/g3t, ``vggt/models/g3t.py``): VGGT with its point head predicting
in the first image's gravity frame G1 (the chunk's world, y down) and its camera head replaced
by two of the same architecture:

  local_pose_enc (B, S, 6), ``local_camera_head``, encoding ``noT_quaR_FoV``: quaternion
      (q_x, q_y, q_z, q_w) of the gravity-to-camera rotation g2c = R_cam_grav, then fov_h, fov_w
      in radians;
  global_pose_enc (B, S, 5), ``global_camera_head``, encoding ``absT_quaRy_noFoV``:
      (t_x, t_y, t_z, q_y, q_w) of w2g = T_grav_world, world = G1, with the rotation the
      quaternion (0, q_y, 0, q_w) about gravity.

Neither head applies an activation: VGGT's ``activate_pose`` slices the 9-D layout ([:3], [3:7],
[7:]), so for 6-D and 5-D encodings its field-of-view ReLU acts on an empty slice.
"""
from __future__ import annotations

from g3t_ros.model.vggt import GeometryNetwork

# Indices into VGGT's 9-D encoding (t 0:3, q xyzw 3:7, fov 7:9) each G3T head starts from.
LOCAL_FROM_VGGT = (3, 4, 5, 6, 7, 8)     # q_x, q_y, q_z, q_w, fov_h, fov_w
GLOBAL_FROM_VGGT = (0, 1, 2, 4, 6)       # t_x, t_y, t_z, q_y, q_w


class G3T(GeometryNetwork):
    kind = "g3t"
    camera_heads = {"local_camera_head": ("local_pose_enc", len(LOCAL_FROM_VGGT), None),
                    "global_camera_head": ("global_pose_enc", len(GLOBAL_FROM_VGGT), None)}
