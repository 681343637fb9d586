"""write figures and a Markdown summary of a run directory

``g3t report RUN_DIR [--out DIR] [--align sim3] [--vertical-axis z]``

Run directory layout (what ``g3t map --out DIR``, the ROS replay and the mapper's save_map write):

- ``trajectory.txt``  estimated camera poses T_map_cam, TUM format (required)
- ``groundtruth.txt`` ground-truth poses, TUM format (optional; enables every error figure)
- ``map.ply``         fused map, xyz + rgb, in the map frame (optional)
- ``chunks.json``     optional: ``{"chunks": [{"chunk_id": 0, "kind": "sequential", "stamps_ns": [...]}, ...]}``
                      (or ``first_stamp_ns`` / ``last_stamp_ns`` instead of ``stamps_ns``, as the mapper writes)
- ``metrics.json``    optional: a JSON object of the run's own figures (timings, counts); may also
                      hold the ``chunks`` list instead of chunks.json
- ``gt_cloud.ply``    optional ground-truth cloud in the ground-truth world (``g3t eval
                      --save-gt-cloud``); with map.ply and groundtruth.txt adds ACC, COMP, NC

Outputs (in --out, default RUN_DIR): ``report.md``, ``eval.json`` (evaluate_trajectories' dict),
``trajectory_topdown.png``, ``vertical_error.png``, ``chunk_errors.png``, ``map_topdown.png``,
``map_perspective.png`` (the map in the map frame from above and behind the cameras, the part
above them cut away, with the estimated path; ``g3t_ros.eval.perspective``) (each figure only when
its inputs exist).
"""
from __future__ import annotations

import json
import pathlib

import numpy as np

from g3t_ros.eval import perspective

FIGURES = {
    "trajectory": "trajectory_topdown.png",
    "vertical": "vertical_error.png",
    "chunks": "chunk_errors.png",
    "map": "map_topdown.png",
    "perspective": "map_perspective.png",
}


class ReportError(ValueError):
    """The run directory cannot be reported on (missing or unreadable inputs)."""


def load_chunks(run_dir: pathlib.Path, run_metrics: dict) -> tuple[list[dict], int]:
    """Chunk records from chunks.json (or metrics.json['chunks']) -> (records, loop chunks skipped).

    A record names its frames by ``stamps_ns`` (list of int ns) or, as the mapper's chunks.json
    does, by ``first_stamp_ns`` / ``last_stamp_ns``; a loop chunk spans two distant places, so
    without ``stamps_ns`` it is skipped (counted).  Returned records carry ``chunk_id``, ``kind``
    and either ``stamps_ns`` (array) or ``span_ns`` (first, last), the other None.
    """
    path = run_dir / "chunks.json"
    records = json.loads(path.read_text()) if path.is_file() else run_metrics
    chunks = records.get("chunks", []) if isinstance(records, dict) else records
    if not isinstance(chunks, list):
        raise ReportError(f"{path}: 'chunks' must be a list")
    out, skipped_loops = [], 0
    for i, chunk in enumerate(chunks):
        try:
            kind = str(chunk.get("kind", "sequential"))
            stamps, span = None, None
            if "stamps_ns" in chunk:
                stamps = np.asarray(chunk["stamps_ns"], dtype=np.int64).ravel()
            elif kind == "loop":
                skipped_loops += 1
                continue
            else:
                span = (int(chunk["first_stamp_ns"]), int(chunk["last_stamp_ns"]))
        except (AttributeError, KeyError, TypeError, ValueError) as err:
            raise ReportError(f"chunk record {i}: needs 'stamps_ns' (list of int ns) or "
                              f"'first_stamp_ns' and 'last_stamp_ns' ({err!r})") from err
        out.append({"chunk_id": chunk.get("chunk_id", i), "kind": kind, "stamps_ns": stamps, "span_ns": span})
    return out, skipped_loops


