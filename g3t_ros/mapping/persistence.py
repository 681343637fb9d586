"""Saving and loading the whole mapper state; writing the user-facing outputs.

State directory layout (``g3t_ros.io.atomic.replace_directory``: a reader sees either the old
or the new state, never a half-written one):

* ``mapper.json``: format version, configuration, counters, chunk metadata, the graph (group,
  fix_scale, node order, anchors, edges with measurement, sigmas and kernel);
* ``arrays.npz``: per chunk stamps, T_chunk_cam, R_grav_cam, the strided pointmaps and
  confidences of the frames it keeps them for (``kept``; its grid step and thinning level are in
  its metadata, the chunk store's level and drop counts in ``mapper.json``), its map cloud (chunk
  frame; colours packed r<<16 | g<<8 | b), and the graph's current estimate T_world_chunk;
* ``places.npz`` (when the mapper holds places): every keyframe's place, concatenated: ``stamps``,
  ``chunk_ids``, ``counts`` (P,) and ``xyz_chunk`` (sum counts, 3) float32, ``desc`` (.., 32) uint8,
  ``words`` (.., 2) uint16 in stamp order.  States saved before places existed have none and load.

Loading rebuilds the graph with the saved estimate as its linearisation point, so the loaded
mapper reports exactly the saved poses until the next chunk arrives.
"""
from __future__ import annotations

import json
import pathlib
from dataclasses import dataclass, field

import numpy as np

from g3t_ros.io.atomic import replace_directory, write_atomic
from g3t_ros.io.nav2_map import write_nav2_map
from g3t_ros.io.ply import write_ply
from g3t_ros.io.trajectory import write_tum_trajectory
from g3t_ros.mapping.chunk_store import StoredChunk
from g3t_ros.mapping.pose_graph import Edge, PoseGraph
from g3t_ros.places.place import Place, PlaceError

FORMAT_VERSION = 2
CHUNK_ARRAYS = ("stamps", "T_chunk_cam", "R_grav_cam", "points", "conf")  # StoredChunk's, in its field order


class MapperStateError(ValueError):
    """A directory that does not hold a readable mapper state."""


@dataclass
class MapperState:
    """Everything a mapper needs to continue where it stopped (``Mapper.state`` / ``Mapper.restore``).

    config: ``MapperConfig.to_dict()``; counts: the mapper's counters; chunk_frame: "gravity",
    "camera" or None before the first chunk; T_map_world: (4, 4) rigid; segment_parent: chunk id
    -> parent in the union-find of connected segments; store_level / store_counts: the chunk
    store's thinning level and drop counters; chunks: the stored chunks; clouds: chunk id ->
    (xyz float32 in the chunk frame, rgb packed uint32); graph: the pose graph or None; places:
    the keyframes' places (``Mapper.add_places``).
    """

    config: dict
    counts: dict[str, int]
    chunk_frame: str | None
    T_map_world: np.ndarray
    segment_parent: dict[int, int]
    store_level: int
    store_counts: dict[str, int]
    chunks: list[StoredChunk]
    clouds: dict[int, tuple[np.ndarray, np.ndarray]]
    graph: PoseGraph | None
    places: list[Place] = field(default_factory=list)


def save_state(state: MapperState, directory: str | pathlib.Path) -> pathlib.Path:
    arrays: dict[str, np.ndarray] = {}
    for chunk in state.chunks:
        for name in (*CHUNK_ARRAYS, "kept"):
            arrays[f"chunk{chunk.chunk_id}_{name}"] = getattr(chunk, name)
    for cid, (xyz, rgb) in state.clouds.items():
        arrays[f"cloud{cid}_xyz"], arrays[f"cloud{cid}_rgb"] = xyz, rgb
    doc = {"format_version": FORMAT_VERSION, "config": state.config, "counts": state.counts,
           "chunk_frame": state.chunk_frame, "T_map_world": state.T_map_world.tolist(),
           "parent": {str(k): v for k, v in state.segment_parent.items()},
           "chunks": [chunk.meta() for chunk in state.chunks], "graph": None,
           "store": {"level": state.store_level, "counts": state.store_counts}}
    graph = state.graph
    if graph is not None:
        for cid in graph.nodes:
            arrays[f"pose{cid}"] = graph.raw_pose(cid)
        doc["graph"] = {
            "group": graph.group, "fix_scale": graph.fix_scale, "nodes": graph.nodes,
            "anchors": [[cid, T.tolist(), sigma] for cid, (T, sigma) in graph.anchors.items()],
            "edges": [{"i": e.i, "j": e.j, "T_i_j": e.T_i_j.tolist(), "sigmas": e.sigmas.tolist(),
                       "robust": e.robust, "kind": e.kind, "kernel": e.kernel, "kernel_param": e.kernel_param}
                      for e in graph.edges],
        }

    def fill(tmp: pathlib.Path) -> None:
        np.savez(tmp / "arrays.npz", **arrays)
        if state.places:
            np.savez(tmp / "places.npz", **places_arrays(state.places))
        (tmp / "mapper.json").write_text(json.dumps(doc, indent=1))

    return replace_directory(directory, fill)


