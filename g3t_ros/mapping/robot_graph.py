"""Robot map frames in one frame: a small robust Sim_y(3) graph whose nodes are robots.

Each robot maps in its own z-up ``map`` frame (``g3t_ros.mapping.frames``).  Two such frames differ
by a yaw about the vertical, a translation and, for non-metric backends, a scale: in gravity axes
(y down, the pose graph's convention) a Sim_y(3), ``G = A^T M A`` for a map-frame similarity
``M`` with ``A = [[R_MAP_GRAV, 0], [0, 1]]``.  An edge is one accepted place match between two
robots, measured as ``T_mapa_mapb`` through both robots' current chunk poses.

``solve_frames`` takes every edge, splits the robots into connected components and solves each
component as a ``PoseGraph`` (batch Levenberg-Marquardt, every edge with a Cauchy kernel), its root
(the first robot of the list in it) anchored at the identity.  It returns ``T_root_robot`` (map
frames) and the root of every robot; a robot without edges is its own root.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from g3t_ros.mapping.frames import R_MAP_GRAV
from g3t_ros.mapping.pose_graph import TIGHT_PRIOR_SIGMA, PoseGraph

_A = np.eye(4)
_A[:3, :3] = R_MAP_GRAV


def to_gravity_axes(T_mapa_mapb: np.ndarray) -> np.ndarray:
    """A similarity between z-up map frames in the gravity axes of the pose graph (y down)."""
    return _A.T @ np.asarray(T_mapa_mapb, dtype=np.float64) @ _A


def from_gravity_axes(G_a_b: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_gravity_axes`."""
    return _A @ np.asarray(G_a_b, dtype=np.float64) @ _A.T


@dataclass(frozen=True)
class RobotEdge:
    """One place match between robots ``a`` and ``b``: ``T_mapa_mapb`` (4, 4) similarity."""

    a: str
    b: str
    T_mapa_mapb: np.ndarray


@dataclass(frozen=True)
class EdgeNoise:
    """Sigmas of an edge (translation in map units, yaw in degrees, log scale) and the Cauchy
    parameter (whitened units)."""

    sigma_m: float
    sigma_deg: float
    sigma_scale: float
    kernel_param: float

    def sigmas(self, fix_scale: bool) -> np.ndarray:
        return np.array([self.sigma_m] * 3 + [math.radians(self.sigma_deg)] + ([] if fix_scale else [self.sigma_scale]))


def components(robots: list[str], edges: list[RobotEdge]) -> dict[str, str]:
    """The root of each robot: the first robot (in ``robots`` order) of its connected component."""
    root = {r: r for r in robots}

    def find(r: str) -> str:
        while root[r] != r:
            root[r] = root[root[r]]
            r = root[r]
        return r

    order = {r: i for i, r in enumerate(robots)}
    for e in edges:
        ra, rb = find(e.a), find(e.b)
        if ra != rb:
            keep, drop = (ra, rb) if order[ra] < order[rb] else (rb, ra)
            root[drop] = keep
    return {r: find(r) for r in robots}


def _initial(members: list[str], edges: list[RobotEdge]) -> dict[str, np.ndarray]:
    """T_root_robot in gravity axes along a breadth-first spanning tree of the edges (first edge found)."""
    guess = {members[0]: np.eye(4)}
    frontier = [members[0]]
    while frontier:
        r = frontier.pop(0)
        for e in edges:
            for here, there, G in ((e.a, e.b, to_gravity_axes(e.T_mapa_mapb)),
                                   (e.b, e.a, np.linalg.inv(to_gravity_axes(e.T_mapa_mapb)))):
                if here == r and there not in guess:
                    guess[there] = guess[r] @ G
                    frontier.append(there)
    return guess


def solve_frames(robots: list[str], edges: list[RobotEdge], fix_scale: bool,
                 noise: EdgeNoise) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """(T_root_robot (4, 4), map frames, of every robot; the root of every robot); see the module
    docstring.  ``fix_scale``: 4-DoF edges (metric maps)."""
    roots = components(robots, edges)
    frames = {r: np.eye(4) for r in robots}
    for root in dict.fromkeys(roots.values()):
        members = [r for r in robots if roots[r] == root]
        own = [e for e in edges if roots[e.a] == root]
        if len(members) < 2:
            continue
        index = {r: k for k, r in enumerate(members)}
        initial = _initial(members, own)
        graph = PoseGraph.from_parts("simy3", fix_scale, {index[r]: initial[r] for r in members},
                                     {0: (np.eye(4), TIGHT_PRIOR_SIGMA)}, [])
        sigmas = noise.sigmas(fix_scale)
        for e in own:
            graph.add_edge(index[e.a], index[e.b], to_gravity_axes(e.T_mapa_mapb), sigmas, robust=True,
                           kind="place", kernel="cauchy", kernel_param=noise.kernel_param)
        graph.optimize()
        for r, T in graph.poses().items():
            frames[members[r]] = from_gravity_axes(T)
    return frames, roots
