"""Node parameters: one declaration per parameter (g3t_ros.settings) for the nodes, config/g3t.yaml
and the g3t map / g3t replay flags; validation; parameter files."""
from __future__ import annotations

import dataclasses

import pytest
import yaml
from conftest import REPO_ROOT

from g3t_ros.backends.choice import BackendChoice
from g3t_ros.cli import build_parser
from g3t_ros.inference.loops import LoopConfig
from g3t_ros.inference.pipeline import PipelineConfig
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.ros import params
from g3t_ros.settings import flat_values, from_flat, settings_of

SHIPPED = REPO_ROOT / "config" / "g3t.yaml"


def test_the_shipped_yaml_is_generated_from_the_declarations():
    assert SHIPPED.read_text() == params.render_yaml(), "config/g3t.yaml is stale: run g3t params --out config/g3t.yaml"
    config = yaml.safe_load(SHIPPED.read_text())
    for node, specs in params.NODE_PARAMS.items():
        values = params.flat_parameters(config[f"/**/{node}"]["ros__parameters"])  # any namespace
        assert list(values) == [s.name for s in specs], node
        for s in specs:
            assert values[s.name] == s.default and type(values[s.name]) is type(s.default), (node, s.name)
            assert len(s.doc) > 15, f"{node}.{s.name} needs a description"


def test_node_defaults_are_the_library_defaults():
    inference = params.defaults(params.INFERENCE_PARAMS)
    assert params.config_of(PipelineConfig, inference) == PipelineConfig()
    assert params.config_of(PipelineConfig, inference).loop == LoopConfig()
    assert params.config_of(BackendChoice, inference) == BackendChoice()
    mapper = params.config_of(MapperConfig, params.defaults(params.MAPPER_PARAMS))
    # align_stride counts transported pixels: 1 x transport_stride 4 = the library's 4
    assert mapper.align_stride * inference["transport_stride"] == MapperConfig().align_stride
    assert dataclasses.replace(mapper, align_stride=MapperConfig().align_stride) == MapperConfig()


def test_every_config_field_is_a_declared_parameter():
    for cls in (BackendChoice, PipelineConfig, MapperConfig, params.InferenceNodeOptions, params.MapperNodeOptions):
        config = cls()
        assert from_flat(cls, flat_values(config)) == config
    names = [s.name for s in settings_of(PipelineConfig)]
    assert "loop_min_gap_keyframes" in names and "loop" not in names  # nested configs flattened with a prefix


def test_problems_name_every_bad_value():
    values = params.defaults(params.INFERENCE_PARAMS)
    assert params.problems(params.INFERENCE_PARAMS, values) == []
    values.update(overlap=0, backend_params="{not json", intrinsics=[-1.0, 1.0, 0.0, 0.0], loops=1, chunk_size=2.5)
    found = params.problems(params.INFERENCE_PARAMS, values)
    assert len(found) == 5, found
    assert "overlap=0 must be >= 1" in found
    assert any(f.startswith("backend_params='{not json' backend params are neither JSON nor YAML") for f in found)
    assert any("fx, fy > 0" in f for f in found)
    assert "loops=1 must be a boolean" in found
    assert "chunk_size=2.5 must be of type int, got float" in found


def test_fix_scale_takes_the_same_words_everywhere():
    assert params.defaults(params.MAPPER_PARAMS)["fix_scale"] == MapperConfig().fix_scale == "auto"
    for word, fixed in (("auto", None), ("true", True), ("false", False)):
        assert MapperConfig(fix_scale=word).fixed_scale is fixed
        assert build_parser().parse_args(["map", "seq", "--out", "o", "--fix-scale", word]).fix_scale == word
    with pytest.raises(SystemExit):
        build_parser().parse_args(["map", "seq", "--out", "o", "--fix-scale", "yes"])