def chunk_errors(comparison, chunks: list[dict]) -> list[dict]:
    """Per chunk: APE_t RMSE and median |vertical error| of its frames' associated pairs."""
    rows = []
    for chunk in chunks:
        q = comparison.est_stamps_ns
        if chunk["stamps_ns"] is not None:
            member = np.isin(q, chunk["stamps_ns"])
        else:
            member = (q >= chunk["span_ns"][0]) & (q <= chunk["span_ns"][1])
        if not member.any():
            continue
        rows.append({"chunk_id": chunk["chunk_id"], "kind": chunk["kind"], "pairs": int(member.sum()),
                     "APE_t": float(np.sqrt(np.mean(comparison.translation_errors[member] ** 2))),
                     "delta_y": float(np.median(np.abs(comparison.vertical_errors[member])))})
    return rows


def _horizontal(vertical_axis: int) -> list[int]:
    """Axes (a, b) of the top-down view, right-handed seen from above: (x, y) for z-up."""
    return [(vertical_axis + 1) % 3, (vertical_axis + 2) % 3]


def point_colours(xyz: np.ndarray, rgb: np.ndarray | None, vertical_axis: int) -> np.ndarray:
    """(M, 3) float colours in [0, 1]: the points' own, or viridis by height without colours."""
    if rgb is not None:
        return rgb.astype(np.float64) / 255.0
    import matplotlib

    height = xyz[:, vertical_axis]
    span = max(float(np.ptp(height)), 1e-9)
    return matplotlib.colormaps["viridis"]((height - height.min()) / span)[:, :3]


def render_topdown(xyz: np.ndarray, rgb: np.ndarray | None, vertical_axis: int, max_pixels: int = 1600):
    """Rasterise a cloud seen from above: per pixel the colour of the highest point.

    The pixel is the cloud's point spacing (``perspective.point_spacing``), so surfaces render
    without holes; at most ``max_pixels`` on a side.  Returns (image (h, w, 4) RGBA, transparent where
    empty; extent).
    """
    a, b = _horizontal(vertical_axis)
    lo, hi = xyz[:, [a, b]].min(axis=0), xyz[:, [a, b]].max(axis=0)
    cell = max(float((hi - lo).max()) / max_pixels, perspective.point_spacing(xyz), 1e-6)
    pixels = int(np.ceil(float((hi - lo).max()) / cell)) + 1
    cols = np.minimum(((xyz[:, a] - lo[0]) / cell).astype(np.int64), pixels - 1)
    rows = np.minimum(((xyz[:, b] - lo[1]) / cell).astype(np.int64), pixels - 1)
    w, h = int(cols.max()) + 1, int(rows.max()) + 1
    image = np.zeros((h, w, 4))
    order = np.argsort(xyz[:, vertical_axis], kind="stable")  # later (higher) points overwrite
    colour = point_colours(xyz, rgb, vertical_axis)
    image[rows[order], cols[order], :3] = colour[order]
    image[rows[order], cols[order], 3] = 1.0
    return image, (lo[0], lo[0] + w * cell, lo[1], lo[1] + h * cell)


def render_perspective(xyz_map: np.ndarray, rgb: np.ndarray | None, T_map_cam: np.ndarray,
                       size_wh: tuple[int, int] = (1200, 900), fov_y_deg: float = 60.0):
    """The map (z-up map frame, (M, 3)) in the dollhouse view of ``g3t_ros.eval.perspective``:
    returns (image (H, W, 3) uint8, the camera centres' pixels (N, 2) (NaN behind the view),
    the cut height or None)."""
    fov = np.radians(fov_y_deg)
    cut = perspective.cut_height(xyz_map[:, 2], T_map_cam[:, 2, 3])
    keep = xyz_map[:, 2] <= cut if cut is not None else np.ones(len(xyz_map), bool)
    eye, target = perspective.framing_view(xyz_map[keep], T_map_cam, fov)
    T_map_view = perspective.look_at(eye, target)
    colour = 255.0 * point_colours(xyz_map, rgb, 2)[keep]
    image = perspective.splat(xyz_map[keep], colour, T_map_view, fov, size_wh,
                               2.0 * perspective.point_spacing(xyz_map[keep]))
    focal = size_wh[1] / 2.0 / np.tan(fov / 2.0)
    uv, depth = perspective.project(T_map_cam[:, :3, 3], T_map_view, focal, size_wh)
    uv[depth <= 0] = np.nan
    return image, uv, cut