def load_state(directory: str | pathlib.Path) -> MapperState:
    directory = pathlib.Path(directory)
    try:
        doc = json.loads((directory / "mapper.json").read_text())
        with np.load(directory / "arrays.npz") as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (OSError, ValueError) as err:
        raise MapperStateError(f"{directory}: not a mapper state ({err})") from err
    if doc.get("format_version") != FORMAT_VERSION:
        raise MapperStateError(f"{directory}: unsupported format version {doc.get('format_version')}")
    chunks = []
    for meta in doc["chunks"]:
        cid = meta["chunk_id"]
        chunks.append(StoredChunk(cid, meta["kind"], meta["frame"], meta["metric"],
                                  *(arrays[f"chunk{cid}_{n}"] for n in CHUNK_ARRAYS),
                                  info=meta["info"], kept=arrays[f"chunk{cid}_kept"], grid=meta["grid"],
                                  level=meta["level"]))
    clouds = {c.chunk_id: (arrays[f"cloud{c.chunk_id}_xyz"], arrays[f"cloud{c.chunk_id}_rgb"])
              for c in chunks if f"cloud{c.chunk_id}_xyz" in arrays}
    return MapperState(doc["config"], doc["counts"], doc["chunk_frame"], np.array(doc["T_map_world"]),
                       {int(k): int(v) for k, v in doc["parent"].items()}, doc["store"]["level"],
                       doc["store"]["counts"], chunks, clouds, _load_graph(doc["graph"], doc["config"], arrays),
                       load_places(directory / "places.npz"))


def places_arrays(places: list[Place]) -> dict[str, np.ndarray]:
    """The arrays of ``places.npz`` (see the module docstring)."""
    return {"stamps": np.array([p.stamp_ns for p in places], np.int64),
            "chunk_ids": np.array([p.chunk_id for p in places], np.int64),
            "counts": np.array([p.count for p in places], np.int64),
            "xyz_chunk": np.concatenate([p.xyz_chunk for p in places]).reshape(-1, 3),
            "desc": np.concatenate([p.desc for p in places]).reshape(-1, 32),
            "words": np.concatenate([p.words for p in places]).reshape(-1, 2)}


def load_places(path: pathlib.Path) -> list[Place]:
    """The places of a ``places.npz`` (none when the file is absent); MapperStateError when it
    cannot be read or its places are malformed."""
    if not path.exists():
        return []
    try:
        with np.load(path) as npz:
            a = {name: npz[name] for name in ("stamps", "chunk_ids", "counts", "xyz_chunk", "desc", "words")}
        ends = np.cumsum(a["counts"])
        if ends.size and ends[-1] != len(a["xyz_chunk"]):
            raise PlaceError(f"counts sum to {ends[-1]}, {len(a['xyz_chunk'])} keypoints stored")
        starts = ends - a["counts"]
        return [Place(int(s), int(c), a["xyz_chunk"][i:j], a["desc"][i:j], a["words"][i:j]).validate()
                for s, c, i, j in zip(a["stamps"], a["chunk_ids"], starts, ends)]
    except (OSError, ValueError, KeyError) as err:  # PlaceError is a ValueError
        raise MapperStateError(f"{path}: not readable places ({err})") from err


def _load_graph(g: dict | None, config: dict, arrays: dict[str, np.ndarray]) -> PoseGraph | None:
    """The graph rebuilt with the saved estimate as its linearisation point."""
    if g is None:
        return None
    return PoseGraph.from_parts(
        g["group"], g["fix_scale"], {cid: arrays[f"pose{cid}"] for cid in g["nodes"]},
        {cid: (np.array(T), sigma) for cid, T, sigma in g["anchors"]},
        [Edge(e["i"], e["j"], np.array(e["T_i_j"]), np.asarray(e["sigmas"], dtype=np.float64), e["robust"], e["kind"],
              e["kernel"], e["kernel_param"]) for e in g["edges"]],
        relinearize_threshold=config["relinearize_threshold"], batch_max_iterations=config["batch_max_iterations"])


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


def export_outputs(mapper, directory: str | pathlib.Path, trajectory=None, cloud=None) -> dict[str, pathlib.Path]:
    """map.ply (binary xyz + rgb, map frame), map.yaml + map.pgm (the occupancy grid as Nav2's
    map_server reads it, ``g3t_ros.io.nav2_map``), trajectory.txt (TUM, T_map_cam per keyframe
    with its source stamp) and chunks.json (per-chunk poses, edges and stats).  ``trajectory`` and
    ``cloud`` (xyz, rgb) replace the mapper's own (a later session's, in the earlier map's frame);
    with a ``cloud`` given the grid, which is the mapper's own, is not written."""
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = {"map": directory / "map.ply", "trajectory": directory / "trajectory.txt",
             "chunks": directory / "chunks.json"}
    xyz, rgb = mapper.map_cloud() if cloud is None else cloud
    write_ply(paths["map"], xyz, rgb)
    if cloud is None:
        paths.update(grid=directory / "map.yaml", grid_image=directory / "map.pgm")
        write_nav2_map(paths["grid"], mapper.grid(), image=paths["grid_image"].name)
    traj = mapper.trajectory() if trajectory is None else trajectory
    write_tum_trajectory(paths["trajectory"], traj.stamps_ns, traj.T_world_cam, header="g3t_ros T_map_cam")
    summary = json.dumps({"stats": mapper.stats, "config": mapper.config.to_dict(), "chunks": chunk_summary(mapper)},
                         indent=1, default=str)
    write_atomic(paths["chunks"], lambda f: f.write(summary.encode()))
    return paths
