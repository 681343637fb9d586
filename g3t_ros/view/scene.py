"""What the browser shows: a run's layers on one viser server, each with a GUI checkbox.

Layers (scene nodes under ``/<layer>``; a layer's checkbox appears with its first content):

* ``map``: the map's points in their colours, decimated and sent tile by tile (``tiles``), with
  a point-size slider and a "hide above z" slider, at first the dollhouse cut of
  ``g3t_ros.eval.perspective`` (everything above the highest camera + 0.5 m: the ceiling);
* ``trajectory``: the path and camera frustums (``FRUSTUM_FOV_Y_RAD``, 4:3) of keyframes spaced
  out by the frustums' size or 15 degrees (``spaced_out``, at most MAX_FRUSTUMS; the newest
  always);
* ``gravity``: each of those cameras' gravity frame, its axes after roll and pitch only
  (``eval.metrics.T_world_grav``: the camera's heading kept, its tilt removed, y along
  gravity): set beside the frustum, the tilt shows;
* ``ground_truth``: the ground-truth path and its cameras' gravity frames, brought into the map
  frame by the trajectory alignment (level in the true world: where they tilt against the
  estimate's, the map is tilted);
* ``grid``: an occupancy grid at floor height (occupied dark, free light blue, unknown clear);
* ``pose``: the newest camera pose (live).

Poses are T_map_cam (4, 4), optical camera axes (x right, y down, z forward), as viser's
frustums; the map frame is z-up, metres.  The initial view (and viser's "Reset View") frames
the map and cameras as ``eval.perspective.framing_view``.  Every method may be called from any
thread.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from g3t_ros.eval import perspective
from g3t_ros.eval.metrics import T_world_grav
from g3t_ros.geometry import rotation_error_deg
from g3t_ros.geometry.rotations import quat_xyzw_from_R
from g3t_ros.io.nav2_map import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from g3t_ros.view.tiles import MAX_POINTS, TILE_M, TiledCloud, TileUpdate, decimation_step

LAYER_LABELS = {"map": "map", "trajectory": "trajectory", "gravity": "gravity frames",
                "ground_truth": "ground truth", "grid": "occupancy grid", "pose": "newest pose"}
FRUSTUM_FOV_Y_RAD = 2.0 * math.atan(240.0 / 525.0)  # a 640x480 camera with f = 525 px (Kinect-like)
MAX_FRUSTUMS = 200
FLOOR_QUANTILE = 0.03  # without floor_z, the grid lies at this quantile of the map's z
VIEW_FOV_Y_RAD = math.radians(75.0)  # viser's initial vertical field of view
VIEW_ASPECT = 4.0 / 3.0  # the part of a browser window the GUI panel leaves free
ESTIMATE_RGB, GROUND_TRUTH_RGB, POSE_RGB = (220, 50, 30), (40, 40, 40), (30, 110, 255)
GRID_RGBA = {OCCUPIED: (30, 30, 30, 230), FREE: (190, 215, 255, 150), UNKNOWN: (0, 0, 0, 0)}


def wxyz(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) quaternions w, x, y, z (viser's order)."""
    return np.roll(quat_xyzw_from_R(R), 1, axis=-1)


def segments(positions: np.ndarray) -> np.ndarray:
    """(N, 3) path -> (N - 1, 2, 3) line segments between consecutive positions."""
    return np.stack([positions[:-1], positions[1:]], axis=1)


def spaced_out(T_map_cam: np.ndarray, min_distance_m: float, min_angle_deg: float = 15.0,
               at_most: int = MAX_FRUSTUMS) -> np.ndarray:
    """Indices of the cameras (N, 4, 4) to draw: the first, then each one at least
    ``min_distance_m`` or ``min_angle_deg`` away from the last one drawn, and the newest; evenly
    thinned to ``at_most``."""
    picked, last = [], None
    for k, T in enumerate(T_map_cam):
        if last is None or (np.linalg.norm(T[:3, 3] - last[:3, 3]) >= min_distance_m
                            or rotation_error_deg(T[:3, :3], last[:3, :3]) >= min_angle_deg):
            picked.append(k)
            last = T
    if len(T_map_cam) and picked[-1] != len(T_map_cam) - 1:
        picked.append(len(T_map_cam) - 1)
    picked = np.asarray(picked, dtype=np.int64)
    if len(picked) > at_most:
        picked = picked[np.unique(np.round(np.linspace(0, len(picked) - 1, at_most)).astype(np.int64))]
    return picked


