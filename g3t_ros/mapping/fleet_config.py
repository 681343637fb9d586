"""Parameters of merging several robots' (or sessions') maps (the mapper's ``place_*`` and
``merge_*`` parameters; see ``g3t_ros.mapping.fleet``)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from g3t_ros.places.config import PlaceMatchConfig
from g3t_ros.settings import at_least, positive, setting, validate


@dataclass
class MergeConfig:
    """Place matching (``place``: its fields are the ``place_*`` parameters) and the merge gate and
    graph over robots.  Lengths are in the robots' map units (metres for metric backends)."""

    place: PlaceMatchConfig = field(default_factory=PlaceMatchConfig)
    merge_min_matches: int = setting(3, "Verified place matches, from distinct keyframes on both sides, that must "
                                     "agree on a robot's transform before it is merged.", at_least(1))
    merge_tolerance_m: float = setting(0.15, "Two place matches agree (and a later match agrees with a merged robot's "
                                       "transform) when they put the matched place within this distance ...",
                                       positive)
    merge_tolerance_deg: float = setting(5.0, "... their yaws within this many degrees ...", positive)
    merge_tolerance_scale: float = setting(0.05, "... and their scales within this relative difference (non-metric "
                                           "maps).", positive)
    merge_sigma_m: float = setting(0.05, "Translation sigma of a place match in the robot graph.", positive)
    merge_sigma_deg: float = setting(2.0, "Yaw sigma (degrees) of a place match in the robot graph.", positive)
    merge_sigma_scale: float = setting(0.02, "Log-scale sigma of a place match in the robot graph (non-metric maps).",
                                       positive)
    merge_kernel_param: float = setting(2.0, "Cauchy kernel parameter (whitened units) of the robot graph's place "
                                        "matches.", positive)
    merge_max_pending: int = setting(50, "Verified place matches kept per pair of robots not merged yet, waiting for "
                                     "agreeing ones; the oldest is dropped (counted) beyond.", at_least(1))

    def __post_init__(self) -> None:
        validate(self)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
