"""Saving and loading the whole mapper state; writing the user-facing outputs.

State directory layout (written to ``<dir>.tmp-<pid>`` and renamed into place, so a reader sees
either the old or the new state, never a half-written one):

* ``mapper.json``: format version, configuration, counters, chunk metadata, the graph (group,
  fix_scale, node order, anchors, edges with measurement, sigmas and kernel);
* ``arrays.npz``: per chunk stamps, T_chunk_cam, R_grav_cam, the strided pointmaps and
  confidences of the frames it keeps them for (``kept``; its grid step and thinning level are in
  its metadata, the chunk store's level and drop counts in ``mapper.json``), its map cloud (chunk
  frame; colours packed r<<16 | g<<8 | b), and the graph's current estimate T_world_chunk.

Loading rebuilds the graph with the saved estimate as its linearisation point, so the loaded
mapper reports exactly the saved poses until the next chunk arrives.
"""
from __future__ import annotations

import json
import os
import pathlib
import shutil

import numpy as np

from g3t_ros.io.ply import write_ply
from g3t_ros.io.trajectory import write_tum_trajectory

FORMAT_VERSION = 2


class MapperStateError(ValueError):
    """A directory that does not hold a readable mapper state."""


def save_mapper(mapper, directory: str | pathlib.Path) -> pathlib.Path:
    directory = pathlib.Path(directory)
    graph = mapper.graph
    arrays: dict[str, np.ndarray] = {}
    chunks = []
    for cid, chunk in sorted(mapper.store.chunks.items()):
        chunks.append(chunk.meta())
        for name in ("stamps", "T_chunk_cam", "R_grav_cam", "points", "conf", "kept"):
            arrays[f"chunk{cid}_{name}"] = getattr(chunk, name)
    for cid, (xyz, rgb) in mapper.assembly.clouds.items():
        arrays[f"cloud{cid}_xyz"], arrays[f"cloud{cid}_rgb"] = xyz, rgb
    state = {"format_version": FORMAT_VERSION, "config": mapper.config.to_dict(), "counts": mapper._counts,
             "chunk_frame": mapper.chunk_frame, "T_map_world": mapper._T_map_world.tolist(),
             "parent": {str(k): v for k, v in mapper._parent.items()}, "chunks": chunks, "graph": None,
             "store": {"level": mapper.store.level, "counts": mapper.store.counts}}
    if graph is not None:
        for cid in graph.nodes:
            arrays[f"pose{cid}"] = graph.raw_pose(cid)
        state["graph"] = {
            "group": graph.group, "fix_scale": graph.fix_scale, "nodes": graph.nodes,
            "anchors": [[cid, T.tolist(), sigma] for cid, (T, sigma) in graph.anchors.items()],
            "edges": [{"i": e.i, "j": e.j, "T_i_j": e.T_i_j.tolist(), "sigmas": e.sigmas.tolist(),
                       "robust": e.robust, "kind": e.kind, "kernel": e.kernel, "kernel_param": e.kernel_param}
                      for e in graph.edges],
        }
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = directory.with_name(f"{directory.name}.tmp-{os.getpid()}")
    old = directory.with_name(f"{directory.name}.old-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        np.savez(tmp / "arrays.npz", **arrays)
        (tmp / "mapper.json").write_text(json.dumps(state, indent=1))
        if directory.exists():
            directory.rename(old)
        tmp.rename(directory)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return directory


def load_mapper(directory: str | pathlib.Path):
    from g3t_ros.mapping.chunk_store import StoredChunk
    from g3t_ros.mapping.mapper import Mapper, MapperConfig
    from g3t_ros.mapping.pose_graph import PoseGraph

    directory = pathlib.Path(directory)
    try:
        state = json.loads((directory / "mapper.json").read_text())
        with np.load(directory / "arrays.npz") as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (OSError, ValueError) as err:
        raise MapperStateError(f"{directory}: not a mapper state ({err})") from err
    if state.get("format_version") != FORMAT_VERSION:
        raise MapperStateError(f"{directory}: unsupported format version {state.get('format_version')}")
    mapper = Mapper(MapperConfig.from_dict(state["config"]))
    mapper._counts.update(state["counts"])
    mapper.chunk_frame = state["chunk_frame"]
    mapper._T_map_world = np.array(state["T_map_world"])
    mapper._parent = {int(k): int(v) for k, v in state["parent"].items()}
    mapper.store.level = state["store"]["level"]
    mapper.store.counts.update(state["store"]["counts"])
    for meta in state["chunks"]:
        cid = meta["chunk_id"]
        mapper.store.add(StoredChunk(cid, meta["kind"], meta["frame"], meta["metric"],
                                     *(arrays[f"chunk{cid}_{n}"] for n in ("stamps", "T_chunk_cam", "R_grav_cam",
                                                                            "points", "conf")),
                                     info=meta["info"], kept=arrays[f"chunk{cid}_kept"], grid=meta["grid"],
                                     level=meta["level"]), thin=False)
        if f"cloud{cid}_xyz" in arrays:
            mapper.assembly.add_packed(cid, arrays[f"cloud{cid}_xyz"], arrays[f"cloud{cid}_rgb"])
    g = state["graph"]
    if g is not None:
        cfg = mapper.config
        graph = PoseGraph(g["group"], fix_scale=g["fix_scale"], relinearize_threshold=cfg.relinearize_threshold,
                          batch_max_iterations=cfg.batch_max_iterations)
        for cid in g["nodes"]:
            graph.add_node(cid, arrays[f"pose{cid}"])
        for cid, T, sigma in g["anchors"]:
            graph.add_anchor(cid, np.array(T), sigma)
        for e in g["edges"]:
            graph.add_edge(e["i"], e["j"], np.array(e["T_i_j"]), e["sigmas"], robust=e["robust"], kind=e["kind"],
                           kernel=e["kernel"], kernel_param=e["kernel_param"])
        mapper.graph = graph
    return mapper


def chunk_summary(mapper) -> list[dict]:
    """Per chunk: id, kind, stamps range, T_map_chunk, scale and the edges touching it."""
    poses = mapper.chunk_poses()
    edges = mapper.graph.edges if mapper.graph else []
    out = []
    for cid, chunk in sorted(mapper.store.chunks.items()):
        T = poses[cid]
        out.append({
            "chunk_id": cid, "kind": chunk.kind, "frame": chunk.frame, "frames": int(chunk.stamps.size),
            "first_stamp_ns": int(chunk.stamps.min()), "last_stamp_ns": int(chunk.stamps.max()),
            "T_map_chunk": np.round(T, 9).tolist(), "scale": float(np.linalg.norm(T[:3, 0])),
            "edges": [{"other": e.i if e.j == cid else e.j, "kind": e.kind, "sigmas": e.sigmas.tolist()}
                      for e in edges if cid in (e.i, e.j)],
            "info": chunk.info,
        })
    return out


def export_outputs(mapper, directory: str | pathlib.Path) -> dict[str, pathlib.Path]:
    """map.ply (binary xyz + rgb, map frame), trajectory.txt (TUM, T_map_cam per keyframe with
    its source stamp) and chunks.json (per-chunk poses, edges and stats)."""
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = {"map": directory / "map.ply", "trajectory": directory / "trajectory.txt",
             "chunks": directory / "chunks.json"}
    xyz, rgb = mapper.map_cloud()
    write_ply(paths["map"], xyz, rgb)
    traj = mapper.trajectory()
    write_tum_trajectory(paths["trajectory"], traj.stamps_ns, traj.T_world_cam, header="g3t_ros T_map_cam")
    tmp = paths["chunks"].with_name(f"chunks.json.tmp{os.getpid()}")
    tmp.write_text(json.dumps({"stats": mapper.stats, "config": mapper.config.to_dict(),
                               "chunks": chunk_summary(mapper)}, indent=1, default=str))
    tmp.replace(paths["chunks"])
    return paths
