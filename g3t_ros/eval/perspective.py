"""A perspective picture of a z-up map: the viewpoint that frames it and a z-buffered point splat.

The view is a "dollhouse" view, as scanned rooms are usually shown: from above and behind the
cameras (their mean horizontal viewing direction), far enough for the whole map to fit the
vertical field of view, with everything above the highest camera + ``CUT_MARGIN_M`` cut away
(the ceiling, which would otherwise hide the room).  ``g3t report`` renders it; ``g3t view``
opens its browser view from the same viewpoint and cut.

Conventions: points and poses in the map frame (z up, metres); a view pose ``T_map_view`` is an
optical camera (x right, y down, z forward), as ``T_map_cam``; fields of view in radians.
"""
from __future__ import annotations

import numpy as np

CUT_MARGIN_M = 0.5      # the cut lies this far above the highest camera
ELEVATION_DEG = 40.0    # the view looks down at this angle
ROBUST_PERCENT = 2.0    # the framed box spans these percentiles of the points (strays left out)
UP = np.array([0.0, 0.0, 1.0])


def point_spacing(xyz: np.ndarray) -> float:
    """Median 3-D nearest-neighbour distance of a sample of 5,000 points (metres): the voxel size
    of a voxelised map; 0 for fewer than two points."""
    from scipy.spatial import cKDTree

    if len(xyz) < 2:
        return 0.0
    sample = xyz[np.random.default_rng(0).choice(len(xyz), min(len(xyz), 5_000), replace=False)]
    return float(np.median(cKDTree(xyz).query(sample, k=2)[0][:, 1]))


def cut_height(points_z: np.ndarray, cameras_z: np.ndarray) -> float | None:
    """Height (map z, m) above which points are cut away: the highest camera + CUT_MARGIN_M, or
    None when there are no cameras or no point lies above it."""
    if len(cameras_z) == 0 or len(points_z) == 0:
        return None
    z = float(np.max(cameras_z)) + CUT_MARGIN_M
    return z if float(np.max(points_z)) > z else None


def robust_box(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(low (3,), high (3,)) corners spanning the ROBUST_PERCENT..100-ROBUST_PERCENT percentiles."""
    return (np.percentile(xyz, ROBUST_PERCENT, axis=0), np.percentile(xyz, 100.0 - ROBUST_PERCENT, axis=0))


def viewing_direction(T_map_cam: np.ndarray) -> np.ndarray:
    """(3,) unit horizontal direction the cameras look along on average (their optical z axes);
    the diagonal (1, 1, 0) / sqrt(2) when they look straight up or down or there are none."""
    forward = np.asarray(T_map_cam).reshape(-1, 4, 4)[:, :3, 2].sum(axis=0) * np.array([1.0, 1.0, 0.0])
    norm = float(np.linalg.norm(forward))
    return forward / norm if norm > 1e-6 else np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)


def framing_view(xyz: np.ndarray, T_map_cam: np.ndarray, fov_y_rad: float, aspect: float = 4.0 / 3.0,
                 elevation_deg: float = ELEVATION_DEG, margin: float = 1.08) -> tuple[np.ndarray, np.ndarray]:
    """(eye (3,), target (3,)) of the view that frames the points ``xyz`` (M, 3) and the cameras
    ``T_map_cam`` (N, 4, 4): the centre of their robust box seen from behind the cameras,
    ``elevation_deg`` above the horizon, at the distance where all but ROBUST_PERCENT of a sample
    of 20,000 points, and every camera, lie within the vertical field of view ``fov_y_rad`` and the
    horizontal one of an image of width / height ``aspect``, with ``margin`` to spare."""
    xyz = np.asarray(xyz)
    sample = xyz[np.random.default_rng(0).integers(0, len(xyz), min(len(xyz), 20_000))].astype(np.float64)
    centres = np.asarray(T_map_cam, dtype=np.float64).reshape(-1, 4, 4)[:, :3, 3]
    low, high = robust_box(np.concatenate([sample, centres])) if len(sample) else (centres.min(0), centres.max(0))
    target = (low + high) / 2.0
    elevation = np.radians(elevation_deg)
    back = np.cos(elevation) * -viewing_direction(T_map_cam) + np.sin(elevation) * UP  # target -> eye
    right = np.cross(-back, UP)
    right /= np.linalg.norm(right)
    up = np.cross(right, -back)
    tan_y = np.tan(fov_y_rad / 2.0) / margin
    tan_x = tan_y * aspect

    def distance_for(points: np.ndarray) -> np.ndarray:
        """Per point r (from the target), the least eye distance d that has it in view:
        |r . up| <= tan_y (d - r . back), and so for right."""
        r = points - target
        return r @ back + np.maximum(np.abs(r @ up) / tan_y, np.abs(r @ right) / tan_x)

    need = [float(np.percentile(distance_for(sample), 100.0 - ROBUST_PERCENT))] if len(sample) else []
    need += distance_for(centres).tolist()
    return target + max(max(need, default=0.0), 0.1) * back, target


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) T_map_view of an optical camera at ``eye`` looking at ``target``, image up = map up."""
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, UP)
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def project(xyz: np.ndarray, T_map_view: np.ndarray, focal_px: float, size_wh: tuple[int, int]):
    """Pinhole projection of map points (M, 3): ((M, 2) pixel coordinates u, v, (M,) depth along
    the optical axis in metres); the principal point is the image centre."""
    R, t = T_map_view[:3, :3], T_map_view[:3, 3]
    cam = (np.asarray(xyz, dtype=np.float64) - t) @ R
    depth = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = focal_px * cam[:, :2] / depth[:, None] + np.array([size_wh[0], size_wh[1]]) / 2.0
    return uv, depth