def grid_image(grid: OccupancyGrid) -> np.ndarray:
    """(rows, cols, 4) uint8 RGBA of the cells (row 0 = lowest y, as viser lays an image's rows
    along its local +y); values between free and occupied (scale mode) shade grey."""
    cells = grid.cells.astype(np.int16)
    image = np.zeros(cells.shape + (4,), np.uint8)
    between = (cells > FREE) & (cells < OCCUPIED)
    grey = np.round(255 - 2.25 * cells[between]).astype(np.uint8)
    image[between] = np.stack([grey, grey, grey, np.full_like(grey, 200)], axis=-1)
    for value, rgba in GRID_RGBA.items():
        image[cells == value] = rgba
    return image


class ViewScene:
    """The layers on ``server`` (a ``viser.ViserServer``); ``max_points``, ``tile_m``: the map's
    point cap and tile size (``tiles.TiledCloud``); ``point_size_m`` None: 1.5 x the shown
    points' spacing."""

    def __init__(self, server, max_points: int = MAX_POINTS, tile_m: float = TILE_M, point_size_m: float | None = None):
        self.server = server
        self._lock = threading.RLock()
        self._tiles = TiledCloud(max_points, tile_m)
        self._tile_nodes: dict = {}
        self._roots: dict = {}
        self._folder = server.gui.add_folder("Layers")
        self._info = server.gui.add_markdown("waiting for data")
        self._info_lines: dict[str, str] = {}
        self._point_size_m = point_size_m
        self._point_size = self._cut = None  # the map's sliders, made with the first map
        self._cut_by_user = False
        self._map: tuple[np.ndarray, np.ndarray] | None = None
        self._T_map_cam = np.zeros((0, 4, 4))
        self._scale = 0.1  # frustum size, m (``_rescale``)
        self._frustums = 0  # drawn
        self._framed = False

    # ------------------------------------------------------------------ layers
    def _root(self, layer: str):
        """The layer's parent node, made with its checkbox on first use."""
        if layer not in self._roots:
            root = self._roots[layer] = self.server.scene.add_frame(f"/{layer}", show_axes=False)
            with self._folder:
                box = self.server.gui.add_checkbox(LAYER_LABELS[layer], initial_value=True)
            box.on_update(lambda event, root=root: setattr(root, "visible", event.target.value))
        return self._roots[layer]

    def _note(self, key: str, text: str) -> None:
        self._info_lines[key] = text
        self._info.content = "  \n".join(self._info_lines.values())

    def show_map(self, xyz: np.ndarray, rgb: np.ndarray) -> TileUpdate:
        """The map, (M, 3) float points and (M, 3) uint8 colours in the map frame; what was sent."""
        with self._lock:
            self._map = (np.asarray(xyz, dtype=np.float32), np.asarray(rgb, dtype=np.uint8))
            self._root("map")
            if len(xyz) and self._point_size is None:
                self._make_map_sliders()
            self._update_cut_range()
            update = self._send_map()
            self._rescale()
            self._frame()
            return update

    def _make_map_sliders(self) -> None:
        xyz = self._map[0]
        step = decimation_step(len(xyz), self._tiles.max_points)
        size = self._point_size_m or float(np.clip(1.5 * perspective.point_spacing(xyz[::step]), 0.002, 0.1))
        with self.server.gui.add_folder("Map"):
            self._point_size = self.server.gui.add_slider("point size (m)", 0.001, 0.1, 0.001, round(size, 3))
            top = math.ceil(float(xyz[:, 2].max()) * 100) / 100  # the range follows in _update_cut_range
            self._cut = self.server.gui.add_slider("hide above z (m)", top - 0.01, top, 0.01, top)
        self._point_size.on_update(lambda _: self._resize_points())
        self._cut.on_update(self._on_cut)

    def _update_cut_range(self) -> bool:
        """Slider range = the map's z range; while the user has not moved it, the dollhouse cut.
        Whether the cut moved."""
        xyz = self._map[0]
        if self._cut is None or not len(xyz):
            return False
        before = self._cut.value
        low, high = math.floor(float(xyz[:, 2].min()) * 100) / 100, math.ceil(float(xyz[:, 2].max()) * 100) / 100
        self._cut.min, self._cut.max = low, max(high, low + 0.01)
        if not self._cut_by_user:
            cut = perspective.cut_height(xyz[:, 2], self._T_map_cam[:, 2, 3])
            self._cut.value = round(cut, 2) if cut is not None else self._cut.max
        else:
            self._cut.value = float(np.clip(self._cut.value, self._cut.min, self._cut.max))
        return self._cut.value != before

    def _on_cut(self, event) -> None:
        if event.client is None:  # set by this class, which sends the map itself
            return
        with self._lock:
            self._cut_by_user = True
            self._send_map()

    def _send_map(self) -> TileUpdate:
        xyz, rgb = self._map
        cut = self._cut.value if self._cut is not None else None
        keep = xyz[:, 2] <= cut if cut is not None and cut < self._cut.max else None
        update = self._tiles.update(xyz, rgb, keep)
        for key in update.removed:
            self._tile_nodes.pop(key).remove()
        size = self._point_size.value if self._point_size is not None else 0.01
        for key, tile in update.changed.items():
            self._tile_nodes[key] = self.server.scene.add_point_cloud(
                "/map/tile_{}_{}_{}".format(*key), tile.xyz, tile.rgb, point_size=size, point_shape="square",
                precision="float16", position=tile.origin)
        self._note("map", f"**map** {update.points_in:,} points, {update.points_shown:,} drawn"
                          + (f" (below z = {cut:.2f} m)" if keep is not None else ""))
        return update

    def _resize_points(self) -> None:
        with self._lock:
            for node in self._tile_nodes.values():
                node.point_size = self._point_size.value

    def show_trajectory(self, T_map_cam: np.ndarray) -> None:
        """Every keyframe's camera pose (N, 4, 4): path, frustums, gravity frames."""
        with self._lock:
            T = self._T_map_cam = np.asarray(T_map_cam, dtype=np.float64).reshape(-1, 4, 4)
            self._root("trajectory")
            self._root("gravity")
            self._path("/trajectory/path", T, ESTIMATE_RGB)
            if not len(T):  # the mapper was reset
                self.server.scene.remove_by_name("/pose/camera")
            self._rescale()
            picked = spaced_out(T, self._scale)
            for i in range(len(picked), self._frustums):
                self.server.scene.remove_by_name(f"/trajectory/camera_{i}")
            for i, k in enumerate(picked):
                self.server.scene.add_camera_frustum(
                    f"/trajectory/camera_{i}", FRUSTUM_FOV_Y_RAD, 4.0 / 3.0, scale=self._scale, color=ESTIMATE_RGB,
                    thickness=1.0, thickness_units="screen", wxyz=wxyz(T[k, :3, :3]), position=T[k, :3, 3])
            self._frustums = len(picked)
            self._axes("/gravity/frames", T_world_grav(T[picked]))
            self._note("trajectory", f"**trajectory** {len(T)} keyframes ({len(picked)} cameras drawn)")
            if self._map is not None and self._update_cut_range():  # the cameras moved the cut
                self._send_map()
            self._frame()

    def _path(self, name: str, T: np.ndarray, rgb: tuple[int, int, int]) -> None:
        """Node ``name``: the line through the camera centres of T (N, 4, 4); none for N < 2."""
        if len(T) < 2:
            self.server.scene.remove_by_name(name)
            return
        self.server.scene.add_line_segments(name, segments(T[:, :3, 3]), rgb, thickness=2.0, thickness_units="screen")

    def _axes(self, name: str, T: np.ndarray) -> None:
        """Node ``name``: the axes of the frames T (N, 4, 4) (x red, y green, z blue); none for N = 0."""
        if not len(T):
            self.server.scene.remove_by_name(name)
            return
        self.server.scene.add_batched_axes(name, wxyz(T[:, :3, :3]), T[:, :3, 3],
                                           axes_length=0.6 * self._scale, axes_radius=0.03 * self._scale)

    def show_ground_truth(self, T_map_gtcam: np.ndarray, label: str) -> None:
        """Ground-truth camera poses (N, 4, 4) already in the map frame; ``label`` says how."""
        with self._lock:
            T = np.asarray(T_map_gtcam, dtype=np.float64).reshape(-1, 4, 4)
            self._root("ground_truth")
            self._path("/ground_truth/path", T, GROUND_TRUTH_RGB)
            self._axes("/ground_truth/gravity", T_world_grav(T[spaced_out(T, self._scale)]))
            self._note("ground_truth", f"**ground truth** {label}")

    def show_grid(self, grid: OccupancyGrid) -> None:
        """The occupancy grid at ``grid.floor_z``, else at the FLOOR_QUANTILE of the map's z."""
        with self._lock:
            if grid.floor_z is not None:
                z = grid.floor_z
            else:
                z = float(np.quantile(self._map[0][:, 2], FLOOR_QUANTILE)) if self._map and len(self._map[0]) else 0.0
            T = grid.T_map_grid(z)
            width, height = grid.size_m
            self._root("grid")
            self.server.scene.add_image("/grid/cells", grid_image(grid), width, height, wxyz=wxyz(T[:3, :3]),
                                        position=T[:3, :3] @ [width / 2, height / 2, 0.0] + T[:3, 3])
            self._note("grid", f"**occupancy grid** {grid.cells.shape[1]} x {grid.cells.shape[0]} cells of "
                               f"{grid.resolution:g} m at z = {z:.2f} m")

    def show_pose(self, T_map_cam: np.ndarray) -> None:
        """The newest camera pose (4, 4)."""
        with self._lock:
            self._root("pose")
            self.server.scene.add_camera_frustum(
                "/pose/camera", FRUSTUM_FOV_Y_RAD, 4.0 / 3.0, scale=1.5 * self._scale, color=POSE_RGB,
                thickness=3.0, thickness_units="screen", wxyz=wxyz(T_map_cam[:3, :3]), position=T_map_cam[:3, 3])

    # ------------------------------------------------------------------ the view
    def _rescale(self) -> None:
        """Frustum size: 1.5 % of the robust diagonal of the map (else of the path), 0.02-0.5 m."""
        points = self._map[0] if self._map is not None and len(self._map[0]) else self._T_map_cam[:, :3, 3]
        if len(points):
            low, high = perspective.robust_box(points[np.random.default_rng(0).integers(0, len(points), 20_000)])
            self._scale = float(np.clip(0.015 * np.linalg.norm(high - low), 0.02, 0.5))

    def _frame(self) -> None:
        """Point "Reset View", and the view of clients that connect later, at the whole map and
        the cameras (``eval.perspective.framing_view``); the views already open move only with
        the first map, later data leaves them where their users put them."""
        xyz = self._map[0] if self._map is not None else np.zeros((0, 3), np.float32)
        if not len(xyz):
            return
        eye, target = perspective.framing_view(xyz, self._T_map_cam, VIEW_FOV_Y_RAD, VIEW_ASPECT)
        self.server.initial_camera.look_at = target
        self.server.initial_camera.position = eye
        if not self._framed:
            self._framed = True
            for client in self.server.get_clients().values():
                client.camera.look_at, client.camera.position = target, eye
