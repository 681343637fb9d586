"""The error budget of a mapped sequence: where the trajectory error comes from, stage by stage.

Inputs: the chunks as predicted (``ChunkPoses``: stamps, T_chunk_cam, R_grav_cam of each), the
mapper that mapped them, and ground truth (stamp -> T_world_cam, camera-to-world, world z-up).
Stages, each against ground truth (metres, degrees):

- ``tracking``: every sequential chunk's cameras relative to its first camera,
  T_c0_ci = T_chunk_c0^-1 T_chunk_ci, over the chunk's frames i > 0;
- ``gravity``: the camera-to-gravity rotation of each chunk's first frame (the tilt of the chunk
  frame, which no Sim_y(3) alignment can correct) and of every frame;
- ``alignment``: every accepted graph edge old <- new: the new chunk's first camera placed in the
  old chunk's first camera by the measured T_old_new, T_oc0_nc0 = T_old_c0^-1 T_old_new T_new_c0,
  against ground truth; its rotation error split into tilt (of the gravity direction) and yaw;
- ``graph``: APE of the optimised trajectory, of the trajectory that chains the sequential edges
  alone (no loop, no optimisation), and of each chunk's optimised ambient-frame pose (the paper's
  protocol), all with SE(3) alignment (Sim(3) for non-metric chunks);
- ``motion``: how far the ground truth turns and moves within each sequential chunk, the scale
  ``per_100_deg`` divides the stages by to compare sequences of different motion.

Every stage summarises its per-item errors as RMSE, median, p90 and max; ``tracking`` also gives
the median over chunks of each chunk's translation RMSE.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from g3t_ros.eval.metrics import EvalError, T_world_grav, evaluate_trajectories, gravity_errors_deg
from g3t_ros.geometry import rotation_error_deg
from g3t_ros.io.trajectory import Trajectory
from g3t_ros.mapping.frames import rigid_from_similarity

UP_WORLD = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ChunkPoses:
    """What the budget needs of one predicted chunk (a copy, so the mapper may thin its store)."""

    chunk_id: int
    kind: str
    frame: str
    metric: bool
    stamps: np.ndarray       # (N,) int64 ns
    T_chunk_cam: np.ndarray  # (N, 4, 4)
    R_grav_cam: np.ndarray   # (N, 3, 3)

    @classmethod
    def of(cls, pred) -> "ChunkPoses":
        return cls(int(pred.chunk_id), pred.kind, pred.frame, bool(pred.metric), pred.stamps.copy(),
                   pred.T_chunk_cam.copy(), pred.R_grav_cam.copy())


def summary(values) -> dict:
    """RMSE, mean, median, p90, max and count of per-item errors (empty gives count 0)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return {"count": 0}
    return {"rmse": float(np.sqrt(np.mean(v ** 2))), "mean": float(v.mean()), "median": float(np.median(v)),
            "p90": float(np.percentile(v, 90)), "max": float(v.max()), "count": int(v.size)}


