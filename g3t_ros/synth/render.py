"""Exact ray casting of the box scene, vectorised over pixels in float32.

For a camera at T_world_cam = [R | o] and pixel (u, v) (integer = pixel centre), the point at
optical depth z is X = o + z d(u, v) with d = R K^-1 [u, v, 1]; each component of d is a
row term plus a column term, so the whole image of d costs three outer sums.  The plane
X[k] = c is met at z = (c - o[k]) / d[k]: the room is the exit of the ray from the room box,
furniture the entry into each box (slab test), restricted to the box's image rectangle.
Colour comes from the atlas at the hit's texel coordinates (cv2.remap, bilinear).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from g3t_ros.synth.scene import Scene

_AXIS_CODES = np.arange(0, 6, 2, dtype=np.uint8)[:, None, None]  # 2 * axis
NEAR = 0.05  # metres: boxes closer than this to the image plane are clipped for their image rectangle


class Renderer:
    """Renders (rgb uint8 (H, W, 3), depth float32 (H, W) metres, face_id uint8 (H, W)) with
    ``threads`` threads (the result does not depend on it)."""

    def __init__(self, scene: Scene, K: np.ndarray, width: int, height: int, threads: int = 2):
        K = np.asarray(K, dtype=np.float64)
        if abs(K[0, 1]) > 1e-12:
            raise ValueError("renderer supports zero-skew intrinsics only")
        if len(scene.faces) > 255:
            raise ValueError("too many faces for uint8 face ids")
        self.scene, self.K, self.width, self.height = scene, K, int(width), int(height)
        self._xn = ((np.arange(width) - K[0, 2]) / K[0, 0]).astype(np.float32)
        self._yn = ((np.arange(height) - K[1, 2]) / K[1, 1]).astype(np.float32)
        self._box_lo = np.array([b.lo for b in scene.boxes], dtype=np.float64).reshape(-1, 3)
        self._box_hi = np.array([b.hi for b in scene.boxes], dtype=np.float64).reshape(-1, 3)
        self._coeffs = scene.tex_coeffs  # (F, 2, 4)
        self._luts = [[_lut(self._coeffs[:, row, 1 + axis]) for axis in range(3)] for row in range(2)]
        self.threads = max(1, int(threads))
        self._executor: ThreadPoolExecutor | None = None
        # corners of each box, (B, 8, 3), and the 12 edges as corner index pairs
        bits = np.array([[(i >> a) & 1 for a in range(3)] for i in range(8)])
        self._corners = np.where(bits[None], self._box_hi[:, None], self._box_lo[:, None])
        self._edges = np.array([(i, i | (1 << a)) for i in range(8) for a in range(3) if not i & (1 << a)])

    def _box_rects(self, R: np.ndarray, o: np.ndarray) -> list[list[tuple[int, int, int, int] | None]]:
        """For each of N poses (R (N, 3, 3), o (N, 3)) and each box, the image rectangle
        (r0, r1, c0, c1) covering the box, near-plane clipped; None if unseen."""
        if not len(self.scene.boxes):
            return [[] for _ in range(len(R))]
        P = (self._corners[None] - o[:, None, None]) @ R[:, None]  # camera-frame corners (N, B, 8, 3)
        front = P[..., 2] > NEAR
        Pi, Pj = P[:, :, self._edges[:, 0]], P[:, :, self._edges[:, 1]]
        crossing = front[..., self._edges[:, 0]] != front[..., self._edges[:, 1]]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (NEAR - Pi[..., 2]) / (Pj[..., 2] - Pi[..., 2])
            Q = np.concatenate([P, Pi + s[..., None] * (Pj - Pi)], axis=2)  # corners, then edge cuts
            u = self.K[0, 0] * Q[..., 0] / Q[..., 2] + self.K[0, 2]
            v = self.K[1, 1] * Q[..., 1] / Q[..., 2] + self.K[1, 2]
        kept = np.concatenate([front, crossing], axis=2)
        with np.errstate(invalid="ignore"):  # unseen boxes: infinite bounds, dropped below
            c0 = np.maximum(np.floor(np.where(kept, u, np.inf).min(axis=2)), 0)
            c1 = np.minimum(np.ceil(np.where(kept, u, -np.inf).max(axis=2)) + 1, self.width)
            r0 = np.maximum(np.floor(np.where(kept, v, np.inf).min(axis=2)), 0)
            r1 = np.minimum(np.ceil(np.where(kept, v, -np.inf).max(axis=2)) + 1, self.height)
            seen = front.any(axis=2) & (c0 < c1) & (r0 < r1)
        bounds = np.where(seen[..., None], np.stack([r0, r1, c0, c1], axis=-1), 0).astype(np.int64).tolist()
        return [[tuple(rect) if box_seen else None for rect, box_seen in zip(pose_bounds, pose_seen)]
                for pose_bounds, pose_seen in zip(bounds, seen.tolist())]

    def render(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """View from camera-to-world pose (4, 4): rgb, depth (metres along the optical axis,
        the TUM convention) and the id of the face seen at each pixel (see scene.py).

        The image is cast in horizontal bands, one per thread (numpy and OpenCV release the GIL).
        """
        edges = np.linspace(0, self.height, self.threads + 1).astype(int)
        return self.render_rows(np.repeat(np.asarray(T_world_cam, dtype=np.float64)[None], self.threads, 0), edges)

    def render_rows(self, T_world_cam_bands: np.ndarray, edges) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As ``render``, with rows edges[k]:edges[k + 1] seen from pose T_world_cam_bands[k]
        ((B, 4, 4); edges (B + 1,) increasing from 0 to the height): a rolling shutter's bands.
        A band renders exactly as the same rows of ``render`` from its pose."""
        T = np.asarray(T_world_cam_bands, dtype=np.float64).reshape(-1, 4, 4)
        edges = np.asarray(edges).astype(int)
        if edges.size != len(T) + 1 or edges[0] != 0 or edges[-1] != self.height or np.any(np.diff(edges) < 0):
            raise ValueError(f"row band edges must rise from 0 to {self.height}, one more than the {len(T)} poses")
        out = (np.empty((self.height, self.width, 3), np.uint8), np.empty((self.height, self.width), np.float32),
               np.empty((self.height, self.width), np.uint8))
        rects = self._box_rects(T[:, :3, :3], T[:, :3, 3])
        jobs = [(T[k, :3, :3], T[k, :3, 3], rects[k], (int(edges[k]), int(edges[k + 1])))
                for k in range(len(T)) if edges[k + 1] > edges[k]]
        groups = [group for group in np.array_split(np.arange(len(jobs)), min(self.threads, len(jobs))) if group.size]
        if len(groups) == 1:
            self._render_jobs(jobs, out)
        else:
            for future in [self._pool().submit(self._render_jobs, [jobs[k] for k in group], out) for group in groups]:
                future.result()
        return out

    def _render_jobs(self, jobs: list, out) -> None:
        """Each (R, o, rects, band) of ``jobs`` into ``out``, one after the other."""
        for job in jobs:
            self._render_band(*job, out)

    def _pool(self) -> ThreadPoolExecutor:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=self.threads, thread_name_prefix="synth-render")
        return self._executor

    def _render_band(self, R: np.ndarray, o: np.ndarray, rects: list, band: tuple[int, int], out) -> None:
        """Rows band[0]:band[1] of (rgb, depth, face) in ``out``."""
        r0, r1 = band
        Rf = R.astype(np.float32)
        d = np.empty((3, r1 - r0, self.width), np.float32)
        for k in range(3):
            np.add.outer(Rf[k, 1] * self._yn[r0:r1] + Rf[k, 2], Rf[k, 0] * self._xn, out=d[k])
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            inv = np.float32(1.0) / d
            positive = inv > 0
            # face codes per axis: the room is left through the upper wall when moving up the
            # axis, a box is entered through its upper face when moving down it
            exit_code = positive.astype(np.uint8) + _AXIS_CODES
            enter_code = (~positive).astype(np.uint8) + _AXIS_CODES
            lo = (self.scene.room.lo - o).astype(np.float32)[:, None, None]
            hi = (self.scene.room.hi - o).astype(np.float32)[:, None, None]
            t_exit = np.maximum(lo * inv, hi * inv)        # (3, h, W): exit through each slab
            depth, face = _select(t_exit, exit_code, np.less)
            for b, rect in enumerate(rects):
                if rect is not None and rect[0] < r1 and rect[1] > r0:
                    clipped = (max(rect[0], r0) - r0, min(rect[1], r1) - r0, rect[2], rect[3])
                    self._cast_box(b, clipped, o, inv, enter_code, depth, face)
        rgb, depth_out, face_out = out
        depth_out[r0:r1], face_out[r0:r1] = depth, face
        self._shade(d, o, depth, face, rgb[r0:r1])

    def _cast_box(self, b: int, rect, o, inv, enter_code, depth, face) -> None:
        """Slab test of box b inside ``rect`` (band coordinates); updates depth and face where nearer."""
        r0, r1, c0, c1 = rect
        roi = (slice(None), slice(r0, r1), slice(c0, c1))
        inv_r = inv[roi]
        t_lo = (self._box_lo[b] - o).astype(np.float32)[:, None, None] * inv_r
        t_hi = (self._box_hi[b] - o).astype(np.float32)[:, None, None] * inv_r
        t_near, ids = _select(np.minimum(t_lo, t_hi), enter_code[roi], np.greater)
        t_far = np.maximum(t_lo, t_hi).min(axis=0)
        depth_r = depth[r0:r1, c0:c1]
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < depth_r)
        ids += np.uint8(6 + 6 * b)
        np.copyto(depth_r, t_near, where=hit)
        np.copyto(face[r0:r1, c0:c1], ids, where=hit)

    def _shade(self, d: np.ndarray, o: np.ndarray, depth: np.ndarray, face: np.ndarray, rgb: np.ndarray) -> None:
        """Atlas lookup into ``rgb``: texel (x, y) = c0 + c . X with X = o + depth d, per face."""
        maps = []
        for row in range(2):
            c = self._coeffs[:, row]                                  # (F, 4)
            offset = (c[:, 0] + c[:, 1:] @ o.astype(np.float32)).astype(np.float32)
            acc = cv2.LUT(face, self._luts[row][0]) * d[0]
            acc += cv2.LUT(face, self._luts[row][1]) * d[1]
            acc += cv2.LUT(face, self._luts[row][2]) * d[2]
            acc *= depth
            acc += cv2.LUT(face, _lut(offset))
            maps.append(acc)
        cv2.remap(self.scene.atlas, maps[0], maps[1], cv2.INTER_LINEAR, dst=rgb, borderMode=cv2.BORDER_REPLICATE)


def _lut(values: np.ndarray) -> np.ndarray:
    """256-entry float32 lookup table for cv2.LUT (unused ids map to 0)."""
    table = np.zeros(256, np.float32)
    table[: values.size] = values
    return table


def _select(t: np.ndarray, codes: np.ndarray, better) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the best of the three axis values t[k] (``better`` = np.less or np.greater)
    and the code of that axis: ((H, W) float32, (H, W) uint8)."""
    best, code = t[0].copy(), codes[0].copy()
    for k in (1, 2):
        wins = better(t[k], best)
        np.copyto(best, t[k], where=wins)
        np.copyto(code, codes[k], where=wins)
    return best, code
