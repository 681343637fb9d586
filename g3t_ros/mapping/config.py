"""The mapper's parameters (also the mapper node's; see ``g3t_ros.settings``)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from g3t_ros.mapping.alignment import AlignmentLimits
from g3t_ros.mapping.grid import GridConfig
from g3t_ros.settings import at_least, flat_values, from_flat, non_negative, one_of, positive, setting, validate

ROBUST_KERNELS = ("cauchy", "huber", "tukey", "geman_mcclure")  # the pose graph's M-estimators

FIX_SCALE = {"auto": None, "true": True, "false": False}


@dataclass
class MapperConfig:
    """Mapper parameters (also the mapper node's parameters; see ``g3t_ros.settings``).

    ``align_store_max_mb``: over the budget, chunks older than the newest two sequential ones are
    thinned (see ``chunk_store``); ``align_translation`` "cameras" is better when the camera
    mostly rotates in place (e.g. freiburg1_rpy) and worse on hand-held paths that translate.
    ``grid``: the occupancy grid's parameters (``g3t_ros.mapping.grid``), flat names ``grid_*``.
    """

    mode: str = setting("auto", "Pose graph: ga (Sim_y(3), 5 DoF, GA-Procrustes), sim3 (Sim(3), 7 DoF, "
                        "Procrustes) or auto (ga for gravity chunks, sim3 for camera chunks; fixed by the first "
                        "accepted chunk).", one_of("ga", "sim3", "auto"))
    fix_scale: str = setting("auto", "Hold every chunk's scale at 1 (4-DoF / 6-DoF graphs): true, false, or auto "
                             "(for metric chunks).", one_of(*FIX_SCALE))
    voxel_size: float = setting(0.02, "Voxel edge of the fused map (map metres).", positive)
    map_conf_rel: float = setting(0.5, "A pixel enters the map when conf > max(map_conf_min, map_conf_rel x the "
                                  "median positive conf of its chunk).", non_negative)
    map_conf_min: float = setting(0.0, "Absolute confidence floor for map pixels.", non_negative)
    align_stride: int = setting(4, "Pixel-grid subsampling of the chunk pointmaps used for alignment (the mapper "
                                "node's counts received pixels: its 1 with transport_stride 4 is 4 here).",
                                at_least(1))
    align_store_max_mb: float = setting(256.0, "Memory budget (MiB) of the stored alignment pointmaps; over it, "
                                        "old chunks are thinned (duplicate frames, then pixels, then frames; "
                                        "counted); 0 = keep all.", non_negative)
    align_conf_rel: float = setting(0.1, "Alignment keeps pixels with conf above this fraction of the median.",
                                    non_negative)
    align_huber_delta: float = setting(0.1, "Huber threshold of the IRLS alignment (metres; the chunk's own units "
                                       "for non-metric backends).", positive)
    align_min_points: int = setting(200, "Fewest valid shared points for an alignment to be accepted.", at_least(3))
    align_min_inlier_fraction: float = setting(0.3, "Smallest inlier fraction for an alignment to be accepted.",
                                               non_negative)
    align_max_residual_rel: float = setting(0.1, "Largest residual RMS / point spread for an alignment to be "
                                            "accepted.", positive)
    align_translation: str = setting("points", "Translation of a chunk alignment: points (the points' centroid, "
                                     "the paper's Algorithm 1/2) or cameras (the centre of the shared cameras, so a "
                                     "gravity tilt between chunks pivots about the cameras; for cameras that mostly "
                                     "rotate in place).", one_of("points", "cameras"))
    sigma_floor: float = setting(1e-3, "Smallest edge noise sigma of the pose graph.", positive)
    sigma_reference_points: int = setting(1000, "Point count at which an edge gets its diagnostic sigma.",
                                          at_least(1))
    loop_kernel: str = setting("cauchy", "Robust kernel of edges touching a loop chunk (a GTSAM M-estimator).",
                               one_of(*ROBUST_KERNELS))
    loop_kernel_param: float = setting(3.0, "Parameter of the loop kernel (whitened units).", positive)
    batch_after_loop: bool = setting(True, "Full batch Levenberg-Marquardt after a chunk that adds a loop edge "
                                     "(else iSAM2 only).")
    segment_anchor_sigma: float = setting(1.0, "Prior sigma anchoring a new, disconnected segment.", positive)
    relinearize_threshold: float = setting(0.01, "iSAM2 relinearisation threshold.", positive)
    batch_max_iterations: int = setting(30, "Levenberg-Marquardt iterations of a batch solve.", at_least(1))
    grid: GridConfig = dataclasses.field(default_factory=GridConfig)  # the grid_* parameters

    def __post_init__(self) -> None:
        validate(self)

    @property
    def fixed_scale(self) -> bool | None:
        """``fix_scale`` as True / False, or None for "by the chunks' metric flag"."""
        return FIX_SCALE[self.fix_scale]

    @classmethod
    def from_dict(cls, values: dict) -> "MapperConfig":
        """Build from a dict of field values; unknown keys raise ValueError naming them.  States
        saved before fix_scale became a string hold it as None / true / false."""
        values = dict(values)
        if not isinstance(values.get("fix_scale", "auto"), str):
            values["fix_scale"] = {None: "auto", True: "true", False: "false"}[values["fix_scale"]]
        return from_flat(cls, values)

    def to_dict(self) -> dict:
        """{flat parameter name: value}, what ``from_dict`` takes (nested configs flattened)."""
        return flat_values(self)

    def limits(self) -> AlignmentLimits:
        return AlignmentLimits(self.align_min_points, self.align_min_inlier_fraction, self.align_max_residual_rel,
                               self.align_conf_rel, self.align_huber_delta)
