"""Writing a fleet's outputs: a later session's run folder, or every robot of a multi-robot map.

A session (``export_session``: ``g3t map --prior-map``, and ``mapper_node`` with ``prior_map``
alone) is written as a single run: ``trajectory.txt`` (its poses in the prior map's frame once
localised, else in its own), ``map.ply`` (both maps merged once localised, else its own),
``chunks.json``, ``state/`` (its own mapper state, its own frame, with its places) and
``merge.json`` (``session_report``).  A fleet (``export_fleet``: ``mapper_node`` with ``robots``)
as ``map.ply`` (the merged map), ``merge.json`` (``fleet_report``) and per robot
``robots/<robot>/trajectory.txt`` (merged frame once merged, else its own) and
``robots/<robot>/state/``.
"""
from __future__ import annotations

import json
import pathlib

from g3t_ros.io.atomic import write_atomic
from g3t_ros.io.ply import write_ply
from g3t_ros.io.trajectory import write_tum_trajectory
from g3t_ros.mapping.fleet import Fleet
from g3t_ros.mapping.persistence import export_outputs


def _write_json(path: pathlib.Path, doc: dict) -> None:
    text = json.dumps(doc, indent=1, default=str)
    write_atomic(path, lambda f: f.write(text.encode()))


def session_report(fleet: Fleet, robot: str) -> dict:
    """``merge.json`` of a session: localised (merged into the reference, the prior map),
    T_prior_new (4x4 from the session's own map frame into the prior's, or None), matches (place
    matches accepted), rejected (by reason), pending, and the session's ``Fleet.robot_status``."""
    T = fleet.T_merged_robot(robot)
    stats = fleet.stats
    return {"localised": fleet.merged(robot), "T_prior_new": None if T is None else T.tolist(),
            "matches": stats["matches_accepted"], "rejected": stats["matches_rejected"],
            "pending": stats["matches_pending"], "robot": fleet.robot_status(robot)}


def export_session(fleet: Fleet, robot: str, directory: str | pathlib.Path) -> dict[str, pathlib.Path]:
    """A session's run folder (see the module docstring); the paths written."""
    directory = pathlib.Path(directory)
    mapper = fleet.mappers[robot]
    paths = export_outputs(mapper, directory, fleet.trajectory(robot),
                           fleet.map_cloud() if fleet.merged(robot) else None)
    mapper.save(directory / "state")
    paths["merge"] = directory / "merge.json"
    _write_json(paths["merge"], session_report(fleet, robot))
    return paths


def fleet_report(fleet: Fleet) -> dict:
    """``merge.json`` of a fleet: the reference, the merge counters (``Fleet.stats``) and per robot
    its status with ``T_merged_robot`` as a 4x4 (``T_merged_robot_matrix``, or None)."""
    robots = {}
    for robot in fleet.robots:
        T = fleet.T_merged_robot(robot)
        robots[robot] = dict(fleet.robot_status(robot), T_merged_robot_matrix=None if T is None else T.tolist())
    return {"reference": fleet.reference, **fleet.stats, "robots": robots}


def export_fleet(fleet: Fleet, directory: str | pathlib.Path, robots: list[str] | None = None) -> None:
    """A fleet's outputs (see the module docstring) for ``robots`` (default: all)."""
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_ply(directory / "map.ply", *fleet.map_cloud())
    _write_json(directory / "merge.json", fleet_report(fleet))
    for robot in fleet.robots if robots is None else robots:
        out = directory / "robots" / robot
        out.mkdir(parents=True, exist_ok=True)
        traj = fleet.trajectory(robot)
        frame = "merged map" if fleet.merged(robot) else f"{robot}'s own map"
        write_tum_trajectory(out / "trajectory.txt", traj.stamps_ns, traj.T_world_cam,
                             header=f"g3t_ros T_map_cam, {frame}")
        fleet.mappers[robot].save(out / "state")