def _plot_trajectory(path, comparison, est_positions, vertical_axis, axis_names):
    import matplotlib.pyplot as plt

    a, b = _horizontal(vertical_axis)
    fig, ax = plt.subplots(figsize=(7, 6.5), dpi=120)
    if comparison is not None:
        gt_p, est_p = comparison.T_gt[:, :3, 3], comparison.T_est_aligned[:, :3, 3]
        err = comparison.translation_errors
        step = max(1, len(err) // 60)
        for i in range(0, len(err), step):
            ax.plot([gt_p[i, a], est_p[i, a]], [gt_p[i, b], est_p[i, b]], color="tab:red", lw=0.6, alpha=0.5)
        ax.plot(gt_p[:, a], gt_p[:, b], color="black", lw=1.6, label="ground truth")
        ax.plot(est_p[:, a], est_p[:, b], color="tab:blue", lw=1.2, label=f"estimate ({comparison.align}-aligned)")
        ax.plot([], [], color="tab:red", lw=0.6, label="error (sampled)")
        ax.plot(gt_p[0, a], gt_p[0, b], "o", color="black", ms=6, label="start")
    else:
        ax.plot(est_positions[:, a], est_positions[:, b], color="tab:blue", lw=1.2, label="estimate")
        ax.plot(est_positions[0, a], est_positions[0, b], "o", color="tab:blue", ms=6, label="start")
    ax.set_xlabel(f"{axis_names[a]} [m]")
    ax.set_ylabel(f"{axis_names[b]} [m]")
    ax.set_title("Trajectory, top-down")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_vertical(path, comparison, summary):
    import matplotlib.pyplot as plt

    t = (comparison.stamps_ns - comparison.stamps_ns[0]) * 1e-9
    dv = comparison.vertical_errors
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.5), dpi=120, sharex=True)
    ax1.plot(t, dv, color="tab:purple", lw=1.2)
    ax1.axhline(0.0, color="black", lw=0.8)
    ax1.fill_between(t, -summary["delta_y"], summary["delta_y"], color="tab:purple", alpha=0.12,
                     label=f"delta_y = median |error| = {summary['delta_y']:.4f} m")
    ax1.set_ylabel(f"vertical error ({summary['vertical_axis']}) [m]")
    ax1.set_title(f"Vertical error after {comparison.align} alignment")
    ax1.legend(loc="upper left", fontsize=9)
    ax1.grid(True, alpha=0.3)
    ax2.plot(t, comparison.translation_errors, color="tab:red", lw=1.2)
    ax2.axhline(summary["APE_t"], color="tab:red", ls="--", lw=0.8, label=f"APE_t (RMSE) = {summary['APE_t']:.4f} m")
    ax2.set_xlabel("time since first pair [s]")
    ax2.set_ylabel("position error [m]")
    ax2.legend(loc="upper left", fontsize=9)
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_chunks(path, rows):
    import matplotlib.pyplot as plt

    ids = [str(r["chunk_id"]) for r in rows]
    colours = ["tab:orange" if r["kind"] == "loop" else "tab:blue" for r in rows]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(max(6, 0.35 * len(rows) + 2), 5.5), dpi=120, sharex=True)
    ax1.bar(ids, [r["APE_t"] for r in rows], color=colours)
    ax1.set_ylabel("APE_t (RMSE) [m]")
    ax1.set_title("Per-chunk errors (blue: sequential, orange: loop)")
    ax2.bar(ids, [r["delta_y"] for r in rows], color=colours)
    ax2.set_ylabel("delta_y [m]")
    ax2.set_xlabel("chunk id")
    for ax in (ax1, ax2):
        ax.grid(True, axis="y", alpha=0.3)
    if len(rows) > 30:
        ax2.set_xticks(ids[:: int(np.ceil(len(rows) / 30))])
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_map(path, xyz, rgb, vertical_axis, axis_names, comparison, est_positions):
    import matplotlib.pyplot as plt

    a, b = _horizontal(vertical_axis)
    image, extent = render_topdown(xyz, rgb, vertical_axis)
    fig, ax = plt.subplots(figsize=(7, 6.5), dpi=120)
    ax.set_facecolor("white")
    ax.imshow(image, origin="lower", extent=extent, interpolation="nearest")
    if comparison is not None:
        gt_p = comparison.T_gt[:, :3, 3]
        ax.plot(gt_p[:, a], gt_p[:, b], color="black", lw=1.0, alpha=0.8, label="ground-truth path")
        est_p = comparison.T_est_aligned[:, :3, 3]
    else:
        est_p = est_positions
    ax.plot(est_p[:, a], est_p[:, b], color="red", lw=1.0, alpha=0.9, label="estimated path")
    ax.set_xlabel(f"{axis_names[a]} [m]")
    ax.set_ylabel(f"{axis_names[b]} [m]")
    frame = "ground-truth world (aligned)" if comparison is not None else "map frame"
    ax.set_title(f"Map, top-down ({len(xyz):,} points, {frame})")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_perspective(path, xyz_map, rgb, T_map_cam):
    import matplotlib.pyplot as plt

    image, uv, cut = render_perspective(xyz_map, rgb, T_map_cam)
    fig, ax = plt.subplots(figsize=(10, 7.5), dpi=120)
    ax.imshow(image, interpolation="antialiased")
    ax.plot(uv[:, 0], uv[:, 1], color="red", lw=1.6, label="estimated path")
    ax.plot(uv[:1, 0], uv[:1, 1], "o", color="red", ms=6, label="start")
    ax.set_xlim(0, image.shape[1])
    ax.set_ylim(image.shape[0], 0)
    ax.set_axis_off()
    above = f", points above z = {cut:.2f} m cut away" if cut is not None else ""
    ax.set_title(f"Map in perspective ({len(xyz_map):,} points, map frame{above})")
    ax.legend(loc="lower right", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _markdown(run_dir, summary, rows, run_metrics, figures, notes) -> str:
    lines = [f"# g3t report: `{run_dir}`", ""]
    if summary is not None:
        lines += ["## Trajectory", "", "| metric | value |", "| --- | --- |",
                  f"| APE_t (RMSE) | {summary['APE_t']:.4f} m |",
                  f"| APE_t mean / median / max | {summary['APE_t_mean']:.4f} / {summary['APE_t_median']:.4f} / "
                  f"{summary['APE_t_max']:.4f} m |",
                  f"| APE_R (RMSE) | {summary['APE_R']:.3f} deg |",
                  f"| delta_y (median vertical error, {summary['vertical_axis']} axis) | {summary['delta_y']:.4f} m "
                  f"|",
                  f"| alignment | {summary['align']}, scale {summary['scale']:.4f} |",
                  f"| pose pairs | {summary['pairs']} ({summary['est_poses']} estimated, {summary['gt_poses']} ground "
                  f"truth) |"]
        if "ACC" in summary:
            lines += [f"| ACC / COMP (mean) | {summary['ACC']:.4f} / {summary['COMP']:.4f} m (voxel "
                      f"{summary['voxel']} m) |",
                      f"| NC | {summary['NC']:.4f} |"]
        lines.append("")
    if rows:
        lines += ["## Chunks", "", "| chunk | kind | pairs | APE_t [m] | delta_y [m] |",
                  "| --- | --- | --- | --- | --- |"]
        lines += [f"| {r['chunk_id']} | {r['kind']} | {r['pairs']} | {r['APE_t']:.4f} | {r['delta_y']:.4f} |"
                  for r in rows]
        lines.append("")
    if run_metrics:
        scalars = {k: v for k, v in run_metrics.items()
                   if isinstance(v, (int, float, str, bool)) and k not in (summary or {})}
        if scalars:
            lines += ["## Run", "", "| key | value |", "| --- | --- |"]
            lines += [f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in scalars.items()]
            lines.append("")
    if figures:
        lines += ["## Figures", ""] + [f"![{name}]({name})" for name in figures] + [""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(lines)


def write_report(run_dir, out_dir=None, align="sim3", vertical_axis="z", max_diff_ns=20_000_000,
                 max_map_points=2_000_000, voxel=0.02) -> dict:
    """Write report.md, eval.json and the figures; returns {"summary", "figures", "notes", "chunks"}."""
    import matplotlib

    matplotlib.use("Agg")
    from g3t_ros.eval.metrics import compare_trajectories, summarize, vertical_axis_index
    from g3t_ros.io.ply import read_ply
    from g3t_ros.io.trajectory import read_tum_trajectory

    run_dir = pathlib.Path(run_dir)
    out_dir = pathlib.Path(out_dir) if out_dir else run_dir
    if not run_dir.is_dir():
        raise ReportError(f"run directory not found: {run_dir}")
    est = read_tum_trajectory(run_dir / "trajectory.txt")
    if len(est) == 0:
        raise ReportError(f"{run_dir / 'trajectory.txt'} holds no poses")
    v = vertical_axis_index(vertical_axis)
    axis_names = ("x", "y", "z")
    out_dir.mkdir(parents=True, exist_ok=True)
    notes = [f"trajectory.txt: skipped {est.skipped_lines} malformed line(s)"] if est.skipped_lines else []
    metrics_path = run_dir / "metrics.json"
    run_metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else {}
    if not isinstance(run_metrics, dict):
        raise ReportError(f"{metrics_path}: expected a JSON object")
    comparison = summary = None
    rows: list[dict] = []
    if (run_dir / "groundtruth.txt").is_file():
        gt = read_tum_trajectory(run_dir / "groundtruth.txt")
        comparison = compare_trajectories(est, gt, align, v, max_diff_ns)
        summary = summarize(comparison)
        chunks, skipped_loops = load_chunks(run_dir, run_metrics)
        rows = chunk_errors(comparison, chunks)
        if skipped_loops:
            notes.append(f"{skipped_loops} loop chunk(s) without 'stamps_ns' left out of the per-chunk errors")
    else:
        notes.append("no groundtruth.txt: error figures skipped")
    figures = []
    est_positions = est.T_world_cam[:, :3, 3]
    _plot_trajectory(out_dir / FIGURES["trajectory"], comparison, est_positions, v, axis_names)
    figures.append(FIGURES["trajectory"])
    if comparison is not None:
        _plot_vertical(out_dir / FIGURES["vertical"], comparison, summary)
        figures.append(FIGURES["vertical"])
    if rows:
        _plot_chunks(out_dir / FIGURES["chunks"], rows)
        figures.append(FIGURES["chunks"])
    if (run_dir / "map.ply").is_file():
        xyz, rgb = read_ply(run_dir / "map.ply")
        xyz = xyz.astype(np.float64)
        if xyz.shape[0] == 0:
            notes.append("map.ply holds no points")
        else:
            xyz_map = xyz
            if comparison is not None:
                xyz = xyz @ comparison.S_gt_est[:3, :3].T + comparison.S_gt_est[:3, 3]
                if (run_dir / "gt_cloud.ply").is_file():
                    from g3t_ros.eval.pointcloud import cloud_metrics

                    summary.update(cloud_metrics(xyz, read_ply(run_dir / "gt_cloud.ply")[0], voxel=voxel))
            if xyz.shape[0] > max_map_points:
                keep = np.random.default_rng(0).choice(xyz.shape[0], max_map_points, replace=False)
                xyz, xyz_map, rgb = xyz[keep], xyz_map[keep], None if rgb is None else rgb[keep]
                notes.append(f"map renders drew a random {max_map_points:,} of its points")
            _plot_map(out_dir / FIGURES["map"], xyz, rgb, v, axis_names, comparison, est_positions)
            figures.append(FIGURES["map"])
            _plot_perspective(out_dir / FIGURES["perspective"], xyz_map, rgb, est.T_world_cam)
            figures.append(FIGURES["perspective"])
    if summary is not None:
        (out_dir / "eval.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "report.md").write_text(_markdown(run_dir, summary, rows, run_metrics, figures, notes))
    return {"summary": summary, "figures": figures, "notes": notes, "chunks": rows}
