"""Parameters of place retrieval and verification (the mapper's ``place_*`` parameters)."""
from __future__ import annotations

from dataclasses import dataclass

from g3t_ros.settings import at_least, in_range, positive, setting, validate


@dataclass
class PlaceMatchConfig:
    """How a new place is matched against other robots' places (``g3t_ros.places``)."""

    top_k: int = setting(3, "Places of other robots retrieved per new place (tf-idf cosine of their words) and "
                         "verified geometrically.", at_least(1))
    min_score: float = setting(0.02, "Smallest retrieval score (cosine similarity) of a candidate worth verifying.",
                               in_range(0.0, 1.0))
    max_hamming: int = setting(60, "Putative keypoint matches: mutual nearest ORB descriptors at most this many bits "
                               "apart (of 256).", in_range(0, 256))
    ransac_iters: int = setting(400, "Gravity-aware RANSAC hypotheses (2-point minimal sets of yaw, translation and, "
                                "for non-metric chunks, scale).", at_least(1))
    inlier_rel: float = setting(0.04, "A match is an inlier when its 3-D distance after the transform is below this "
                                "fraction of the matched points' median distance from their centroid (about 4 cm "
                                "for a 1 m spread).", positive)
    min_inliers: int = setting(30, "Inliers that verify a place match.", at_least(3))
    min_inlier_fraction: float = setting(0.25, "Smallest inlier fraction of the putative matches for a verified "
                                         "place match.", in_range(0.0, 1.0))

    def __post_init__(self) -> None:
        validate(self)