def _translation_rotation_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) ||t_est - t_gt|| and (N,) rotation angle of R_gt^T R_est (deg) of rigid (N, 4, 4) poses."""
    return (np.linalg.norm(T_est[:, :3, 3] - T_gt[:, :3, 3], axis=1),
            rotation_error_deg(T_gt[:, :3, :3], T_est[:, :3, :3]))


def tilt_and_yaw_deg(R_err: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Swing-twist split of (N, 3, 3) error rotations about the (N, 3) unit ``up`` directions:
    tilt = the angle by which R_err moves up (deg), yaw = the angle of its twist about up (deg)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R_err).as_quat()  # x, y, z, w
    twist_w = q[:, 3]
    twist_v = np.einsum("ni,ni->n", q[:, :3], up)
    yaw = 2.0 * np.degrees(np.arctan2(np.abs(twist_v), np.abs(twist_w)))
    moved = np.einsum("nij,nj->ni", R_err, up)
    tilt = np.degrees(np.arccos(np.clip(np.einsum("ni,ni->n", moved, up), -1.0, 1.0)))
    return tilt, yaw


def tracking_budget(chunks: list[ChunkPoses], gt: dict[int, np.ndarray]) -> dict:
    t_all, r_all, per_chunk = [], [], []
    for c in chunks:
        if c.kind != "sequential" or int(c.stamps[0]) not in gt:
            continue
        rows = [i for i in range(1, len(c.stamps)) if int(c.stamps[i]) in gt]
        if not rows:
            continue
        T_c0_ci = np.linalg.inv(c.T_chunk_cam[0]) @ rigid_from_similarity(c.T_chunk_cam[rows])
        G0_inv = np.linalg.inv(gt[int(c.stamps[0])])
        G_c0_ci = np.stack([G0_inv @ gt[int(c.stamps[i])] for i in rows])
        t_err, r_err = _translation_rotation_errors(T_c0_ci, G_c0_ci)
        t_all.append(t_err)
        r_all.append(r_err)
        per_chunk.append(float(np.sqrt(np.mean(t_err ** 2))))
    t_all = np.concatenate(t_all) if t_all else np.zeros(0)
    r_all = np.concatenate(r_all) if r_all else np.zeros(0)
    return {"translation_m": summary(t_all), "rotation_deg": summary(r_all),
            "chunk_translation_rmse_median_m": float(np.median(per_chunk)) if per_chunk else None,
            "chunks": len(per_chunk)}


def gravity_budget(chunks: list[ChunkPoses], gt: dict[int, np.ndarray]) -> dict:
    """Chunk frames (each chunk's first frame), every frame of every chunk, and what the inference
    node publishes on /g3t/camera_to_gravity: each keyframe once, from the first sequential chunk
    that holds it."""
    first, every, published = ([], []), ([], []), {}
    for c in chunks:
        if c.frame != "gravity":
            continue
        for i, stamp in enumerate(c.stamps.tolist()):
            if stamp not in gt:
                continue
            for (R_list, T_list), take in ((first, i == 0), (every, True)):
                if take:
                    R_list.append(c.R_grav_cam[i])
                    T_list.append(gt[stamp])
            if c.kind == "sequential" and stamp not in published:
                published[stamp] = c.R_grav_cam[i]
    out = {}
    for name, (R_list, T_list) in (("chunk_frame_deg", first), ("frames_deg", every),
                                   ("published_deg", (list(published.values()), [gt[s] for s in published]))):
        out[name] = summary(gravity_errors_deg(np.array(R_list), np.array(T_list)) if R_list else np.zeros(0))
    return out


def alignment_budget(chunks: list[ChunkPoses], mapper, gt: dict[int, np.ndarray]) -> dict:
    by_id = {c.chunk_id: c for c in chunks}
    t_err, r_err, tilt, yaw, kinds = [], [], [], [], []
    for edge in (mapper.graph.edges if mapper.graph is not None else []):
        old, new = by_id.get(edge.i), by_id.get(edge.j)
        if old is None or new is None or int(old.stamps[0]) not in gt or int(new.stamps[0]) not in gt:
            continue
        T_oc0_nc0 = np.linalg.inv(old.T_chunk_cam[0]) @ edge.T_i_j @ new.T_chunk_cam[0]
        G_oc0_nc0 = np.linalg.inv(gt[int(old.stamps[0])]) @ gt[int(new.stamps[0])]
        (t,), (r,) = _translation_rotation_errors(rigid_from_similarity(T_oc0_nc0)[None], G_oc0_nc0[None])
        up_oc0 = gt[int(old.stamps[0])][:3, :3].T @ UP_WORLD
        R_err = rigid_from_similarity(T_oc0_nc0)[:3, :3] @ G_oc0_nc0[:3, :3].T
        (ti,), (ya,) = tilt_and_yaw_deg(R_err[None], up_oc0[None])
        t_err.append(t)
        r_err.append(r)
        tilt.append(ti)
        yaw.append(ya)
        kinds.append(edge.kind)
    kinds = np.array(kinds)
    out = {}
    for kind in ("sequential", "loop"):
        sel = kinds == kind
        out[kind] = {"translation_m": summary(np.array(t_err)[sel]), "rotation_deg": summary(np.array(r_err)[sel]),
                     "tilt_deg": summary(np.array(tilt)[sel]), "yaw_deg": summary(np.array(yaw)[sel])}
    return out


def motion_budget(chunks: list[ChunkPoses], gt: dict[int, np.ndarray]) -> dict:
    """Per sequential chunk with ground truth at every frame: the rotation travelled (sum of the
    angles between consecutive frames, deg) and the distance travelled (m)."""
    rotation, distance = [], []
    for c in chunks:
        stamps = [int(s) for s in c.stamps]
        if c.kind != "sequential" or len(stamps) < 2 or not all(s in gt for s in stamps):
            continue
        T = np.stack([gt[s] for s in stamps])
        rotation.append(rotation_error_deg(T[:-1, :3, :3], T[1:, :3, :3]).sum())
        distance.append(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum())
    return {"chunk_rotation_deg": summary(rotation), "chunk_distance_m": summary(distance)}


def per_100_deg(budget: dict) -> dict:
    """The stages per 100 degrees of motion: each stage's RMSE divided by the mean rotation a
    sequential chunk travels (``motion``), x 100 (tracking translation in mm; the rest in deg).
    None where a stage or the motion is empty."""
    turn = budget["motion"]["chunk_rotation_deg"].get("mean")
    stages = {"tracking_translation_mm": (budget["tracking"]["translation_m"], 1e3),
              "tracking_rotation_deg": (budget["tracking"]["rotation_deg"], 1.0),
              "chunk_frame_gravity_deg": (budget["gravity"]["chunk_frame_deg"], 1.0),
              "alignment_tilt_deg": (budget["alignment"]["sequential"]["tilt_deg"], 1.0)}
    return {name: None if not turn or "rmse" not in stage else stage["rmse"] * unit * 100.0 / turn
            for name, (stage, unit) in stages.items()}


def _chained_poses(mapper) -> dict[int, np.ndarray]:
    """T_world_chunk from the sequential edges alone: each chunk placed by its edge from the
    newest older chunk (dead reckoning over the measured alignments; no loop, no optimisation)."""
    first = min(mapper.store.chunks)
    poses = {first: np.eye(4)}
    edges = sorted((e for e in mapper.graph.edges if e.kind == "sequential"), key=lambda e: (e.j, -e.i))
    for e in edges:
        if e.j not in poses and e.i in poses:
            poses[e.j] = poses[e.i] @ e.T_i_j
    return poses


def chunk_pose_metrics(chunks: list[ChunkPoses], chunk_poses: dict, gt_traj: Trajectory, align: str) -> dict:
    """The paper's ambient-frame figures: each sequential chunk's optimised pose (``chunk_poses``:
    chunk id -> T_world_chunk) of the frame of its first camera (gravity frame G1 for gravity
    chunks, the camera's own frame otherwise) against the ground-truth pose of that frame.
    Raises EvalError when no chunk can be compared."""
    gt = dict(zip(gt_traj.stamps_ns.tolist(), gt_traj.T_world_cam))
    stamps, T_est, T_gt = [], [], []
    for c in chunks:
        first = int(c.stamps[0])
        if c.kind != "sequential" or c.chunk_id not in chunk_poses or first not in gt:
            continue
        T_chunk_amb, T_world_amb = c.T_chunk_cam[0].copy(), gt[first]
        if c.frame == "gravity":
            T_chunk_amb[:3, :3] = T_chunk_amb[:3, :3] @ c.R_grav_cam[0].T
            T_world_amb = T_world_grav(T_world_amb)[0]
        stamps.append(first)
        T_est.append(rigid_from_similarity(chunk_poses[c.chunk_id] @ T_chunk_amb))
        T_gt.append(T_world_amb)
    if not stamps:
        raise EvalError("no sequential chunk has ground truth at its first frame")
    order = np.argsort(stamps)
    stamps = np.array(stamps, dtype=np.int64)[order]
    metrics = evaluate_trajectories(Trajectory(stamps, np.array(T_est)[order]),
                                    Trajectory(stamps, np.array(T_gt)[order]),
                                    align=align)
    return {k: metrics[k] for k in ("APE_t", "APE_R", "delta_y", "pairs", "align", "scale")}


def graph_budget(chunks: list[ChunkPoses], mapper, gt_traj: Trajectory, align: str) -> dict:
    out = {"optimised": _ape(mapper.trajectory(), gt_traj, align)}
    chained = _chained_poses(mapper)
    out["chained_sequential"] = _ape(mapper.trajectory(poses=chained), gt_traj, align)
    out["chunks_placed_by_chain"] = len(chained)
    try:
        out["chunk_poses"] = chunk_pose_metrics(chunks, mapper.chunk_poses(), gt_traj, align)
    except EvalError as err:
        out["chunk_poses"] = {"error": str(err)}
    return out


def _ape(est: Trajectory, gt: Trajectory, align: str) -> dict:
    try:
        m = evaluate_trajectories(est, gt, align=align)
    except EvalError as err:
        return {"error": str(err)}
    return {k: m[k] for k in ("APE_t", "APE_R", "delta_y", "pairs")}


def error_budget(chunks: list[ChunkPoses], mapper, gt_traj: Trajectory) -> dict:
    """The stages and the motion (see the module docstring) as one JSON-ready dict."""
    gt = dict(zip(gt_traj.stamps_ns.tolist(), gt_traj.T_world_cam))
    align = "se3" if all(c.metric for c in chunks) else "sim3"
    return {"tracking": tracking_budget(chunks, gt), "gravity": gravity_budget(chunks, gt),
            "alignment": alignment_budget(chunks, mapper, gt), "graph": graph_budget(chunks, mapper, gt_traj, align),
            "motion": motion_budget(chunks, gt), "align": align}
