"""The indoor scene: an axis-aligned room (floor, ceiling, 4 walls) with box furniture.

World frame z up, metres, room centred on the origin in x and y, floor at z = 0.  Every
surface is an axis-aligned rectangle ("face") with its own texture in one atlas image; a
face's texel coordinates are affine in the world coordinates of its points, so the renderer
can look colour up from the exact ray hit.  Lighting (two ceiling lamps, Lambert, falloff)
is baked into the textures: it depends on the surface point only, never on the viewpoint.

Face ids: room faces 0..5 are 2 * axis + side (side 1 = the wall at the room's upper bound
on that axis); box b has faces 6 + 6 b + 2 * axis + side (side 1 = its upper-bound face).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from g3t_ros.synth.textures import make_texture

ATLAS_WIDTH = 4096


@dataclass(frozen=True)
class RoomSize:
    """Ranges (metres) the room's half lengths in x and y and its height are drawn from, and the
    free area |x| < free_half[0], |y| < free_half[1] that furniture keeps out of."""

    half_x: tuple
    half_y: tuple
    height: tuple
    free_half: tuple


# standard: the camera path (path.py) stays within about 0.9 m of the room centre, so the nearest
# surface is always more than ~0.5 m away; large: room for paths started 1 m and more apart;
# small: surfaces at about freiburg1_rpy's depths (median 1.3 m) for a path that stays near the
# centre (``config.FAST_PATH``).
ROOMS = {"standard": RoomSize((2.8, 3.3), (2.4, 2.8), (2.6, 3.0), (1.45, 1.2)),
         "large": RoomSize((4.3, 4.8), (3.8, 4.2), (2.6, 3.0), (2.7, 2.3)),
         "small": RoomSize((1.45, 1.75), (1.3, 1.55), (2.4, 2.7), (0.65, 0.55))}


@dataclass(frozen=True)
class Box:
    """Axis-aligned box [lo, hi] (3,) metres."""

    lo: np.ndarray
    hi: np.ndarray


@dataclass(frozen=True)
class Face:
    """An axis-aligned rectangle on the plane X[axis] == value.

    u_axis, v_axis: world axes along the texture's columns and rows; u0, v0: world coordinate
    at texel column / row 0; u_sign, v_sign: +1 / -1 direction of increasing texel index.
    normal: (3,) unit normal on the visible side. atlas_xy: top-left texel in the atlas.
    """

    axis: int
    value: float
    u_axis: int
    v_axis: int
    u0: float
    v0: float
    u_sign: float
    v_sign: float
    size_px: tuple  # (w, h) texels
    normal: np.ndarray
    kind: str
    atlas_xy: tuple = (0, 0)


@dataclass
class Scene:
    room: Box
    boxes: list
    faces: list
    atlas: np.ndarray          # (Ha, Wa, 3) uint8 RGB
    px_per_m: float
    tex_coeffs: np.ndarray     # (F, 2, 4) float32: atlas (x, y) = c[0] + c[1:] . X_world
    lights: np.ndarray         # (L, 3) lamp positions
    free_half: np.ndarray      # (2,) no furniture within |x| < free_half[0], |y| < free_half[1]

    @property
    def normals(self) -> np.ndarray:
        """(F, 3) unit normal of each face on its visible side, world frame."""
        return np.array([f.normal for f in self.faces], dtype=np.float64)


def _room_faces(room: Box) -> list[tuple]:
    """(axis, side, value, normal, kind) of the six room faces, normals pointing inwards."""
    out = []
    for axis in range(3):
        for side in (0, 1):
            normal = np.zeros(3)
            normal[axis] = 1.0 if side == 0 else -1.0
            kind = "wall" if axis < 2 else ("floor" if side == 0 else "ceiling")
            out.append((axis, side, float((room.lo, room.hi)[side][axis]), normal, kind))
    return out


def _box_faces(box: Box) -> list[tuple]:
    out = []
    for axis in range(3):
        for side in (0, 1):
            normal = np.zeros(3)
            normal[axis] = -1.0 if side == 0 else 1.0
            out.append((axis, side, float((box.lo, box.hi)[side][axis]), normal, "furniture"))
    return out


def _make_face(axis: int, value: float, normal: np.ndarray, kind: str, lo: np.ndarray, hi: np.ndarray,
               px_per_m: float) -> Face:
    """Texture layout of a face: walls upright (rows go down in z), floor / ceiling along x, y."""
    if axis == 2:
        u_axis, v_axis, u_sign, v_sign = 0, 1, 1.0, 1.0
    else:
        u_axis, v_axis, u_sign, v_sign = 1 - axis, 2, 1.0, -1.0
    u0 = lo[u_axis] if u_sign > 0 else hi[u_axis]
    v0 = lo[v_axis] if v_sign > 0 else hi[v_axis]
    w = int(np.ceil((hi[u_axis] - lo[u_axis]) * px_per_m)) + 1
    h = int(np.ceil((hi[v_axis] - lo[v_axis]) * px_per_m)) + 1
    return Face(axis, value, u_axis, v_axis, float(u0), float(v0), u_sign, v_sign, (w, h), normal, kind)


def _place_furniture(rng: np.random.Generator, room: Box, count: int, free_half: np.ndarray) -> list[Box]:
    """Cabinets and shelves against the walls, a table with legs and objects on it; none
    intrudes on the camera's free zone or overlaps another."""
    boxes: list[Box] = []

    def free(lo, hi) -> bool:
        if np.all(lo[:2] < free_half) and np.all(hi[:2] > -free_half):
            return False
        margin = np.array([0.02, 0.02, 0.0])  # furniture may stand on the floor, not touch walls
        if np.any(lo < room.lo + margin - 1e-9) or np.any(hi > room.hi - 0.02 + 1e-9):
            return False
        return all(np.any(lo >= b.hi + 0.02) or np.any(hi <= b.lo - 0.02) for b in boxes)

    if count >= 6:  # a table (top + 4 legs) with an object on it, in a random corner
        sx, sy = rng.choice([-1, 1], size=2)
        size = np.array([rng.uniform(0.9, 1.3), rng.uniform(0.6, 0.8)])
        corner = np.array([sx * (room.hi[0] - 0.15 - size[0] / 2), sy * (room.hi[1] - 0.15 - size[1] / 2)])
        height = rng.uniform(0.7, 0.78)
        top_lo = np.array([*(corner - size / 2), height - 0.04])
        top_hi = np.array([*(corner + size / 2), height])
        if free(top_lo, top_hi):
            boxes.append(Box(top_lo, top_hi))
            for cx in (top_lo[0] + 0.03, top_hi[0] - 0.08):
                for cy in (top_lo[1] + 0.03, top_hi[1] - 0.08):
                    boxes.append(Box(np.array([cx, cy, 0.0]), np.array([cx + 0.05, cy + 0.05, height - 0.04])))
            obj = np.array([rng.uniform(0.2, 0.4), rng.uniform(0.15, 0.3), rng.uniform(0.1, 0.35)])
            at = corner + rng.uniform(-0.2, 0.2, size=2) * size
            boxes.append(Box(np.array([*(at - obj[:2] / 2), height]), np.array([*(at + obj[:2] / 2), height + obj[2]])))
    tries = 0
    while len(boxes) < count and tries < 500:
        tries += 1
        along = rng.integers(2)            # wall normal axis
        side = rng.integers(2)
        depth, width, height = rng.uniform(0.3, 0.7), rng.uniform(0.4, 1.5), rng.uniform(0.4, 2.0)
        lo, hi = np.zeros(3), np.zeros(3)
        other = 1 - along
        if side == 0:
            lo[along] = room.lo[along] + 0.03
            hi[along] = lo[along] + depth
        else:
            hi[along] = room.hi[along] - 0.03
            lo[along] = hi[along] - depth
        centre = rng.uniform(room.lo[other] + width / 2 + 0.03, room.hi[other] - width / 2 - 0.03)
        lo[other], hi[other] = centre - width / 2, centre + width / 2
        hi[2] = min(height, room.hi[2] - 0.3)
        if free(lo, hi):
            boxes.append(Box(lo, hi))
    return boxes


