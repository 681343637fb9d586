"""The chunk pose graph (GTSAM): one node per chunk, holding T_world_chunk.

Two groups:

* ``"simy3"`` (gravity chunks): Sim_y(3), rotations about the gravity axis y only.  Each node is
  a GTSAM Vector value ``[tx, ty, tz, yaw, log s]`` (``[tx, ty, tz, yaw]`` when the scale is held
  at 1), so roll and pitch are zero *by construction* after any optimisation.  An edge is a
  ``gtsam.CustomFactor`` whose residual and Jacobians are :func:`g3t_ros.geometry.simy3.between`,
  ``Log(Z_ij^-1 P_i^-1 P_j)`` (ordered ``[rho(3), yaw, log s]``).
* ``"sim3"`` (camera chunks): ``gtsam.Similarity3`` nodes and ``BetweenFactorSimilarity3``
  (tangent ``[w(3), u(3), log s]``), or ``gtsam.Pose3`` / ``BetweenFactorPose3`` (``[w(3), v(3)]``)
  when the scale is held.

Poses are exchanged as (4, 4) similarity matrices ``[[s R, t], [0, 1]]`` (x_world = s R x + t).
Gauge: every connected segment is anchored by a prior on one node (the first chunk's is tight);
``poses()`` re-expresses every estimate relative to the first node, so the first chunk is
exactly the identity.  When segments join, the later anchors are removed by iSAM2 itself
(``removeFactorIndices``): a factor's index is its slot in the graph, which iSAM2 shares.
Incremental solves use iSAM2; ``optimize()`` runs a full batch Levenberg-Marquardt from the
current estimate (for Sim_y(3) the vectorised solver of ``simy3_batch`` on the same objective,
since per-factor Python callbacks make GTSAM's LM take seconds on 300 chunks; GTSAM's LM
otherwise) and iSAM2 is re-seeded from its result.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g3t_ros.geometry import Sim3, simy3
from g3t_ros.mapping.config import ROBUST_KERNELS
from g3t_ros.mapping.simy3_batch import SUPPORTED_KERNELS, Simy3Problem, levenberg_marquardt

GroupName = str  # "simy3" | "sim3"

TIGHT_PRIOR_SIGMA = 1e-6


class PoseGraphError(ValueError):
    """An edge or node that the graph cannot take (unknown node, duplicate node, bad shape)."""


@dataclass
class Edge:
    """A relative measurement Z_ij = T_i_j (chunk j frame -> chunk i frame)."""

    i: int
    j: int
    T_i_j: np.ndarray
    sigmas: np.ndarray
    robust: bool
    kind: str
    kernel: str = "cauchy"
    kernel_param: float = 1.0


# ---------------------------------------------------------------- the graph

class PoseGraph:
    """Chunk pose graph over Sim_y(3) (``group="simy3"``) or Sim(3) (``group="sim3"``).

    fix_scale: hold every node's scale at 1 (4-DoF Sim_y(3) or 6-DoF SE(3) graphs).
    """

    def __init__(self, group: GroupName = "simy3", fix_scale: bool = False,
                 relinearize_threshold: float = 0.01, relinearize_skip: int = 1,
                 batch_max_iterations: int = 30, batch_relative_tol: float = 1e-3):
        import gtsam

        if group not in ("simy3", "sim3"):
            raise PoseGraphError(f"unknown pose-graph group {group!r}")
        self._gtsam = gtsam
        self.group = group
        self.fix_scale = bool(fix_scale)
        self.batch_max_iterations = batch_max_iterations
        self.batch_relative_tol = batch_relative_tol
        self._isam_params = gtsam.ISAM2Params()
        self._isam_params.setRelinearizeThreshold(relinearize_threshold)
        self._isam_params.relinearizeSkip = relinearize_skip
        self._isam = gtsam.ISAM2(self._isam_params)
        self._graph = gtsam.NonlinearFactorGraph()  # every factor; slot = iSAM2 index, empty once removed
        self._pending_graph = gtsam.NonlinearFactorGraph()  # the factors iSAM2 has not taken yet
        self._pending_values = gtsam.Values()
        self._pending_removals: list[int] = []  # factor indices iSAM2 drops at the next update
        self._estimate = gtsam.Values()
        self._nodes: list[int] = []
        self._known: set[int] = set()
        self._isam_stale = False
        self._anchor_index: dict[int, int] = {}  # node id -> factor index of its anchor prior
        self._edge_values: list[np.ndarray] = []  # Sim_y(3) measurements as parameter vectors
        self.anchors: dict[int, tuple[np.ndarray, float]] = {}
        self.edges: list[Edge] = []

    @classmethod
    def from_parts(cls, group: GroupName, fix_scale: bool, poses: dict[int, np.ndarray],
                   anchors: dict[int, tuple[np.ndarray, float]], edges: list[Edge], **params) -> "PoseGraph":
        """A graph of ``poses`` (node id -> T_world_chunk, in insertion order: the linearisation
        point), ``anchors`` (node id -> (T_world_chunk, sigma)) and ``edges``; ``params`` as the
        constructor's.  What a loaded state and a rolled-back chunk are rebuilt from."""
        graph = cls(group, fix_scale=fix_scale, **params)
        for cid, T in poses.items():
            graph.add_node(cid, T)
        for cid, (T, sigma) in anchors.items():
            graph.add_anchor(cid, T, sigma)
        for e in edges:
            graph.add_edge(e.i, e.j, e.T_i_j, e.sigmas, robust=e.robust, kind=e.kind, kernel=e.kernel,
                           kernel_param=e.kernel_param)
        return graph

    # ---------------- sizes and conversions
    @property
    def dof(self) -> int:
        if self.group == "simy3":
            return 4 if self.fix_scale else 5
        return 6 if self.fix_scale else 7

    @property
    def nodes(self) -> list[int]:
        return list(self._nodes)

    def __contains__(self, node_id: int) -> bool:
        return self._key(node_id) in self._known

    def _key(self, node_id: int) -> int:
        return self._gtsam.symbol("c", int(node_id))

    def _value(self, T: np.ndarray):
        gtsam = self._gtsam
        T = np.asarray(T, dtype=np.float64)
        if self.group == "simy3":
            return simy3.from_matrix(T, with_scale=not self.fix_scale)
        sR = T[:3, :3]
        s = float(np.cbrt(np.linalg.det(sR)))
        U, _, Vt = np.linalg.svd(sR / s)
        R = gtsam.Rot3(U @ Vt)
        if self.fix_scale:
            return gtsam.Pose3(R, T[:3, 3])
        return gtsam.Similarity3(R, T[:3, 3] / s, s)  # GTSAM's Similarity3 acts as x -> s (R x + t)

    def _matrix(self, values, key) -> np.ndarray:
        if self.group == "simy3":
            return simy3.matrix(values.atVector(key))
        if self.fix_scale:
            return values.atPose3(key).matrix()
        M = values.atSimilarity3(key).matrix()  # [[R, t], [0, 1/s]]
        return M / M[3, 3]

    def _noise(self, sigmas, robust: bool, kernel: str, kernel_param: float):
        noise = self._gtsam.noiseModel
        base = noise.Diagonal.Sigmas(np.asarray(sigmas, dtype=np.float64))
        if not robust:
            return base
        estimators = dict(zip(ROBUST_KERNELS, (noise.mEstimator.Cauchy, noise.mEstimator.Huber,
                                               noise.mEstimator.Tukey, noise.mEstimator.GemanMcClure)))
        if kernel not in estimators:
            raise PoseGraphError(f"unknown robust kernel {kernel!r} (one of {ROBUST_KERNELS})")
        return noise.Robust.Create(estimators[kernel].Create(kernel_param), base)

    def _between(self, ki, kj, Z, noise):
        gtsam = self._gtsam
        if self.group == "sim3":
            factor = gtsam.BetweenFactorPose3 if self.fix_scale else gtsam.BetweenFactorSimilarity3
            return factor(ki, kj, Z, noise)

        def error(this, values, jacobians):
            keys = this.keys()
            r, J_i, J_j = simy3.between(values.atVector(keys[0]), values.atVector(keys[1]), Z,
                                        jacobians is not None)
            if jacobians is not None:
                jacobians[0] = J_i
                jacobians[1] = J_j
            return r

        return gtsam.CustomFactor(noise, [ki, kj], error)

    def _prior(self, key, value, sigma: float):
        gtsam = self._gtsam
        noise = gtsam.noiseModel.Isotropic.Sigma(self.dof, sigma)
        if self.group == "simy3":
            return gtsam.PriorFactorVector(key, value, noise)
        factor = gtsam.PriorFactorPose3 if self.fix_scale else gtsam.PriorFactorSimilarity3
        return factor(key, value, noise)

    # ---------------- building
    def add_node(self, node_id: int, T_world_chunk: np.ndarray, anchor_sigma: float | None = None) -> None:
        """Add a node at the initial guess ``T_world_chunk``; ``anchor_sigma`` also anchors it there
        with an isotropic prior (the gauge of a segment)."""
        key = self._key(node_id)
        if key in self._known:
            raise PoseGraphError(f"node {node_id} already in the graph")
        self._pending_values.insert(key, self._value(T_world_chunk))
        self._known.add(key)
        self._nodes.append(int(node_id))
        if anchor_sigma is not None:
            self.add_anchor(node_id, T_world_chunk, anchor_sigma)

    def add_anchor(self, node_id: int, T_world_chunk: np.ndarray, sigma: float) -> None:
        """Prior on a node's pose (gauge of its segment), isotropic ``sigma`` in tangent units."""
        key = self._key(node_id)
        if key not in self._known:
            raise PoseGraphError(f"anchor: node {node_id} is not in the graph")
        self.anchors[int(node_id)] = (np.asarray(T_world_chunk, dtype=np.float64).copy(), float(sigma))
        prior = self._prior(key, self._value(T_world_chunk), float(sigma))
        self._anchor_index[int(node_id)] = self._add_factor(prior)

    def remove_anchor(self, node_id: int) -> None:
        """Drop a node's prior (when its segment has joined another anchored one).  Its slot in
        the graph is emptied at once; iSAM2 drops the factor (``removeFactorIndices``) in the next
        :meth:`update`, the same step that brings it the edges joining the segments (removed
        before them, the segment would have no gauge)."""
        if int(node_id) not in self.anchors:
            raise PoseGraphError(f"node {node_id} has no anchor")
        del self.anchors[int(node_id)]
        index = self._anchor_index.pop(int(node_id))
        self._graph.remove(index)
        first_pending = self._graph.size() - self._pending_graph.size()
        if index >= first_pending:  # iSAM2 has not taken it yet: it gets the empty slot
            self._pending_graph.remove(index - first_pending)
        else:
            self._pending_removals.append(index)

    def add_edge(self, i: int, j: int, T_i_j: np.ndarray, sigmas, robust: bool = False,
                 kind: str = "sequential", kernel: str = "cauchy", kernel_param: float = 1.0) -> Edge:
        """Add the measurement T_i_j (chunk j -> chunk i) with per-DoF ``sigmas`` (length ``dof``,
        in the group's tangent order) and, for ``robust`` edges, an M-estimator ``kernel``."""
        ki, kj = self._key(i), self._key(j)
        for node, key in ((i, ki), (j, kj)):
            if key not in self._known:
                raise PoseGraphError(f"edge ({i}, {j}): node {node} is not in the graph")
        sigmas = np.asarray(sigmas, dtype=np.float64).reshape(-1)
        if sigmas.size != self.dof or not np.all(sigmas > 0):
            raise PoseGraphError(f"edge ({i}, {j}): need {self.dof} positive sigmas, got {sigmas}")
        value = self._value(T_i_j)
        self._add_factor(self._between(ki, kj, value, self._noise(sigmas, robust, kernel, kernel_param)))
        if self.group == "simy3":
            self._edge_values.append(value)
        edge = Edge(int(i), int(j), np.asarray(T_i_j, dtype=np.float64).copy(), sigmas, bool(robust), kind,
                    kernel, float(kernel_param))
        self.edges.append(edge)
        return edge

    def _add_factor(self, factor) -> int:
        """Queue a factor for iSAM2; returns its index (its slot in the graph and in iSAM2)."""
        self._pending_graph.add(factor)
        self._graph.add(factor)
        return self._graph.size() - 1

    # ---------------- solving
    def update(self) -> None:
        """Incremental iSAM2 step with the nodes and edges added and the anchors removed since the
        last solve (after a batch solve, iSAM2 is first re-seeded with every factor at the batch
        estimate)."""
        gtsam = self._gtsam
        if self._isam_stale:
            values = gtsam.Values(self._estimate)
            values.insert(self._pending_values)
            self._isam = gtsam.ISAM2(self._isam_params)
            self._isam.update(self._graph, values)  # removed factors are empty slots: indices stay
            self._isam_stale = False
        else:
            self._isam.update(self._pending_graph, self._pending_values, self._pending_removals)
        self._pending_removals = []
        self._pending_graph = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._estimate = self._isam.calculateEstimate()

    def optimize(self) -> int:
        """Full batch Levenberg-Marquardt over every factor (removed anchors excluded) from the
        current estimate; returns the number of iterations.  Sim_y(3) graphs with Cauchy / Huber
        (or no) kernels use the vectorised solver of ``simy3_batch`` (same objective, no
        per-factor Python callbacks); other graphs GTSAM's LevenbergMarquardtOptimizer.  iSAM2 is
        re-seeded at the next update."""
        gtsam = self._gtsam
        initial = gtsam.Values(self._estimate)
        initial.insert(self._pending_values)
        if self.group == "simy3" and all(not e.robust or e.kernel in SUPPORTED_KERNELS for e in self.edges):
            result, iterations = self._optimize_simy3(initial)
        else:
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(self.batch_max_iterations)
            params.setRelativeErrorTol(self.batch_relative_tol)
            optimizer = gtsam.LevenbergMarquardtOptimizer(self._graph, initial, params)
            result, iterations = optimizer.optimize(), int(optimizer.iterations())
        self._pending_values = gtsam.Values()
        self._pending_graph = gtsam.NonlinearFactorGraph()
        self._estimate = result
        self._isam_stale = True
        return iterations

    def _simy3_problem(self) -> Simy3Problem:
        """The batch solver's problem: every edge and the anchors kept, nodes in insertion order."""
        index = {cid: k for k, cid in enumerate(self._nodes)}
        edges = self.edges
        anchor_poses = np.array([T for T, _ in self.anchors.values()]).reshape(-1, 4, 4)
        return Simy3Problem(
            len(self._nodes), self.dof, [index[e.i] for e in edges], [index[e.j] for e in edges],
            np.array(self._edge_values).reshape(-1, self.dof),
            np.array([e.sigmas for e in edges]).reshape(-1, self.dof),
            [0 if not e.robust else 1 + SUPPORTED_KERNELS.index(e.kernel) for e in edges],
            [e.kernel_param for e in edges], [index[c] for c in self.anchors],
            simy3.from_matrix(anchor_poses, with_scale=not self.fix_scale),
            [sigma for _, sigma in self.anchors.values()])

    def _optimize_simy3(self, initial):
        x0 = np.array([initial.atVector(self._key(cid)) for cid in self._nodes])
        x, iterations = levenberg_marquardt(self._simy3_problem(), x0, self.batch_max_iterations,
                                            self.batch_relative_tol)
        result = self._gtsam.Values()
        for cid, v in zip(self._nodes, x):
            result.insert(self._key(cid), v)
        return result, iterations

    def error(self) -> float:
        """Total (robust-weighted) graph error at the current estimate."""
        values = self._gtsam.Values(self._estimate)
        values.insert(self._pending_values)
        return float(self._graph.error(values))

    # ---------------- results
    def raw_pose(self, node_id: int) -> np.ndarray:
        """T_world_chunk of one node as estimated (before re-expressing against the first node)."""
        key = self._key(node_id)
        if self._estimate.exists(key):
            return self._matrix(self._estimate, key)
        if self._pending_values.exists(key):
            return self._matrix(self._pending_values, key)
        raise PoseGraphError(f"node {node_id} is not in the graph")

    def poses(self) -> dict[int, np.ndarray]:
        """T_world_chunk for every node, world = the first node's frame (exact gauge)."""
        if not self._nodes:
            return {}
        T_first_world = Sim3.from_matrix(self.raw_pose(self._nodes[0])).inverse().matrix()
        return {n: T_first_world @ self.raw_pose(n) for n in self._nodes}
