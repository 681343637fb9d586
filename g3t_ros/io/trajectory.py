"""TUM trajectory files: one pose per line, ``timestamp tx ty tz qx qy qz qw``.

Each line's pose is camera-to-world (T_world_cam, the optical centre in the world frame);
timestamps are seconds in the file and int nanoseconds in memory.  Lines starting with '#'
are comments; malformed lines are skipped, counted and reported.
"""
from __future__ import annotations

import logging
import pathlib
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from g3t_ros.geometry.rotations import pose_from_tq, tq_from_pose

log = logging.getLogger(__name__)


@dataclass
class Trajectory:
    """Time-ordered poses: stamps_ns (N,) int64 and T_world_cam (N, 4, 4) float64."""

    stamps_ns: np.ndarray
    T_world_cam: np.ndarray
    skipped_lines: int = 0

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


def seconds_to_ns(text_or_float) -> int:
    """Exact conversion of a decimal seconds string (or float) to int nanoseconds."""
    text = str(text_or_float)
    if "e" in text.lower():
        return int(round(float(text) * 1e9))
    whole, _, frac = text.partition(".")
    frac = (frac + "000000000")[:9]
    sign = -1 if whole.startswith("-") else 1
    return sign * (abs(int(whole or "0")) * 1_000_000_000 + int(frac))


def ns_to_seconds_str(stamp_ns: int) -> str:
    """int nanoseconds -> decimal seconds with 9 digits, exact."""
    sign = "-" if stamp_ns < 0 else ""
    stamp_ns = abs(int(stamp_ns))
    return f"{sign}{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d}"


def read_tum_trajectory(path: str | pathlib.Path) -> Trajectory:
    """Read a TUM trajectory file; sorted by stamp, duplicate stamps dropped (counted as skipped)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"trajectory file not found: {path}")
    stamps, poses, skipped = [], [], 0
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        try:
            if len(fields) != 8:
                raise ValueError(f"expected 8 fields, got {len(fields)}")
            values = np.array([float(f) for f in fields[1:]])
            if not np.all(np.isfinite(values)) or np.linalg.norm(values[3:]) < 1e-9:
                raise ValueError("non-finite value or zero quaternion")
            stamps.append(seconds_to_ns(fields[0]))
            poses.append(values)
        except ValueError as err:
            skipped += 1
            log.warning("%s:%d: skipped malformed line (%s)", path, lineno, err)
    if skipped:
        log.warning("%s: skipped %d malformed line(s)", path, skipped)
    if not stamps:
        return Trajectory(np.zeros(0, np.int64), np.zeros((0, 4, 4)), skipped)
    stamps_ns = np.asarray(stamps, dtype=np.int64)
    values = np.asarray(poses)
    order = np.argsort(stamps_ns, kind="stable")
    stamps_ns, values = stamps_ns[order], values[order]
    keep = np.concatenate([[True], np.diff(stamps_ns) > 0])
    skipped += int((~keep).sum())
    stamps_ns, values = stamps_ns[keep], values[keep]
    return Trajectory(stamps_ns, pose_from_tq(values[:, :3], values[:, 3:]), skipped)


def write_tum_trajectory(path: str | pathlib.Path, stamps_ns, T_world_cam, header: str | None = None) -> None:
    """Write poses (N, 4, 4) camera-to-world with their int-nanosecond stamps."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t, q = tq_from_pose(np.asarray(T_world_cam).reshape(-1, 4, 4))
    lines = [f"# {header}"] if header else []
    lines.append("# timestamp tx ty tz qx qy qz qw")
    for stamp, ti, qi in zip(np.asarray(stamps_ns, dtype=np.int64), t, q):
        lines.append(ns_to_seconds_str(int(stamp)) + " " + " ".join(f"{v:.9f}" for v in (*ti, *qi)))
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)


def interpolate_poses(traj: Trajectory, query_ns, max_gap_ns: int = 50_000_000) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``query_ns`` by linear / slerp interpolation between the neighbouring samples.

    Returns (T (M, 4, 4), valid (M,) bool); a query is valid when it lies inside the trajectory
    and both neighbours are within ``max_gap_ns`` of it.
    """
    query_ns = np.asarray(query_ns, dtype=np.int64)
    out = np.tile(np.eye(4), (query_ns.size, 1, 1))
    valid = np.zeros(query_ns.size, dtype=bool)
    if len(traj) < 2:
        return out, valid
    idx = np.searchsorted(traj.stamps_ns, query_ns)
    inside = (idx > 0) & (idx < len(traj))
    exact = np.isin(query_ns, traj.stamps_ns)
    i1 = np.clip(idx, 1, len(traj) - 1)
    i0 = i1 - 1
    gap_ok = (query_ns - traj.stamps_ns[i0] <= max_gap_ns) & (traj.stamps_ns[i1] - query_ns <= max_gap_ns)
    valid = (inside & gap_ok) | exact
    times = (traj.stamps_ns - traj.stamps_ns[0]).astype(np.float64) * 1e-9
    q_times = np.clip((query_ns - traj.stamps_ns[0]).astype(np.float64) * 1e-9, times[0], times[-1])
    slerp = Slerp(times, Rotation.from_matrix(traj.T_world_cam[:, :3, :3]))
    out[:, :3, :3] = slerp(q_times).as_matrix()
    for axis in range(3):
        out[:, axis, 3] = np.interp(q_times, times, traj.T_world_cam[:, axis, 3])
    return out, valid