def _lighting(face: Face, lights: np.ndarray, px_per_m: float) -> np.ndarray:
    """(h, w, 1) float32 gain per texel: ambient + Lambert with soft distance falloff."""
    w, h = face.size_px
    step = 8
    us = face.u0 + face.u_sign * (np.arange(0, w + step, step) + 0.5) / px_per_m
    vs = face.v0 + face.v_sign * (np.arange(0, h + step, step) + 0.5) / px_per_m
    X = np.zeros((vs.size, us.size, 3))
    X[..., face.axis] = face.value
    X[..., face.u_axis] = us[None, :]
    X[..., face.v_axis] = vs[:, None]
    gain = np.full(X.shape[:2], 0.45)
    for lamp in lights:
        d = lamp - X
        r = np.linalg.norm(d, axis=-1)
        cos = np.clip(d @ face.normal / np.maximum(r, 1e-6), 0, 1)
        gain += 0.9 * cos / (1.0 + (r / 2.5) ** 2)
    small = gain.astype(np.float32)
    full = cv2.resize(small, (small.shape[1] * step, small.shape[0] * step), interpolation=cv2.INTER_LINEAR)
    return full[:h, :w, None]


def _pack(faces: list[Face]) -> tuple[list[Face], tuple[int, int]]:
    """Shelf-pack the face textures (1-texel border each) into an atlas of width ATLAS_WIDTH."""
    order = sorted(range(len(faces)), key=lambda i: -faces[i].size_px[1])
    placed = list(faces)
    x = y = shelf_h = 0
    for i in order:
        w, h = faces[i].size_px[0] + 2, faces[i].size_px[1] + 2
        if w > ATLAS_WIDTH:
            raise ValueError(f"face texture {w} texels wide exceeds the atlas width {ATLAS_WIDTH}")
        if x + w > ATLAS_WIDTH:
            x, y, shelf_h = 0, y + shelf_h, 0
        f = faces[i]
        placed[i] = Face(f.axis, f.value, f.u_axis, f.v_axis, f.u0, f.v0, f.u_sign, f.v_sign, f.size_px,
                         f.normal, f.kind, (x + 1, y + 1))
        x += w
        shelf_h = max(shelf_h, h)
    return placed, (ATLAS_WIDTH, y + shelf_h)