def test_map_reads_the_file_the_nodes_read(tmp_path):
    """g3t map --params-file: the file's values between the defaults and the flags; the mapper
    node's align_stride is converted to full-resolution pixels."""
    from g3t_ros.cli.map import configs

    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump({
        "inference_node": {"ros__parameters": {"chunk_size": 12, "overlap": 3, "loop_min_inliers": 55,
                                               "queue_size": 5, "transport_stride": 2}},
        "/mapper_node": {"ros__parameters": {"voxel_size": 0.05, "align_stride": 3, "map_every": 4}},
        "/**": {"ros__parameters": {"use_sim_time": True}}}))
    args = build_parser().parse_args(["map", "seq", "--out", "o", "--params-file", str(path), "--overlap", "4"])
    choice, pipeline, mapper = configs(args, media=False)
    assert choice == BackendChoice()
    assert (pipeline.chunk_size, pipeline.overlap, pipeline.loop.min_inliers) == (12, 4, 55)
    assert (mapper.voxel_size, mapper.align_stride) == (0.05, 6)
    shipped = configs(build_parser().parse_args(["map", "seq", "--out", "o", "--params-file", str(SHIPPED)]), False)
    assert shipped == (BackendChoice(), PipelineConfig(), MapperConfig())


def test_parameter_files_with_unknown_names_or_bad_values_are_errors(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("inference_node:\n  ros__parameters:\n    chunk_sise: 12\n")
    with pytest.raises(params.ParameterError, match="chunk_sise"):
        params.read_params_file(path)
    path.write_text("mapper_node:\n  ros__parameters:\n    voxel_size: -1.0\n")
    from g3t_ros.cli.map import configs

    with pytest.raises(ValueError, match="voxel_size=-1.0 must be > 0"):
        configs(build_parser().parse_args(["map", "seq", "--out", "o", "--params-file", str(path)]), False)
    path.write_text("- not a mapping\n")
    with pytest.raises(params.ParameterError, match="not a ROS 2 parameter file"):
        params.read_params_file(path)


def test_replay_flags_are_node_parameters():
    from g3t_ros.cli.replay import INFERENCE_FLAGS, MAPPER_FLAGS

    args = build_parser().parse_args(["replay", "bag", "--out", "o", "--keyframe-every", "5", "--no-loops",
                                      "--align-stride", "2", "--intrinsics", "500", "500", "320", "240"])
    from g3t_ros.cli.options import given

    intrinsics = [500.0, 500.0, 320.0, 240.0]
    assert given(args, INFERENCE_FLAGS) == {"keyframe_every": 5, "loops": False, "intrinsics": intrinsics}
    assert given(args, MAPPER_FLAGS) == {"align_stride": 2}
    assert {s.name: s.default for s in MAPPER_FLAGS}["align_stride"] == 1  # the node's default, not the library's


def test_backend_options_are_declared_once_and_checked_everywhere():
    """The rgbd options: the constructor's defaults are the declarations'; Python callers' forms
    (None, a rotation matrix, booleans) and the declared ones (sentinels, mode words) build the
    same backend; a misspelt key names the nearest option; every bad value is named at once."""
    import numpy as np

    from g3t_ros.backends import make_backend
    from g3t_ros.backends.options import RgbdOptions
    from g3t_ros.backends.rgbd import RgbdBackend
    from g3t_ros.geometry import rot_y
    from g3t_ros.geometry.rotations import quat_xyzw_from_R
    from g3t_ros.io.cameras import CAMERAS

    default = RgbdBackend()
    assert (default.ransac_iters, default.loop_ransac_iters, default.R_cam_imu, default.rolling_shutter_s,
            default.K_default) == (RgbdOptions().ransac_iters, 1000, None, 0.0, None)
    R = rot_y(0.05)
    python = RgbdBackend(R_cam_imu=R, dense=False, intrinsics="freiburg1", dense_widths=(80, 160))
    declared = RgbdBackend(R_cam_imu=list(quat_xyzw_from_R(R)), dense="false",
                           intrinsics=[517.3, 516.5, 318.6, 255.3], dense_widths=[80, 160])
    for b in (python, declared):
        assert not b.dense and b.bundle_adjust and b.dense_widths == (80, 160)
        np.testing.assert_allclose(b.R_cam_imu, R, atol=1e-12)
        np.testing.assert_allclose(b.K_default, CAMERAS["freiburg1"].K)
    with pytest.raises(ValueError, match=r"ransac_iter \(did you mean ransac_iters\?\)"):
        make_backend("rgbd", ransac_iter=5)
    with pytest.raises(ValueError) as bad:
        RgbdBackend(min_inliers=3, rolling_shutter_s=-0.5, dense="sometimes")
    assert all(s in str(bad.value) for s in ("min_inliers=3", "rolling_shutter_s=-0.5", "dense='sometimes'"))
    with pytest.raises(ValueError, match="rotation matrix"):
        RgbdBackend(R_cam_imu=np.diag([1.0, 1.0, 2.0]))


def test_backend_values_layer_preset_then_declared_then_backend_params(tmp_path):
    """The camera preset fills R_cam_imu and rolling_shutter_s; an rgbd.* parameter set to another
    value than its default overrides it; backend_params overrides both."""
    from g3t_ros.cli.map import configs
    from g3t_ros.io.cameras import CAMERAS

    fr1 = CAMERAS["freiburg1"]
    backend = BackendChoice(camera="freiburg1").make(fr1)
    assert backend.rolling_shutter_s == fr1.rolling_shutter_s and backend.bundle_adjust
    assert backend.R_cam_imu is not None
    args = build_parser().parse_args(["map", "seq", "--out", "o", "--camera", "freiburg1", "--rgbd.rolling-shutter-s",
                                      "0", "--rgbd.ransac-iters", "250", "--rgbd.dense-widths", "80", "160"])
    choice = configs(args, media=False)[0]
    assert (choice.rgbd.rolling_shutter_s, choice.rgbd.ransac_iters, choice.rgbd.dense_widths) == (0.0, 250, [80, 160])
    backend = choice.make(fr1)
    assert backend.rolling_shutter_s == 0.0 and backend.dense and backend.ransac_iters == 250
    overridden = BackendChoice(backend_params='{"ransac_iters": 400}', rgbd=choice.rgbd).make(fr1)
    assert overridden.ransac_iters == 400 and overridden.rolling_shutter_s == 0.0
    with pytest.raises(ValueError, match="backend_params: unknown rgbd option"):
        BackendChoice(backend_params='{"ransac_iter": 400}')
    assert params.backend_params_problems({"backend": "tests:Plugin", "backend_params": '{"any": 1}'}) == []


def test_parameter_files_apply_in_any_namespace_and_nest_groups(tmp_path):
    """Sections named by the node in any namespace, and nested groups as dotted names, as rcl reads
    them (test_ros_parameters runs the nodes on the shipped file in a namespace)."""
    path = tmp_path / "ns.yaml"
    path.write_text(yaml.safe_dump({
        "/**/inference_node": {"ros__parameters": {"chunk_size": 12, "rgbd": {"ransac_iters": 250}}},
        "/robot1/mapper_node": {"ros__parameters": {"voxel_size": 0.05}}}))
    values = params.read_params_file(path)
    assert values[params.INFERENCE_NODE] == {"chunk_size": 12, "rgbd.ransac_iters": 250}
    assert values[params.MAPPER_NODE] == {"voxel_size": 0.05}
    path.write_text(yaml.safe_dump({"/**/inference_node": {"ros__parameters": {"rgbd": {"ransac_iter": 2}}}}))
    with pytest.raises(params.ParameterError, match="rgbd.ransac_iter"):
        params.read_params_file(path)


def test_the_tf_transform_puts_the_camera_where_the_map_has_it():
    """map -> odom composed with the odometry's odom -> camera gives the map's camera pose; the
    message carries the frames and the transform exactly."""
    import numpy as np

    from g3t_ros.geometry import rot_y
    from g3t_ros.ros.convert import stamp_to_ns
    from g3t_ros.ros.tf import T_map_odom, transform_msg

    T_map_cam, T_odom_cam = np.eye(4), np.eye(4)
    T_map_cam[:3, :3], T_map_cam[:3, 3] = rot_y(0.4), [1.0, 2.0, 0.5]
    T_odom_cam[:3, :3], T_odom_cam[:3, 3] = rot_y(-0.3), [0.2, -0.1, 0.0]
    T = T_map_odom(T_map_cam, T_odom_cam)
    np.testing.assert_allclose(T @ T_odom_cam, T_map_cam, atol=1e-12)
    msg = transform_msg(T, "robot1/map", "robot1/odom", 1_600_000_000_123_456_789)
    assert (msg.header.frame_id, msg.child_frame_id, stamp_to_ns(msg.header.stamp)) == (
        "robot1/map", "robot1/odom", 1_600_000_000_123_456_789)
    t, q = msg.transform.translation, msg.transform.rotation
    from g3t_ros.geometry.rotations import pose_from_tq

    np.testing.assert_allclose(pose_from_tq(np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w])), T, atol=1e-12)
