"""``g3t eval``: output formats and bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from g3t_ros.cli import main
from g3t_ros.io.trajectory import write_tum_trajectory


@pytest.fixture
def files(tmp_path):
    n = 60
    t = np.linspace(0, 2 * np.pi, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.stack([np.cos(t), np.sin(t), 0.2 * np.sin(2 * t)], axis=1)
    T[:, :3, :3] = Rotation.from_euler("z", t[:, None]).as_matrix()
    stamps = 5_000_000_000 + np.arange(n, dtype=np.int64) * 50_000_000
    gt, est = tmp_path / "gt.txt", tmp_path / "est.txt"
    write_tum_trajectory(gt, stamps, T)
    T_est = T.copy()
    T_est[:, 2, 3] += 0.01 * (-1.0) ** np.arange(n)  # +-1 cm vertical error
    write_tum_trajectory(est, stamps, T_est)
    with open(est, "a") as f:
        f.write("this line is broken\n7.0 1 2\n")
    return est, gt


def test_json_output_has_every_metric(files, capsys):
    est, gt = files
    assert main(["eval", str(est), str(gt), "--json", "--align", "none"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("APE_R", "APE_t", "delta_y", "pairs", "align", "scale", "skipped_lines_est"):
        assert key in result
    assert result["pairs"] == 60 and result["align"] == "none"
    assert result["APE_t"] == pytest.approx(0.01, abs=1e-8)
    assert result["delta_y"] == pytest.approx(0.01, abs=1e-8)
    assert result["skipped_lines_est"] == 2 and result["skipped_lines_gt"] == 0


def test_table_output_is_readable(files, capsys):
    est, gt = files
    assert main(["eval", str(est), str(gt), "--align", "simy3", "--vertical-axis", "z"]) == 0
    out = capsys.readouterr().out
    assert "APE_t (RMSE)" in out and "delta_y" in out and "simy3" in out
    assert "2 estimate, 0 ground truth" in out


def test_missing_file_is_one_clear_line_and_exit_2(files, tmp_path, capsys):
    est, _ = files
    assert main(["eval", str(est), str(tmp_path / "nope.txt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"g3t eval: error: trajectory file not found: {tmp_path / 'nope.txt'}"]


def test_no_associated_pairs_is_a_clear_error(files, tmp_path, capsys):
    est, _ = files
    other = tmp_path / "other.txt"
    write_tum_trajectory(other, np.arange(3, dtype=np.int64) * 10**9, np.tile(np.eye(4), (3, 1, 1)))
    assert main(["eval", str(est), str(other)]) == 1
    err = capsys.readouterr().err
    assert "no pose pairs within 20 ms" in err and "Traceback" not in err


def test_map_metrics_after_the_trajectory_alignment(files, tmp_path, capsys):
    """A map given in the estimate's frame is moved by S_gt_est before ACC/COMP/NC."""
    from g3t_ros.eval.align import apply_similarity
    from g3t_ros.io.ply import write_ply
    from g3t_ros.io.trajectory import read_tum_trajectory

    _, gt = files
    g = read_tum_trajectory(gt)
    S = np.eye(4)
    S[:3, :3] = 2.0 * Rotation.from_euler("z", 50, degrees=True).as_matrix()
    S[:3, 3] = [1.0, 2.0, 3.0]
    est = tmp_path / "est_sim.txt"
    write_tum_trajectory(est, g.stamps_ns, apply_similarity(S, g.T_world_cam))
    i, j = np.meshgrid(np.arange(30), np.arange(30), indexing="ij")
    floor = np.stack([0.005 + 0.02 * i.ravel(), 0.005 + 0.02 * j.ravel(), np.full(900, 0.011)], axis=1)
    write_ply(tmp_path / "gt.ply", floor.astype(np.float32))
    write_ply(tmp_path / "map.ply", (floor @ S[:3, :3].T + S[:3, 3]).astype(np.float32))
    args = ["eval", str(est), str(gt), "--json", "--map", str(tmp_path / "map.ply"), "--voxel", "0.02"]
    assert main(args + ["--gt-cloud", str(tmp_path / "gt.ply")]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["ACC"] < 1e-5 and result["COMP"] < 1e-5 and result["NC"] > 0.999
    assert result["voxel"] == 0.02 and result["est_points"] == 900
    assert main(args) == 2
    assert "--map needs --gt-cloud or --gt-source" in capsys.readouterr().err


def tum_excerpt(tum_rpy, out, n):
    """The first n colour and depth frames of the real folder (links, no copies)."""
    out.mkdir()
    for name in ("rgb.txt", "depth.txt"):
        lines = (tum_rpy / name).read_text().splitlines()
        comments = [ln for ln in lines if ln.startswith("#")]
        (out / name).write_text("\n".join(comments + [ln for ln in lines if not ln.startswith("#")][:n]) + "\n")
    for name in ("rgb", "depth", "groundtruth.txt", "accelerometer.txt"):
        (out / name).symlink_to(tum_rpy / name)
    return out


@pytest.mark.slow
def test_map_metrics_against_a_cloud_built_from_real_tum_depth(tum_rpy, tmp_path, capsys):
    """Real fr1/rpy: a map made from every 10th frame's depth, moved by a known Sim(3), scores
    near zero against the ground-truth cloud that ``--gt-source`` builds from every 5th frame."""
    from g3t_ros.eval.align import apply_similarity
    from g3t_ros.eval.pointcloud import gt_cloud_from_depth
    from g3t_ros.io.ply import read_ply, write_ply
    from g3t_ros.io.tum_folder import read_tum_folder

    source = tum_excerpt(tum_rpy, tmp_path / "rgbd_dataset_freiburg1_rpy_excerpt", 31)
    frames = [f for f in list(read_tum_folder(source))[::10] if f.T_world_cam_gt is not None]
    stamps = np.array([f.stamp_ns for f in frames], dtype=np.int64)
    T_gt = np.stack([f.T_world_cam_gt for f in frames])
    xyz = gt_cloud_from_depth(frames, voxel=0.02, max_depth=4.0)[0].astype(np.float64)
    S = np.eye(4)
    S[:3, :3] = 0.5 * Rotation.from_euler("zyx", [20, 5, -10], degrees=True).as_matrix()
    S[:3, 3] = [0.3, 0.1, -2.0]
    write_tum_trajectory(tmp_path / "gt.txt", stamps, T_gt)
    write_tum_trajectory(tmp_path / "est.txt", stamps, apply_similarity(S, T_gt))
    write_ply(tmp_path / "map.ply", (xyz @ S[:3, :3].T + S[:3, 3]).astype(np.float32))
    assert main(["eval", str(tmp_path / "est.txt"), str(tmp_path / "gt.txt"), "--json",
                 "--map", str(tmp_path / "map.ply"), "--gt-source", str(source),
                 "--save-gt-cloud", str(tmp_path / "gt_cloud.ply")]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["APE_t"] < 1e-6 and result["scale"] == pytest.approx(2.0, rel=1e-6)
    # the map's frames are a subset of the ground truth's: every map point has a partner
    assert result["ACC_median"] < 0.005 and result["COMP_median"] < 0.02 and result["NC"] > 0.7
    assert read_ply(tmp_path / "gt_cloud.ply")[0].shape[0] >= result["est_points"]
