"""``g3t report RUN_DIR``: figures, Markdown summary, run-directory layout."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.cli import main
from g3t_ros.eval.metrics import evaluate_trajectories
from g3t_ros.eval.report import render_topdown
from g3t_ros.io.ply import write_ply
from g3t_ros.io.trajectory import read_tum_trajectory, write_tum_trajectory

os.environ.setdefault("MPLBACKEND", "Agg")


def make_run(run_dir, with_gt=True):
    """A 120-pose loop (z-up world), its estimate (Sim(3) + vertical drift), a coloured map, chunks."""
    n = 120
    t = np.linspace(0, 2 * np.pi, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.stack([3 * np.cos(t), 2 * np.sin(t), 1.2 + 0.1 * np.sin(3 * t)], axis=1)
    T[:, :3, :3] = Rotation.from_euler("z", t[:, None] + np.pi / 2).as_matrix()
    stamps = 10**12 + np.arange(n, dtype=np.int64) * 100_000_000
    S = np.eye(4)
    S[:3, :3] = 0.5 * Rotation.from_euler("z", 30, degrees=True).as_matrix()
    est = T.copy()
    est[:, 2, 3] += np.linspace(0, 0.2, n)  # vertical drift
    est[:, :3, 3] = est[:, :3, 3] @ S[:3, :3].T
    est[:, :3, :3] = S[:3, :3] / 0.5 @ est[:, :3, :3]
    run_dir.mkdir(parents=True, exist_ok=True)
    write_tum_trajectory(run_dir / "trajectory.txt", stamps, est)
    if with_gt:
        write_tum_trajectory(run_dir / "groundtruth.txt", stamps, T)
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-4, 4, 20000), rng.uniform(-3, 3, 20000), np.zeros(20000)])
    xyz = (floor @ S[:3, :3].T).astype(np.float32)
    rgb = np.tile(np.array([[200, 120, 40]], np.uint8), (len(xyz), 1))
    write_ply(run_dir / "map.ply", xyz, rgb)
    write_ply(run_dir / "gt_cloud.ply", floor[::2].astype(np.float32))
    chunks = [{"chunk_id": i, "kind": "sequential", "stamps_ns": stamps[i * 18:i * 18 + 25].tolist()}
              for i in range(6)]
    chunks.append({"chunk_id": 6, "kind": "loop", "stamps_ns": stamps[[0, 1, 2, -3, -2, -1]].tolist()})
    (run_dir / "chunks.json").write_text(json.dumps({"chunks": chunks}))
    (run_dir / "metrics.json").write_text(json.dumps({"backend": "rgbd", "frames": n, "wall_s": 1.25}))


def test_report_writes_figures_summary_and_metrics(tmp_path, capsys):
    import matplotlib.image

    make_run(tmp_path / "run")
    assert main(["report", str(tmp_path / "run")]) == 0
    run = tmp_path / "run"
    for name in ("trajectory_topdown.png", "vertical_error.png", "chunk_errors.png", "map_topdown.png",
                 "map_perspective.png"):
        image = matplotlib.image.imread(run / name)
        assert image.ndim == 3 and image.shape[0] > 400 and image.shape[1] > 400, name
    saved = json.loads((run / "eval.json").read_text())
    expected = evaluate_trajectories(read_tum_trajectory(run / "trajectory.txt"),
                                     read_tum_trajectory(run / "groundtruth.txt"))
    assert saved["APE_t"] == pytest.approx(expected["APE_t"], rel=1e-12) and saved["APE_t"] > 0.01
    # the map is the true floor seen through the estimate's similarity, but the alignment also
    # absorbs the trajectory's mean vertical drift (+0.1 m), which moves the aligned floor 0.1 m down
    S = np.array(saved["S_gt_est"])
    assert S[2, 3] == pytest.approx(-0.1, abs=0.01)
    assert saved["ACC_median"] == pytest.approx(0.1, abs=0.01) and saved["NC"] > 0.99 and saved["voxel"] == 0.02
    md = (run / "report.md").read_text()
    assert f"{expected['APE_t']:.4f} m" in md and f"{expected['delta_y']:.4f} m" in md
    assert md.count("| sequential |") == 6 and "| loop |" in md and "| backend | rgbd |" in md
    assert "![map_topdown.png](map_topdown.png)" in md and "| NC |" in md


def test_per_chunk_errors_follow_the_drift(tmp_path):
    from g3t_ros.eval.report import write_report

    make_run(tmp_path / "run")
    rows = write_report(tmp_path / "run", tmp_path / "out", align="simy3")["chunks"]
    assert [r["pairs"] for r in rows] == [25] * 6 + [6]
    # a linear vertical drift, removed only on average by the alignment: worst at both ends
    dy = [r["delta_y"] for r in rows[:6]]
    assert dy[0] > dy[2] and dy[5] > dy[3]
    assert (tmp_path / "out" / "report.md").is_file() and not (tmp_path / "run" / "report.md").exists()


def test_report_without_ground_truth_draws_what_it_can(tmp_path, capsys):
    make_run(tmp_path / "run", with_gt=False)
    assert main(["report", str(tmp_path / "run")]) == 0
    files = {p.name for p in (tmp_path / "run").iterdir()}
    assert {"trajectory_topdown.png", "map_topdown.png", "map_perspective.png", "report.md"} <= files
    assert "vertical_error.png" not in files and "eval.json" not in files
    assert "no groundtruth.txt" in (tmp_path / "run" / "report.md").read_text()


def test_missing_run_directory_or_trajectory_is_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path / "absent")]) == 2
    assert capsys.readouterr().err.strip() == f"g3t report: error: run directory not found: {tmp_path / 'absent'}"
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trajectory file not found" in err[0]


def test_topdown_render_shows_the_highest_point():
    xyz = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.5], [1.0, 1.0, -0.5]])
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]], np.uint8)
    image, extent = render_topdown(xyz, rgb, vertical_axis=2, max_pixels=4)
    assert extent[0] == 0.0 and extent[2] == 0.0
    assert image[0, 0].tolist() == [0.0, 1.0, 0.0, 1.0]   # green (z = 1) over red (z = 0)
    assert image[-1, -1].tolist() == [0.0, 0.0, 1.0, 1.0]  # blue (z = 0.5) over white (z = -0.5)
    assert image[0, -1, 3] == 0.0                           # empty pixel stays transparent


@pytest.mark.parametrize("content", ['{"chunks": [{"chunk_id": 0}]}', '{"chunks": [{"stamps_ns": ["a"]}]}',
                                     '{"chunks": 3}', "not json", "METRICS[1, 2]"])
def test_bad_chunk_records_are_one_line(tmp_path, capsys, content):
    make_run(tmp_path / "run")
    name = "metrics.json" if content.startswith("METRICS") else "chunks.json"
    (tmp_path / "run" / name).write_text(content.removeprefix("METRICS"))
    assert main(["report", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("g3t report: error:")


def test_chunk_spans_as_the_mapper_writes_them(tmp_path):
    """chunks.json with first/last stamps (the mapper's layout): sequential chunks by span,
    loop chunks without explicit stamps left out and counted."""
    from g3t_ros.eval.report import write_report

    make_run(tmp_path / "run")
    stamps = read_tum_trajectory(tmp_path / "run" / "trajectory.txt").stamps_ns
    chunks = [{"chunk_id": i, "kind": "sequential", "first_stamp_ns": int(stamps[i * 40]),
               "last_stamp_ns": int(stamps[min(i * 40 + 49, len(stamps) - 1)])} for i in range(3)]
    chunks.append({"chunk_id": 3, "kind": "loop", "first_stamp_ns": int(stamps[0]), "last_stamp_ns": int(stamps[-1])})
    (tmp_path / "run" / "chunks.json").write_text(json.dumps({"stats": {}, "chunks": chunks}))
    result = write_report(tmp_path / "run")
    assert [r["pairs"] for r in result["chunks"]] == [50, 50, 40]
    assert any("1 loop chunk(s)" in n for n in result["notes"])
