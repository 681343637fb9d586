"""Map assembly: per-chunk clouds in their chunk frames, placed by the current chunk poses.

Each accepted chunk contributes its confidence-filtered points, voxel-downsampled in its own
frame.  ``MapAssembly.insert`` keeps only the new chunk's points that fall in voxels of the
global grid that no stored point occupies; ``merge(poses)`` (after an optimisation moved the
chunks) re-places everything, keeps one point per voxel and prunes the stored chunk clouds to
the survivors.  So the memory of the map is bounded by the number of occupied voxels, not by the
number of frames.  ``packed(poses)`` re-places every point with one vectorised transform per
chunk straight into the (M,) x, y, z, rgb record array a PointCloud2 carries.
"""
from __future__ import annotations

import numpy as np

_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


def voxel_keys(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """(M,) int64 keys of the voxels holding (M, 3) points (21 bits per axis, +-1M voxels)."""
    q = np.floor(xyz / voxel_size).astype(np.int64) + _KEY_OFFSET
    np.clip(q, 0, (1 << _KEY_BITS) - 1, out=q)
    return (q[:, 0] << (2 * _KEY_BITS)) | (q[:, 1] << _KEY_BITS) | q[:, 2]


def one_per_voxel(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """Sorted indices of one point per occupied voxel: its first point (the smallest index), so
    that the map does not depend on the sort numpy's SIMD dispatch picks (an unstable sort, 5x
    faster than a stable one here, orders a voxel's points differently on other CPUs)."""
    keys = voxel_keys(xyz, voxel_size)
    if keys.size == 0:
        return np.zeros(0, np.intp)
    order = np.argsort(keys)
    sorted_keys = keys[order]
    starts = np.flatnonzero(np.concatenate(([True], sorted_keys[1:] != sorted_keys[:-1])))
    return np.sort(np.minimum.reduceat(order, starts))


def finite_rows(xyz: np.ndarray) -> np.ndarray:
    """(M,) bool: rows of (M, 3) with three finite coordinates (column by column: 20x faster than
    ``np.isfinite(xyz).all(axis=1)`` here)."""
    return np.isfinite(xyz[:, 0]) & np.isfinite(xyz[:, 1]) & np.isfinite(xyz[:, 2])


def confident(xyz: np.ndarray, conf: np.ndarray, conf_rel: float, conf_min: float) -> np.ndarray:
    """(M,) bool: the points (M, 3) of one chunk that enter its map cloud: finite, and conf (M,) >
    max(conf_min, conf_rel x the median positive finite conf) (conf > 0 when that is 0)."""
    finite = finite_rows(xyz) & np.isfinite(conf) & (conf > 0)
    if not finite.any():
        return finite
    threshold = max(conf_min, conf_rel * float(np.median(conf[finite])))
    return finite & (conf > threshold) if threshold > 0 else finite


def chunk_cloud(points, conf, colors, voxel_size: float, conf_rel: float, conf_min: float):
    """Confidence-filtered (``confident``), voxel-downsampled cloud of one chunk, in its frame:
    (xyz float32 (M, 3), rgb uint8 (M, 3))."""
    xyz = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    rgb = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    keep = confident(xyz, np.asarray(conf, dtype=np.float32).reshape(-1), conf_rel, conf_min)
    if not keep.any():
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    xyz, rgb = xyz[keep], rgb[keep]
    idx = one_per_voxel(xyz, voxel_size)
    return xyz[idx], rgb[idx]


def transform_points(T: np.ndarray, xyz: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """float32 (M, 3) points through a (4, 4) similarity (into ``out`` when given; one fused
    multiply-add pass per output axis is faster here than a matmul into a strided buffer)."""
    A = np.asarray(T[:3, :3], dtype=np.float32)
    t = np.asarray(T[:3, 3], dtype=np.float32)
    out = np.empty(xyz.shape, np.float32) if out is None else out
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    for k in range(3):
        out[:, k] = x * A[k, 0] + y * A[k, 1] + z * A[k, 2] + t[k]
    return out


XYZRGB = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(M, 3) uint8 -> (M,) uint32 r<<16 | g<<8 | b."""
    c = rgb.astype(np.uint32)
    return (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """(M,) uint32 r<<16 | g<<8 | b -> (M, 3) uint8."""
    return np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)


def pack_xyzrgb(xyz: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """(M,) records x, y, z float32 and rgb float32 holding the bytes of r<<16 | g<<8 | b
    (the PointCloud2 layout RViz and Foxglove read; 16 bytes per point)."""
    buf = np.empty((xyz.shape[0], 4), dtype=np.float32)
    buf[:, :3] = xyz
    buf[:, 3] = pack_rgb(rgb).view(np.float32)
    return buf.view(XYZRGB).reshape(-1)


class MapAssembly:
    """Per-chunk clouds (chunk frame; colours packed as uint32) and the fused map (map frame,
    one point per voxel after each ``merge``)."""

    def __init__(self, voxel_size: float = 0.02):
        self.voxel_size = float(voxel_size)
        self.clouds: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, chunk_id: int, xyz: np.ndarray, rgb: np.ndarray) -> None:
        """Store a chunk cloud: (n, 3) float32 in the chunk frame and (n, 3) uint8 colours."""
        self.add_packed(chunk_id, xyz, pack_rgb(np.asarray(rgb, np.uint8).reshape(-1, 3)))

    def add_packed(self, chunk_id: int, xyz: np.ndarray, rgb_packed: np.ndarray) -> None:
        self.clouds[int(chunk_id)] = (np.ascontiguousarray(xyz, np.float32),
                                      np.ascontiguousarray(rgb_packed, np.uint32))

    def num_points(self) -> int:
        return sum(len(x) for x, _ in self.clouds.values())

    def _ids(self, T_map_chunk) -> list[int]:
        return [cid for cid in sorted(self.clouds) if cid in T_map_chunk]

    def packed(self, T_map_chunk: dict[int, np.ndarray]) -> np.ndarray:
        """Every stored point placed in the map frame, as the (M,) x, y, z, rgb record array of
        ``pack_xyzrgb``: one vectorised transform per chunk written straight into the buffer."""
        ids = self._ids(T_map_chunk)
        buf = np.empty((sum(len(self.clouds[c][0]) for c in ids), 4), dtype=np.float32)
        start = 0
        for cid in ids:
            xyz, rgb = self.clouds[cid]
            end = start + len(xyz)
            transform_points(T_map_chunk[cid], xyz, out=buf[start:end, :3])
            buf[start:end, 3] = rgb.view(np.float32)
            start = end
        return buf.view(XYZRGB).reshape(-1)

    def xyz(self, T_map_chunk: dict[int, np.ndarray]) -> np.ndarray:
        """Every stored point of the chunks in ``T_map_chunk`` placed in the map frame: (M, 3)
        float32, chunk by chunk in id order (one vectorised transform per chunk into one buffer)."""
        ids = self._ids(T_map_chunk)
        out = np.empty((sum(len(self.clouds[c][0]) for c in ids), 3), dtype=np.float32)
        start = 0
        for cid in ids:
            xyz = self.clouds[cid][0]
            transform_points(T_map_chunk[cid], xyz, out=out[start:start + len(xyz)])
            start += len(xyz)
        return out

    def place(self, T_map_chunk: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every stored point in the map frame: (xyz (M, 3) f32, rgb (M, 3) u8, chunk id (M,))."""
        ids = self._ids(T_map_chunk)
        rgb = unpack_rgb(np.concatenate([self.clouds[c][1] for c in ids]) if ids else np.zeros(0, np.uint32))
        owner = np.repeat(np.array(ids, dtype=np.int64), [len(self.clouds[c][0]) for c in ids])
        return self.xyz(T_map_chunk), rgb, owner

    def insert(self, chunk_id: int, xyz: np.ndarray, rgb: np.ndarray, T_map_chunk: dict[int, np.ndarray]) -> int:
        """Store a new chunk cloud keeping only its points in voxels that no stored point (placed
        by ``T_map_chunk``) occupies yet, one per voxel; returns how many were kept.  Cost: one
        placement of the map and a sort of its voxel keys (no argsort)."""
        T = T_map_chunk[chunk_id]
        placed_new = transform_points(T, np.ascontiguousarray(xyz, np.float32))
        idx = one_per_voxel(placed_new, self.voxel_size)
        keys_new = voxel_keys(placed_new[idx], self.voxel_size)
        others = {cid: T_map_chunk[cid] for cid in self.clouds if cid in T_map_chunk and cid != chunk_id}
        if others:
            old = self.packed(others)
            keys_old = np.sort(voxel_keys(np.stack([old["x"], old["y"], old["z"]], axis=1), self.voxel_size))
            pos = np.minimum(np.searchsorted(keys_old, keys_new), max(len(keys_old) - 1, 0))
            free = keys_old[pos] != keys_new if len(keys_old) else np.ones(len(idx), bool)
            idx = idx[free]
        self.add(chunk_id, np.asarray(xyz, np.float32)[idx], np.asarray(rgb, np.uint8)[idx])
        return int(idx.size)

    def merge(self, T_map_chunk: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Place, keep one point per voxel, prune the chunk clouds to the survivors and return
        the fused (xyz, rgb) in the map frame."""
        xyz, rgb, owner = self.place(T_map_chunk)
        keep = one_per_voxel(xyz, self.voxel_size)
        kept = np.zeros(len(xyz), dtype=bool)
        kept[keep] = True
        start = 0
        for cid in self._ids(T_map_chunk):
            n = len(self.clouds[cid][0])
            mask = kept[start:start + n]
            self.clouds[cid] = (self.clouds[cid][0][mask], self.clouds[cid][1][mask])
            start += n
        return xyz[keep], rgb[keep]
