"""The chunk pose graph: the GTSAM factors against the batch solver's residuals, exact recovery
of consistent graphs, roll/pitch exactly zero in the gravity graph, robust loops, anchors removed
by iSAM2.  The Sim_y(3) residual itself is tested in test_geometry_simy3."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.geometry import Sim3, simy3
from g3t_ros.mapping.pose_graph import TIGHT_PRIOR_SIGMA, PoseGraph, PoseGraphError
from g3t_ros.mapping.simy3_batch import _robust


def relative(T_world_a: np.ndarray, T_world_b: np.ndarray) -> np.ndarray:
    """T_a_b of two similarity matrices T_world_a, T_world_b."""
    return (Sim3.from_matrix(T_world_a).inverse() @ Sim3.from_matrix(T_world_b)).matrix()


def _random_simy3(rng, scaled=True):
    log_scale = [[rng.normal(0, 0.1)]] if scaled else []
    v = np.concatenate([rng.normal(0, 1.0, 3), [rng.uniform(-np.pi, np.pi)]] + log_scale)
    return simy3.matrix(v)


def _random_sim3(rng, scaled=True):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.5, 3)).as_matrix() * (np.exp(rng.normal(0, 0.1)) if scaled else 1)
    T[:3, 3] = rng.normal(0, 1.0, 3)
    return T


@pytest.mark.parametrize("group,fix_scale", [("simy3", False), ("simy3", True), ("sim3", False), ("sim3", True)])
def test_consistent_graph_is_recovered_exactly(group, fix_scale):
    """Noise-free edges (chain + loops) and a bad initial guess: iSAM2 and batch LM both give the truth."""
    rng = np.random.default_rng(5)
    make = _random_simy3 if group == "simy3" else _random_sim3
    truth = [np.eye(4)]
    for _ in range(11):
        truth.append(truth[-1] @ make(rng, not fix_scale))
    graph = PoseGraph(group, fix_scale=fix_scale)
    sig = np.full(graph.dof, 0.01)
    for k, T in enumerate(truth):
        guess = T @ make(np.random.default_rng(k), False) if k else T  # wrong by ~0.5 rad and 1 m
        graph.add_node(k, guess, anchor_sigma=TIGHT_PRIOR_SIGMA if k == 0 else None)
        if k:
            graph.add_edge(k - 1, k, relative(truth[k - 1], T), sig)
        if k >= 5 and k % 3 == 0:
            graph.add_edge(k - 5, k, relative(truth[k - 5], T), sig, robust=True, kind="loop")
        graph.update()
    for _ in range(5):  # iSAM2 takes one Gauss-Newton step per update: a few more for the newest node
        graph.update()
    for T_est, T_true in zip(graph.poses().values(), truth):
        assert np.allclose(T_est, T_true, atol=1e-3)  # relinearises above a threshold only
    graph.optimize()
    for T_est, T_true in zip(graph.poses().values(), truth):
        assert np.allclose(T_est, T_true, atol=1e-8)


def test_gravity_graph_has_exactly_zero_roll_and_pitch_after_optimisation():
    """Edges measured with roll/pitch (Sim(3) noise) cannot tilt a Sim_y(3) node: to 1e-9 rad."""
    rng = np.random.default_rng(6)
    graph = PoseGraph("simy3")
    truth = [np.eye(4)]
    graph.add_node(0, np.eye(4), anchor_sigma=TIGHT_PRIOR_SIGMA)
    for k in range(1, 30):
        step = _random_simy3(rng)
        truth.append(truth[-1] @ step)
        noisy = step.copy()
        noisy[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix() @ noisy[:3, :3]
        graph.add_node(k, graph.raw_pose(k - 1) @ noisy)
        graph.add_edge(k - 1, k, noisy, np.full(5, 0.01))
        if k % 7 == 0:
            graph.add_edge(0, k, relative(truth[0], truth[k]), np.full(5, 0.01), robust=True, kind="loop")
        graph.update()
    graph.optimize()
    for T in graph.poses().values():
        R = T[:3, :3] / np.linalg.norm(T[:3, 0])
        # a pure rotation about y: the y axis maps to itself exactly
        y = R[:, 1]
        tilt = np.arctan2(np.linalg.norm(np.cross(y, [0, 1, 0])), y[1])
        assert tilt < 1e-9 and np.abs(R[1, [0, 2]]).max() < 1e-12 and np.abs(R[[0, 2], 1]).max() < 1e-12


def test_one_false_loop_is_absorbed_by_the_robust_kernel():
    rng = np.random.default_rng(7)
    truth = [np.eye(4)]
    for _ in range(20):
        truth.append(truth[-1] @ simy3.matrix([0.0, 0.0, 0.5, rng.normal(0, 0.1), 0.0]))
    results = {}
    for robust in (True, False):
        graph = PoseGraph("simy3")
        for k, T in enumerate(truth):
            graph.add_node(k, T, anchor_sigma=TIGHT_PRIOR_SIGMA if k == 0 else None)
            if k:
                noisy = relative(truth[k - 1], T) @ simy3.matrix(np.r_[rng.normal(0, 0.005, 4), 0.0])
                graph.add_edge(k - 1, k, noisy, np.full(5, 0.01))
        wrong = relative(truth[2], truth[18]) @ simy3.matrix([2.0, 0.5, -1.0, 0.8, 0.1])
        graph.add_edge(2, 18, wrong, np.full(5, 0.01), robust=robust, kind="loop")
        graph.optimize()
        poses = graph.poses()
        results[robust] = np.sqrt(np.mean([np.sum((poses[k][:3, 3] - truth[k][:3, 3]) ** 2) for k in poses]))
    assert results[True] < 0.1 < results[False]


def test_bad_edges_and_nodes_raise_typed_errors():
    graph = PoseGraph("simy3")
    graph.add_node(0, np.eye(4), anchor_sigma=TIGHT_PRIOR_SIGMA)
    with pytest.raises(PoseGraphError, match="already"):
        graph.add_node(0, np.eye(4))
    with pytest.raises(PoseGraphError, match="not in the graph"):
        graph.add_edge(0, 5, np.eye(4), np.ones(5))
    graph.add_node(1, np.eye(4))
    with pytest.raises(PoseGraphError, match="sigmas"):
        graph.add_edge(0, 1, np.eye(4), np.ones(3))
    with pytest.raises(PoseGraphError, match="kernel"):
        graph.add_edge(0, 1, np.eye(4), np.ones(5), robust=True, kernel="nope")
    with pytest.raises(PoseGraphError):
        PoseGraph("se2")


@pytest.mark.parametrize("fix_scale", [False, True])
def test_gtsam_factors_and_the_batch_residuals_agree(fix_scale):
    """Same edges, same values: each CustomFactor's residual, whitened residual, error and
    linearisation (GTSAM's robust reweighting included) against ``simy3.between`` on all edges at
    once and the batch solver's kernel weights and cost, to 1e-12 relative (and 1e-12 absolute:
    the 1e-9 residual of the near-identity edge is a difference of terms of order 1)."""
    import gtsam

    rng = np.random.default_rng(8)
    graph = PoseGraph("simy3", fix_scale=fix_scale)
    n = graph.dof
    for k in range(12):
        graph.add_node(k, _random_simy3(rng, not fix_scale), anchor_sigma=None if k else TIGHT_PRIOR_SIGMA)
    graph.add_anchor(6, np.eye(4), 1.0)
    pairs = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (4, 9), (5, 11), (6, 7), (7, 8), (8, 10), (2, 6)]
    for k, (i, j) in enumerate(pairs):
        if k == 3:  # an error of 1e-9: the series branch of the residual
            Z = relative(graph.raw_pose(i), graph.raw_pose(j)) @ simy3.matrix(np.full(n, 1e-9))
        else:
            Z = _random_simy3(rng, not fix_scale)
        graph.add_edge(i, j, Z, rng.uniform(0.2, 2.0, n), robust=k >= 4, kernel=("cauchy", "huber")[k % 2],
                       kernel_param=(0.5, 50.0)[k % 3 > 0])
    values = graph._pending_values
    problem = graph._simy3_problem()
    x = np.array([values.atVector(graph._key(c)) for c in graph.nodes])
    r, J_i, J_j = simy3.between(x[problem.ei], x[problem.ej], problem.z)
    whitened = r * problem.inv_sigma
    J_whitened = np.concatenate([J_i, J_j], axis=2) * problem.inv_sigma[:, :, None]
    cost, weight = _robust(np.linalg.norm(whitened, axis=1), problem.kernel, problem.k)
    assert weight.min() < 0.5 and weight.max() == 1.0  # edges inside and outside the kernels' cores
    slots = map(graph._graph.at, range(graph._graph.size()))
    factors = [f for f in slots if isinstance(f, gtsam.CustomFactor)]
    assert len(factors) == len(graph.edges)

    def close(actual, expected):
        np.testing.assert_allclose(actual, expected, rtol=1e-12, atol=1e-12)

    for k, (factor, edge) in enumerate(zip(factors, graph.edges)):
        assert list(factor.keys()) == [graph._key(edge.i), graph._key(edge.j)]
        close(factor.unwhitenedError(values), r[k])
        close(factor.whitenedError(values), np.sqrt(weight[k]) * whitened[k])  # robust: reweighted too
        close(factor.error(values), cost[k])
        linear = factor.linearize(values)
        assert list(linear.keys()) == list(factor.keys())
        A, b = linear.jacobian()
        close(A, np.sqrt(weight[k]) * J_whitened[k])
        close(b, -np.sqrt(weight[k]) * whitened[k])
    assert graph._graph.error(values) == pytest.approx(problem.cost(x), rel=1e-12)


def _perturbation(group: str, rng, size: float) -> np.ndarray:
    if group == "simy3":
        return simy3.matrix(simy3.exp(size * rng.normal(size=5)))
    return Sim3.exp(size * rng.normal(size=7)).matrix()


@pytest.mark.parametrize("group", ["simy3", "sim3"])
def test_an_anchor_removed_by_isam2_gives_the_graph_built_without_it(group):
    """Two anchored segments joined by two edges: iSAM2 drops the second anchor itself (the same
    iSAM2 object, the factor's slot emptied in both) and reaches the poses of a graph that never
    had it; so does the batch solve."""
    rng = np.random.default_rng(10)
    truth = [np.eye(4)]
    for _ in range(11):
        truth.append(truth[-1] @ (_random_simy3(rng) if group == "simy3" else _random_sim3(rng)))
    guesses = [T @ _perturbation(group, rng, 0.05) if k else T for k, T in enumerate(truth)]
    chain = [(k, k + 1) for k in range(11) if k != 5]
    joins = [(5, 6), (2, 9)]
    measured = {(i, j): relative(truth[i], truth[j]) @ _perturbation(group, rng, 0.02)
                for i, j in chain + joins}
    sigmas = np.full(5 if group == "simy3" else 7, 0.05)

    def build(edges, second_anchor: bool) -> PoseGraph:
        graph = PoseGraph(group, relinearize_threshold=0.0)  # relinearise every step: converged poses
        for k in range(12):
            graph.add_node(k, guesses[k], anchor_sigma=TIGHT_PRIOR_SIGMA if k == 0 else None)
        if second_anchor:
            graph.add_anchor(6, guesses[6], 1.0)
        for i, j in edges:
            graph.add_edge(i, j, measured[(i, j)], sigmas)
        return graph

    reference = build(chain + joins, second_anchor=False)
    graph = build(chain, second_anchor=True)
    graph.update()
    isam, anchor_index = graph._isam, graph._anchor_index[6]
    for i, j in joins:
        graph.add_edge(i, j, measured[(i, j)], sigmas)
    graph.remove_anchor(6)
    for _ in range(10):
        graph.update()
        reference.update()
    assert graph._isam is isam and 6 not in graph.anchors
    assert isam.getFactorsUnsafe().size() == graph._graph.size()
    assert not isam.getFactorsUnsafe().exists(anchor_index) and not graph._graph.exists(anchor_index)
    for T, T_reference in zip(graph.poses().values(), reference.poses().values()):
        np.testing.assert_allclose(T, T_reference, atol=1e-9)
    assert graph.error() == pytest.approx(reference.error(), rel=1e-9)
    graph.optimize()
    reference.optimize()
    for T, T_reference in zip(graph.poses().values(), reference.poses().values()):
        np.testing.assert_allclose(T, T_reference, atol=1e-8)


def test_an_anchor_removed_before_isam2_took_it_leaves_an_empty_slot():
    graph = PoseGraph("simy3")
    graph.add_node(0, np.eye(4), anchor_sigma=TIGHT_PRIOR_SIGMA)
    graph.update()
    graph.add_node(1, simy3.matrix([0.0, 0.0, 1.0, 0.1, 0.0]), anchor_sigma=1.0)
    graph.add_edge(0, 1, simy3.matrix([0.0, 0.0, 1.0, 0.0, 0.0]), np.full(5, 0.01))
    index = graph._anchor_index[1]
    graph.remove_anchor(1)
    graph.update()
    factors = graph._isam.getFactorsUnsafe()
    assert factors.size() == graph._graph.size() == 3 and not factors.exists(index)
    np.testing.assert_allclose(graph.poses()[1], simy3.matrix([0.0, 0.0, 1.0, 0.0, 0.0]), atol=1e-6)
    with pytest.raises(PoseGraphError, match="no anchor"):
        graph.remove_anchor(1)


@pytest.mark.parametrize("fix_scale", [False, True])
def test_vectorised_batch_solver_matches_gtsam_levenberg_marquardt(fix_scale):
    import gtsam

    rng = np.random.default_rng(9)
    graph = PoseGraph("simy3", fix_scale=fix_scale, batch_relative_tol=1e-10, batch_max_iterations=100)
    graph.add_node(0, np.eye(4), anchor_sigma=TIGHT_PRIOR_SIGMA)
    scale = [] if fix_scale else [0.0]
    truth = [np.eye(4)]
    for k in range(1, 40):
        truth.append(truth[-1] @ simy3.matrix([0.2, 0.0, 0.5, rng.normal(0, 0.2)] + scale))
        noise = np.r_[rng.normal(0, 0.02, 4), rng.normal(0, 0.01, len(scale))]
        noisy = relative(truth[k - 1], truth[k]) @ simy3.matrix(noise)
        graph.add_node(k, graph.raw_pose(k - 1) @ noisy)
        graph.add_edge(k - 1, k, noisy, np.full(graph.dof, 0.02))
        if k % 8 == 0:
            loop_noise = np.r_[rng.normal(0, 0.02, 4), [0.0] * len(scale)]
            loop = relative(truth[k - 8], truth[k]) @ simy3.matrix(loop_noise)
            graph.add_edge(k - 8, k, loop, np.full(graph.dof, 0.02), robust=True, kind="loop",
                           kernel="cauchy" if k % 16 else "huber", kernel_param=2.0)
    graph.add_node(40, np.eye(4), anchor_sigma=1.0)  # a second, disconnected segment
    initial = gtsam.Values(graph._pending_values)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(1e-12)
    reference = gtsam.LevenbergMarquardtOptimizer(graph._graph, initial, params).optimize()
    graph.optimize()
    assert graph.error() == pytest.approx(graph._graph.error(reference), rel=1e-9, abs=1e-12)
    for cid in graph.nodes:
        assert np.allclose(graph._estimate.atVector(graph._key(cid)), reference.atVector(graph._key(cid)), atol=1e-6)
    graph.add_node(41, graph.raw_pose(39))  # iSAM2 continues from the batch estimate
    graph.add_edge(39, 41, np.eye(4), np.full(graph.dof, 0.02))
    graph.update()
    assert np.allclose(graph.raw_pose(41), graph.raw_pose(39), atol=1e-6)
