"""Vectorised batch Levenberg-Marquardt for the Sim_y(3) pose graph.

GTSAM's LM calls a Python ``CustomFactor`` callback per factor per linearisation and per error
evaluation (about 60 us each here), which makes a 300-chunk batch solve take seconds.  This
solver minimises exactly the same objective as the GTSAM graph built by ``PoseGraph`` -- the
between residuals ``Log(Z^-1 P_i^-1 P_j)`` of :func:`g3t_ros.geometry.simy3.between`, which the
graph's factors call too (same parameters, same whitening, the same Cauchy / Huber kernels on the
whitened residual norm) plus the vector-space anchor priors -- with all edges evaluated at once
and the sparse normal equations solved by SuperLU.  ``test_pose_graph`` checks it against
GTSAM's LM.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from g3t_ros.geometry.simy3 import between

SUPPORTED_KERNELS = ("cauchy", "huber")


def _robust(e: np.ndarray, kernel: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-edge cost rho(e) and IRLS weight for whitened norms e (GTSAM's conventions);
    kernel codes 0 = none, 1 = cauchy, 2 = huber."""
    cost = 0.5 * e ** 2
    weight = np.ones_like(e)
    c = kernel == 1
    cost[c] = 0.5 * k[c] ** 2 * np.log1p((e[c] / k[c]) ** 2)
    weight[c] = 1.0 / (1.0 + (e[c] / k[c]) ** 2)
    h = (kernel == 2) & (e > k)
    cost[h] = k[h] * e[h] - 0.5 * k[h] ** 2
    weight[h] = k[h] / e[h]
    return cost, weight


class Simy3Problem:
    """Edges (i, j, z, sigmas, kernel, k) and anchors (node, mean, sigma) over nodes 0..N-1."""

    def __init__(self, n_nodes: int, dim: int, ei, ej, z, sigmas, kernel, kernel_param, anchor_nodes,
                 anchor_means, anchor_sigmas):
        self.N, self.n = n_nodes, dim
        self.ei, self.ej = np.asarray(ei, int), np.asarray(ej, int)
        self.z, self.inv_sigma = np.asarray(z, float), 1.0 / np.asarray(sigmas, float)
        self.kernel, self.k = np.asarray(kernel, int), np.asarray(kernel_param, float)
        self.an, self.am = np.asarray(anchor_nodes, int), np.asarray(anchor_means, float).reshape(-1, dim)
        self.a_inv_sigma = 1.0 / np.asarray(anchor_sigmas, float)
        n, E = dim, len(self.ei)
        # sparsity pattern of H: blocks (i,i), (i,j), (j,i), (j,j) per edge, (a,a) per anchor
        blocks_r = np.concatenate([self.ei, self.ei, self.ej, self.ej, self.an])
        blocks_c = np.concatenate([self.ei, self.ej, self.ei, self.ej, self.an])
        rr, cc = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        rows = (blocks_r[:, None, None] * n + rr).reshape(-1)
        cols = (blocks_c[:, None, None] * n + cc).reshape(-1)
        # fixed CSC structure of H; _pos maps each block entry to its slot in H.data
        pattern = sp.csc_matrix((np.ones(rows.size), (rows, cols)), shape=(n_nodes * n, n_nodes * n))
        pattern.sort_indices()
        self._indptr, self._indices = pattern.indptr, pattern.indices
        size = n_nodes * n
        pattern_cols = np.repeat(np.arange(size), np.diff(self._indptr))
        self._pos = np.searchsorted(pattern_cols * size + self._indices, cols * size + rows)
        self._diag_pos = np.flatnonzero(pattern_cols == self._indices)
        self._Haa = (self.a_inv_sigma ** 2)[:, None, None] * np.eye(n)[None]
        self._E = E

    def cost(self, x: np.ndarray) -> float:
        r, _, _ = between(x[self.ei], x[self.ej], self.z, jacobians=False)
        e = np.linalg.norm(r * self.inv_sigma, axis=1)
        c, _ = _robust(e, self.kernel, self.k)
        ra = (x[self.an] - self.am) * self.a_inv_sigma[:, None]
        return float(c.sum() + 0.5 * np.sum(ra ** 2))

    def normal_equations(self, x: np.ndarray):
        n = self.n
        r, Ji, Jj = between(x[self.ei], x[self.ej], self.z)
        rw = r * self.inv_sigma
        Jiw, Jjw = Ji * self.inv_sigma[:, :, None], Jj * self.inv_sigma[:, :, None]
        e = np.linalg.norm(rw, axis=1)
        c, w = _robust(e, self.kernel, self.k)
        Hii = np.einsum("e,eki,ekj->eij", w, Jiw, Jiw)
        Hij = np.einsum("e,eki,ekj->eij", w, Jiw, Jjw)
        Hjj = np.einsum("e,eki,ekj->eij", w, Jjw, Jjw)
        blocks = np.concatenate([Hii, Hij, np.transpose(Hij, (0, 2, 1)), Hjj, self._Haa]).reshape(-1)
        data = np.bincount(self._pos, weights=blocks, minlength=self._indices.size)
        H = sp.csc_matrix((data, self._indices, self._indptr), shape=(self.N * n, self.N * n))
        g = np.zeros((self.N, n))
        np.add.at(g, self.ei, np.einsum("e,eki,ek->ei", w, Jiw, rw))
        np.add.at(g, self.ej, np.einsum("e,eki,ek->ei", w, Jjw, rw))
        np.add.at(g, self.an, (x[self.an] - self.am) * (self.a_inv_sigma ** 2)[:, None])
        ra = (x[self.an] - self.am) * self.a_inv_sigma[:, None]
        return H, g.reshape(-1), float(c.sum() + 0.5 * np.sum(ra ** 2))


def levenberg_marquardt(problem: Simy3Problem, x0: np.ndarray, max_iterations: int = 30,
                        relative_tol: float = 1e-3, lambda0: float = 1e-5) -> tuple[np.ndarray, int]:
    """Minimise the problem from x0 (N, n); returns (x, iterations).  Damping ``lambda * diag(H)``
    (GTSAM's default); a step is kept only when it lowers the cost."""
    x = np.array(x0, dtype=float)
    lam = lambda0
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 (the count is reported after the loop)
        H, g, cost = problem.normal_equations(x)
        diag = np.maximum(H.data[problem._diag_pos], 1e-12)
        improved = False
        for _ in range(10):
            data = H.data.copy()
            data[problem._diag_pos] += lam * diag
            damped = sp.csc_matrix((data, H.indices, H.indptr), shape=H.shape)
            # insertion order is the chunk order: the natural ordering keeps the chain's band
            delta = spla.spsolve(damped, -g, permc_spec="NATURAL")
            x_new = x + delta.reshape(x.shape)
            new_cost = problem.cost(x_new)
            if np.isfinite(new_cost) and new_cost <= cost:
                improved = True
                lam = max(lam / 10.0, 1e-12)
                break
            lam *= 10.0
        if not improved:
            break
        x = x_new
        if cost - new_cost <= relative_tol * cost or new_cost < 1e-20:
            break
    return x, iterations