def splat(xyz: np.ndarray, rgb: np.ndarray, T_map_view: np.ndarray, fov_y_rad: float, size_wh: tuple[int, int],
          point_m: float, max_radius_px: int = 4, background=(255, 255, 255)) -> np.ndarray:
    """(H, W, 3) uint8 image of coloured points (M, 3) seen from ``T_map_view``: each point a
    square of side ``point_m`` metres at its depth (at most 2 ``max_radius_px`` + 1 pixels), the
    nearest point winning every pixel (a z-buffer), shaded darker with distance; ``background``
    where nothing is drawn."""
    w, h = size_wh
    focal = h / 2.0 / np.tan(fov_y_rad / 2.0)
    uv, depth = project(xyz, T_map_view, focal, size_wh)
    front = depth > 1e-3
    uv, depth, colour = uv[front], depth[front], np.asarray(rgb, dtype=np.float64)[front]
    near, far = np.percentile(depth, [1.0, 99.0]) if len(depth) else (1.0, 1.0)
    colour *= (1.0 - 0.45 * np.clip((depth - near) / max(far - near, 1e-6), 0.0, 1.0))[:, None]
    radius = np.clip(np.round(focal * point_m / depth / 2.0), 0, max_radius_px).astype(np.int64)
    centre = np.floor(uv).astype(np.int64)
    pixels, depths, index = [], [], []
    for du in range(-max_radius_px, max_radius_px + 1):
        for dv in range(-max_radius_px, max_radius_px + 1):
            reach = np.flatnonzero(np.maximum(abs(du), abs(dv)) <= radius)
            u, v = centre[reach, 0] + du, centre[reach, 1] + dv
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            pixels.append(v[inside] * w + u[inside])
            depths.append(depth[reach[inside]])
            index.append(reach[inside])
    pixels, depths, index = np.concatenate(pixels), np.concatenate(depths), np.concatenate(index)
    order = np.lexsort((depths, pixels))
    first = np.ones(order.size, bool)
    first[1:] = pixels[order][1:] != pixels[order][:-1]
    image = np.empty((h * w, 3), np.uint8)
    image[:] = background
    image[pixels[order][first]] = np.round(colour[index[order][first]]).astype(np.uint8)
    return image.reshape(h, w, 3)
