"""``g3t map``: argument handling, ``--backend-params`` and the ambient-frame ground truth (the full
real-data run is test_mapping_real.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from g3t_ros.cli import build_parser, main


def test_map_parser_takes_the_documented_options(tmp_path):
    args = build_parser().parse_args(["map", "seq", "--out", str(tmp_path), "--backend", "rgbd", "--mode", "sim3",
                                      "--no-loops", "--chunk-size", "20", "--overlap", "5", "--keyframe-every", "2"])
    assert (args.mode, args.loops, args.chunk_size, args.overlap, args.keyframe_every) == ("sim3", False, 20, 5, 2)
    from g3t_ros.cli.map import configs

    choice, pipeline, mapper = configs(args, media=False)
    assert (choice.backend, mapper.mode, pipeline.loops, pipeline.chunk_size, pipeline.keyframe_every) == \
        ("rgbd", "sim3", False, 20, 2)


def test_map_missing_sequence_is_a_clean_error(tmp_path, capsys):
    assert main(["map", str(tmp_path / "missing"), "--out", str(tmp_path / "out")]) == 2
    assert "g3t map:" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_backend_params_take_json_or_the_calibrate_imu_snippet(tmp_path):
    from g3t_ros.backends.calibrate import ImuCalibration
    from g3t_ros.backends.choice import parse_backend_params

    assert parse_backend_params('{"gravity_window_s": 1e-3}') == {"gravity_window_s": 1e-3}
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
    snippet = tmp_path / "imu.yaml"
    snippet.write_text(ImuCalibration(R, 10, np.ones(10), np.zeros(10)).yaml("seq"))
    params = parse_backend_params(str(snippet))
    assert params.keys() == {"R_cam_imu"}
    np.testing.assert_allclose(params["R_cam_imu"], [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-8)
    assert parse_backend_params(snippet.read_text()) == params  # the standard output of calibrate-imu
    assert parse_backend_params(json.dumps({"name": "x" * 300})) == {"name": "x" * 300}  # no file name
    for bad in ("[1, 2]", "{not json: [}"):
        with pytest.raises(ValueError, match="backend params"):
            parse_backend_params(bad)


def test_map_with_a_keyword_the_backend_does_not_take_is_a_clean_error(tum_rpy, tmp_path, capsys):
    assert main(["map", str(tum_rpy), "--out", str(tmp_path / "out"), "--backend-params", '{"no_such": 1}']) == 2
    assert "no_such" in capsys.readouterr().err


def test_ground_truth_gravity_frame_is_the_camera_without_roll_and_pitch():
    from g3t_ros.eval.metrics import T_world_grav

    # a camera (OpenCV axes) looking along world x, level, then pitched down 30 deg; world z up
    R_world_level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    a = np.radians(30.0)
    pitch_down = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_world_level @ pitch_down, [1.0, 2.0, 3.0]
    G = T_world_grav(T[None])[0]
    np.testing.assert_allclose(G[:3, :3], R_world_level, atol=1e-12)  # y down along gravity, same heading
    np.testing.assert_allclose(G[:3, 3], T[:3, 3])