def _tex_coeffs(face: Face, px_per_m: float) -> np.ndarray:
    """(2, 4): atlas x, y (remap convention: integer = texel centre) = c[0] + c[1:] . X."""
    c = np.zeros((2, 4))
    for row, (axis, origin, sign, start) in enumerate(((face.u_axis, face.u0, face.u_sign, face.atlas_xy[0]),
                                                       (face.v_axis, face.v0, face.v_sign, face.atlas_xy[1]))):
        c[row, 1 + axis] = sign * px_per_m
        c[row, 0] = start - 0.5 - sign * px_per_m * origin
    return c


def make_scene(rng: np.random.Generator, boxes: int = 8, px_per_m: float = 200.0, room_size: str = "standard") -> Scene:
    """A random room of ``ROOMS[room_size]`` (standard: about 6 x 5 x 2.8 m) with ``boxes`` pieces of furniture."""
    size = ROOMS[room_size]
    half = np.array([rng.uniform(*size.half_x), rng.uniform(*size.half_y)])
    room = Box(np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], rng.uniform(*size.height)]))
    free_half = np.array(size.free_half, dtype=np.float64)
    furniture = _place_furniture(rng, room, boxes, free_half)
    lights = np.array([[sx * half[0] / 2, rng.uniform(-0.5, 0.5), room.hi[2] - 0.05] for sx in (-1, 1)])
    specs = [(spec, room) for spec in _room_faces(room)] + [(spec, b) for b in furniture for spec in _box_faces(b)]
    faces = [_make_face(axis, value, normal, kind, owner.lo, owner.hi, px_per_m)
             for (axis, _side, value, normal, kind), owner in specs]
    faces, (aw, ah) = _pack(faces)
    atlas = np.zeros((ah, aw, 3), np.uint8)
    for face in faces:
        w, h = face.size_px
        tex = make_texture(rng, h, w, face.kind, px_per_m).astype(np.float32) * _lighting(face, lights, px_per_m)
        x, y = face.atlas_xy
        atlas[y - 1:y + h + 1, x - 1:x + w + 1] = cv2.copyMakeBorder(
            np.clip(tex, 0, 255).astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_REPLICATE)
    coeffs = np.stack([_tex_coeffs(f, px_per_m) for f in faces]).astype(np.float32)
    return Scene(room, furniture, faces, atlas, px_per_m, coeffs, lights, free_half)
